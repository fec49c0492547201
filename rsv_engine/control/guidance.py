"""Position guidance, eq. (4): a saturated pull toward the target plus the centroid's feed-forward."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from rsv_engine._math import rowdot, rownorm

__all__ = ["DirtyDerivative", "nominal_velocity", "saturate_norm"]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


def nominal_velocity(
    p: FloatArray, target: FloatArray, feedforward: FloatArray, use_feedforward: BoolArray, *,
    k_q: float, delta_q: float,
) -> FloatArray:
    """q_c = -K_q e_p / sqrt(|e_p|^2 + Delta_q^2) + p_c' (N, 2), feed-forward only where `use_feedforward`."""
    e = p - target
    scale = k_q / np.sqrt(rowdot(e, e) + delta_q * delta_q)
    return -scale[:, None] * e + feedforward * use_feedforward[:, None]


def saturate_norm(v: FloatArray, limit: float) -> FloatArray:
    """Scale rows of v (N, 2) down to norm <= limit; limit = 0 gives exact zeros (never 0/0)."""
    n = rownorm(v)
    return v * (limit / np.maximum(n, limit if limit > 0 else _TINY))[:, None]


_TINY = float(np.finfo(float).tiny)


class DirtyDerivative:
    """xi' = (s - xi) / tau; the derivative estimate is (s - xi) / tau. Works on arrays of any shape.

    [reading] SPEC 4: p_c jumps at every CVT update; the filtered, saturated derivative is the feed-forward.
    With `angular=True` differences are wrapped, for beta' and psi_c' (SPEC 7).
    """

    def __init__(self, initial: FloatArray, tau_s: float, *, angular: bool = False) -> None:
        self.xi = np.array(initial, dtype=float)
        self.tau_s = tau_s
        self.angular = angular
        self.rate = np.zeros_like(self.xi)

    def update(self, s: FloatArray, dt_s: float) -> FloatArray:
        d = s - self.xi
        if self.angular:
            d = np.pi - np.mod(np.pi - d, 2.0 * np.pi)
        self.rate = d / self.tau_s
        # Exact discretisation of the first-order filter, stable for any dt / tau.
        self.xi = self.xi + d * (1.0 - np.exp(-dt_s / self.tau_s))
        return self.rate

    def reset(self, s: FloatArray, mask: BoolArray | None = None) -> None:
        if mask is None:
            self.xi = np.array(s, dtype=float)
            self.rate = np.zeros_like(self.xi)
        else:
            self.xi[mask] = s[mask]
            self.rate[mask] = 0.0
