"""Density phi over the region: uniform, or a floor plus axis-aligned Gaussian bumps (SPEC section 3)."""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy.fft import dct
from scipy.special import erf

from rsv_engine.mission.scenario import DensitySpec

__all__ = ["AntiderivativeTable", "Density", "GaussianMixtureDensity", "UniformDensity", "build_density"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]

# evaluate() works in chunks so that (points x components) temporaries stay below ~8 MB.
_EVAL_CHUNK_ELEMENTS = 1 << 20
# Tabulated antiderivatives (SPEC section 3: "F can also be tabulated once per density edit"). Tensor
# Chebyshev interpolants of degree TABLE_DEGREE on tiles of TABLE_TILE_SIGMA standard deviations of the
# narrowest tabulated bump: measured worst error 1.6e-13 of the peak for a Gaussian and erf.
TABLE_TILE_SIGMA = 0.5
TABLE_DEGREE = 10
# Coefficients of one function along a tile's y index, padded with zeros to a multiple of 4 (the compiled
# pass sums them in SIMD lanes of 4 without a masked remainder).
TABLE_STRIDE = -(-(TABLE_DEGREE + 1) // 4) * 4
# A bump so narrow against the box that the table would need more tiles than this stays in closed form
# (4096 tiles: 12 MB, sigma >= 1/32 of the box; narrower bumps reach few cells, where the windowed closed
# form is cheap).
TABLE_MAX_TILES = 4096
_TABLES_PER_DENSITY = 2  # boxes (region bounds) remembered per density object
_CHEB_K = np.arange(TABLE_DEGREE + 1)
_CHEB_NODES = np.cos(np.pi * (_CHEB_K + 0.5) / (TABLE_DEGREE + 1))  # in [-1, 1], first kind
_SQRT_HALF_PI = math.sqrt(0.5 * math.pi)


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
        means = _frozen(self.means, (None, 2), "means")
        k = means.shape[0]
        # A pure mixture (floor 0) is a density too (as coverage libraries define one): cells far from every
        # bump then have no mass, and take their geometric centroid.
        if not (np.isfinite(self.floor) and (self.floor > 0 or (self.floor == 0 and k > 0))):
            raise ValueError("floor must be finite and > 0 (or 0 with at least one bump)")
        sigmas = _frozen(self.sigmas, (k, 2), "sigmas")
        weights = _frozen(self.weights, (k,), "weights")
        if np.any(sigmas <= 0) or np.any(weights <= 0):
            raise ValueError("sigmas and weights must be > 0")
        object.__setattr__(self, "means", means)
        object.__setattr__(self, "sigmas", sigmas)
        object.__setattr__(self, "weights", weights)
        object.__setattr__(self, "_tables", {})
        object.__setattr__(self, "_tables_lock", threading.Lock())

    def antiderivative_table(self, bounds: tuple[float, float, float, float]) -> AntiderivativeTable | None:
        """The antiderivatives along x and y of the bumps (those broad enough to tabulate) on the box (xmin,
        ymin, xmax, ymax), built once per density object and box: a density edit builds a new density, hence
        a new table. None when no bump is broad enough or there are none."""
        key = tuple(float(b) for b in bounds)
        tables: dict[tuple[float, ...], AntiderivativeTable | None] = self._tables  # type: ignore[attr-defined]
        if key not in tables:
            with self._tables_lock:  # type: ignore[attr-defined]
                if key not in tables:
                    if len(tables) >= _TABLES_PER_DENSITY:
                        tables.pop(next(iter(tables)))
                    tables[key] = _build_table(self, key) if self.n_components else None  # type: ignore[arg-type]
        return tables[key]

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



@dataclass(frozen=True, eq=False)
class AntiderivativeTable:
    """Antiderivatives of some bumps of a mixture along x and along y, on a box, as tensor Chebyshev tiles
    (no floor).

    With phi_b the sum of the tabulated bumps and (x_a, y_a) the lower-left corner of the box:
        G(x, y) = int_{x_a}^x phi_b(s, y) ds,   H(x, y) = int_{y_a}^y phi_b(x, s) ds
    so that over a cell V with site p, u = x - p_x, v = y - p_y (Green's theorem on its rings):
        int_V phi_b = oint G dy,  int_V v^k phi_b = oint v^k G dy,  int_V u^k phi_b = -oint u^k H dx
    (site-relative: no |p|^2 M - 2 p.S + J cancellation). One anchor for every ring is valid (G and H
    change by a function of y, resp. x, only), and bounded by the box it keeps G and H small, unlike an
    anchor at -infinity.
    """

    origin: FloatArray
    """Lower-left corner of the box (x_a, y_a) in m. Shape (2,)."""
    tile: FloatArray
    """Tile sides (hx, hy) in m. Shape (2,)."""
    coefs: FloatArray
    """Chebyshev coefficients on tile (ix, iy): G = sum_{i, j} c[iy, ix, j, i] T_i(eta) T_j(xi) and H the same
    with c[iy, ix, j, P + i], i, j <= D, xi, eta in [-1, 1] across the tile, zero for D < i < P (x index
    first: the compiled pass sums over j innermost with contiguous (f, i)). Shape (ny, nx, D + 1, 2 P),
    D = TABLE_DEGREE, P = TABLE_STRIDE."""
    components: IntArray
    """Indices of the tabulated bumps in the mixture. Shape (K_t,)."""
    sigma_min: FloatArray
    """Smallest (sx, sy) of the tabulated bumps, in m: the scale the quadrature along edges must resolve."""
    rest: GaussianMixtureDensity | None
    """The bumps left out (too narrow to tabulate), to integrate in closed form; None if there are none."""
    tabulated: GaussianMixtureDensity
    """The tabulated bumps (over the mixture's floor), for the cells where the table is not precise enough."""
    scale: float
    """An upper bound of |G| and |H| on the box: sum_k w_k sqrt(2 pi) max(sx_k, sy_k) over the tabulated bumps
    (the scale of the table's absolute error)."""

    def evaluate(self, x: npt.ArrayLike, y: npt.ArrayLike) -> FloatArray:
        """G, H at points (x, y) of shape (M,) by the interpolant; shape (2, M)."""
        xs, ys = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        ny, nx = self.coefs.shape[:2]
        fx, fy = (xs - self.origin[0]) / self.tile[0], (ys - self.origin[1]) / self.tile[1]
        ix = np.clip(np.floor(fx).astype(np.intp), 0, nx - 1)
        iy = np.clip(np.floor(fy).astype(np.intp), 0, ny - 1)
        tx = np.polynomial.chebyshev.chebvander(2.0 * (fx - ix) - 1.0, TABLE_DEGREE)  # (M, D + 1)
        ty = np.polynomial.chebyshev.chebvander(2.0 * (fy - iy) - 1.0, TABLE_DEGREE)
        c = self.coefs[iy, ix].reshape(xs.size, TABLE_DEGREE + 1, 2, TABLE_STRIDE)  # (M, j, f, i)
        return np.einsum("mjfi,mi,mj->fm", c[..., : TABLE_DEGREE + 1], ty, tx)


def _bump_x_antiderivative(
    xs: FloatArray, ys: FloatArray, x_a: float, means: FloatArray, sigmas: FloatArray, weights: FloatArray
) -> FloatArray:
    """G of `AntiderivativeTable` in closed form on the lattice xs (P,) x ys (Q,), summed over the bumps;
    shape (Q, P). Each bump is separable, so G is one (Q, K) @ (K, P) product."""
    mxc, sxc = means[:, :1], sigmas[:, :1]  # (K, 1) against (1, P) points
    # erf differences are exact enough here: the table's error is relative to its peak.
    e0 = sxc * _SQRT_HALF_PI * (erf((xs[None, :] - mxc) / (math.sqrt(2.0) * sxc))
                                - erf((x_a - mxc) / (math.sqrt(2.0) * sxc)))  # int_{x_a}^x exp(..) ds
    yf = weights * np.exp(-0.5 * ((ys[:, None] - means[:, 1]) / sigmas[:, 1]) ** 2)  # (Q, K)
    return yf @ e0


def _build_table(
    density: GaussianMixtureDensity, bounds: tuple[float, float, float, float]
) -> AntiderivativeTable | None:
    xmin, ymin, xmax, ymax = bounds
    size = np.array([xmax - xmin, ymax - ymin])
    if not np.all(size > 0):
        return None
    # Leave out the narrowest bumps (relative to the box) until the tiles fit the budget.
    rel = density.sigmas / size  # (K, 2)
    comps = np.argsort(-rel.min(axis=1), kind="stable")
    while comps.size:
        sigma_min = density.sigmas[comps].min(axis=0)
        nx, ny = (int(v) for v in np.maximum(1.0, np.ceil(size / (TABLE_TILE_SIGMA * sigma_min))))
        if nx * ny <= TABLE_MAX_TILES:
            break
        comps = comps[:-1]
    if comps.size == 0:
        return None
    comps = np.sort(comps)
    h = size / np.array([nx, ny])
    # Sample points: tile (ix, iy), node (i, j) at (x_a + (ix + (1 + t_j)/2) hx, y_a + (iy + (1 + t_i)/2) hy).
    u = 0.5 * (1.0 + _CHEB_NODES)
    xs = (xmin + (np.arange(nx)[:, None] + u) * h[0]).ravel()  # (nx (D+1),)
    ys = (ymin + (np.arange(ny)[:, None] + u) * h[1]).ravel()  # (ny (D+1),)
    d1 = TABLE_DEGREE + 1
    means, sigmas, weights = density.means[comps], density.sigmas[comps], density.weights[comps]
    vals = np.stack([
        _bump_x_antiderivative(xs, ys, xmin, means, sigmas, weights),
        _bump_x_antiderivative(ys, xs, ymin, means[:, ::-1], sigmas[:, ::-1], weights).T,  # H: x and y swapped
    ])  # (2, ny * (D+1), nx * (D+1))
    vals = vals.reshape(2, ny, d1, nx, d1).transpose(0, 1, 3, 2, 4)  # [f, iy, ix, i (y node), j (x node)]
    # Chebyshev coefficients from values at first-kind nodes: a DCT-II along each node axis (pocketfft,
    # single-threaded: a BLAS product here slowed to seconds when BLAS threads met a loaded machine).
    coefs = dct(dct(vals, type=2, axis=-1), type=2, axis=-2) / (d1 * d1)
    coefs[..., 0, :] *= 0.5
    coefs[..., :, 0] *= 0.5
    padded = np.zeros((ny, nx, d1, 2, TABLE_STRIDE))
    padded[..., :d1] = coefs.transpose(1, 2, 4, 0, 3)  # [f, iy, ix, i, j] -> [iy, ix, j, f, i]
    others = np.setdiff1d(np.arange(density.n_components), comps)
    rest = None
    if others.size:
        rest = GaussianMixtureDensity(
            floor=density.floor,
            means=density.means[others],
            sigmas=density.sigmas[others],
            weights=density.weights[others],
        )
    return AntiderivativeTable(
        origin=np.array([xmin, ymin]),
        tile=h,
        coefs=padded.reshape(ny, nx, d1, 2 * TABLE_STRIDE),
        components=comps,
        sigma_min=sigma_min,
        rest=rest,
        tabulated=GaussianMixtureDensity(floor=density.floor, means=means, sigmas=sigmas, weights=weights),
        scale=float(math.sqrt(2.0 * math.pi) * (weights @ sigmas.max(axis=1))),
    )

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
