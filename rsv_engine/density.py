"""Density phi over the region: uniform, or a floor plus axis-aligned Gaussian bumps (SPEC section 3)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from rsv_engine.scenario import DensitySpec

__all__ = ["Density", "GaussianMixtureDensity", "UniformDensity", "build_density"]

FloatArray = npt.NDArray[np.float64]

# evaluate() works in chunks so that (points x components) temporaries stay below ~8 MB.
_EVAL_CHUNK_ELEMENTS = 1 << 20


def _frozen(a: npt.ArrayLike, shape: tuple[int | None, ...], name: str) -> FloatArray:
    arr = np.array(a, dtype=np.float64)
    if arr.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, arr.shape, strict=True)):
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: values must be finite")
    arr.flags.writeable = False
    return arr


def _points(xy: npt.ArrayLike) -> FloatArray:
    pts = np.asarray(xy, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"xy: expected shape (M, 2), got {pts.shape}")
    return pts


def _axes(
    xmin: float, xmax: float, ymin: float, ymax: float, nx: int, ny: int
) -> tuple[FloatArray, FloatArray]:
    if nx < 1 or ny < 1:
        raise ValueError("grid: nx and ny must be >= 1")
    return np.linspace(xmin, xmax, nx), np.linspace(ymin, ymax, ny)


@dataclass(frozen=True)
class UniformDensity:
    """phi(x, y) = floor everywhere."""

    floor: float
    kind: Literal["uniform"] = field(default="uniform", init=False)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.floor) and self.floor > 0):
            raise ValueError("floor must be finite and > 0")

    @property
    def is_uniform(self) -> bool:
        return True

    def evaluate(self, xy: npt.ArrayLike) -> FloatArray:
        """phi at points xy of shape (M, 2); returns shape (M,)."""
        return np.full(_points(xy).shape[0], float(self.floor))

    def grid(self, xmin: float, xmax: float, ymin: float, ymax: float, nx: int, ny: int) -> FloatArray:
        """phi on the nx x ny lattice spanning the box (both ends included); shape (ny, nx), row = y."""
        xs, ys = _axes(xmin, xmax, ymin, ymax, nx, ny)
        return np.full((ys.size, xs.size), float(self.floor))


@dataclass(frozen=True, eq=False)
class GaussianMixtureDensity:
    """phi(x, y) = floor + sum_k weights[k] * exp(-((x-mx)/sx)^2/2 - ((y-my)/sy)^2/2).

    `weights` are peak heights above the floor (not probability masses), as in `GaussianSpec`.
    """

    floor: float
    means: FloatArray
    """Centres [mx, my] in m. Shape (K, 2)."""
    sigmas: FloatArray
    """Standard deviations [sx, sy] in m, > 0. Shape (K, 2)."""
    weights: FloatArray
    """Peak heights above the floor, > 0. Shape (K,)."""
    kind: Literal["gaussian_mixture"] = field(default="gaussian_mixture", init=False)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.floor) and self.floor > 0):
            raise ValueError("floor must be finite and > 0")
        means = _frozen(self.means, (None, 2), "means")
        k = means.shape[0]
        sigmas = _frozen(self.sigmas, (k, 2), "sigmas")
        weights = _frozen(self.weights, (k,), "weights")
        if np.any(sigmas <= 0) or np.any(weights <= 0):
            raise ValueError("sigmas and weights must be > 0")
        object.__setattr__(self, "means", means)
        object.__setattr__(self, "sigmas", sigmas)
        object.__setattr__(self, "weights", weights)

    @property
    def n_components(self) -> int:
        return int(self.weights.shape[0])

    @property
    def is_uniform(self) -> bool:
        """True for a mixture without components (phi = floor)."""
        return self.n_components == 0

    def evaluate(self, xy: npt.ArrayLike) -> FloatArray:
        """phi at points xy of shape (M, 2); returns shape (M,)."""
        pts = _points(xy)
        out = np.full(pts.shape[0], float(self.floor))
        k = self.n_components
        if k == 0:
            return out
        step = max(1, _EVAL_CHUNK_ELEMENTS // k)
        for lo in range(0, pts.shape[0], step):
            p = pts[lo : lo + step, None, :]  # (m, 1, 2)
            z = (p - self.means[None]) / self.sigmas[None]  # (m, K, 2)
            out[lo : lo + step] += np.exp(-0.5 * np.einsum("mkd,mkd->mk", z, z)) @ self.weights
        return out

    def grid(self, xmin: float, xmax: float, ymin: float, ymax: float, nx: int, ny: int) -> FloatArray:
        """phi on the nx x ny lattice spanning the box (both ends included); shape (ny, nx), row = y."""
        xs, ys = _axes(xmin, xmax, ymin, ymax, nx, ny)
        # Each bump is separable, so the grid is one (ny, K) @ (K, nx) product.
        ex = np.exp(-0.5 * ((xs[None, :] - self.means[:, :1]) / self.sigmas[:, :1]) ** 2)  # (K, nx)
        ey = np.exp(-0.5 * ((ys[:, None] - self.means[:, 1]) / self.sigmas[:, 1]) ** 2)  # (ny, K)
        return float(self.floor) + (ey * self.weights) @ ex


Density = UniformDensity | GaussianMixtureDensity


def build_density(spec: DensitySpec) -> Density:
    """The density object of a `DensitySpec` (rebuilt after every live density edit)."""
    if spec.kind == "uniform":
        return UniformDensity(floor=float(spec.floor))
    comps = spec.components
    return GaussianMixtureDensity(
        floor=float(spec.floor),
        means=np.array([c.mean for c in comps], dtype=np.float64).reshape(-1, 2),
        sigmas=np.array([c.sigma for c in comps], dtype=np.float64).reshape(-1, 2),
        weights=np.array([c.weight for c in comps], dtype=np.float64).reshape(-1),
    )
