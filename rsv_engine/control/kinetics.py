"""Anti-disturbance fixed-time kinetic control laws, eq. (13): surge force and yaw moment."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from rsv_engine._math import sig_stack

__all__ = ["control_exponents", "kinetic_law"]

FloatArray = npt.NDArray[np.float64]


def control_exponents(a: float, b: float) -> FloatArray:
    return np.array([a, b])


def kinetic_law(
    x: FloatArray, x_c_hat: FloatArray, x_c_dot_hat: FloatArray, g_hat: FloatArray, *,
    mass: float | FloatArray, k1: float | FloatArray, k2: float | FloatArray, a: float, b: float,
    limit: float | FloatArray | None = None, sig_terms: FloatArray | None = None,
) -> FloatArray:
    """tau = m (-k1 [e]^a - k2 [e]^b - g_hat + x_c_dot_hat), e = x - x_c_hat, (N,); optional saturation.

    Used for tau_u (x = U, gains k1, k2) and tau_r (x = r, gains k3, k4); the simulation runs both channels
    as one (2, N) array with (2, 1) columns for mass and gains. The command's derivative is the tracking
    differentiator's estimate, so no numerical differentiation of the guidance is needed.

    [reading] (METHOD M10) eq. (13) prints d/dt U_c_hat; we feed the TD's derivative state U_d (its estimate of
    U_c'), which differs by -k1 sig^{1-1/k3}(U_c_hat - U_c): that term would carry the raw, step-held command
    (jumping at each QP / CVT update) straight into the force.
    """
    if sig_terms is None:
        sig_terms = sig_stack(x - x_c_hat, control_exponents(a, b))
    tau = mass * (-k1 * sig_terms[0] - k2 * sig_terms[1] - g_hat + x_c_dot_hat)
    if limit is not None:
        tau = np.minimum(np.maximum(tau, -limit), limit)
    return tau
