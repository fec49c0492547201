"""Fixed-time extended state observer, eq. (10): estimates the lumped unknown g of x' = g + tau / m."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from rsv_engine._math import sig_stack

__all__ = ["eso_exponents", "eso_rates"]

FloatArray = npt.NDArray[np.float64]


def eso_exponents(a: float, b: float) -> FloatArray:
    """Exponents (5,): a, b, 2a - 1, 2b - 1 and 0 (the sign term)."""
    return np.array([a, b, 2.0 * a - 1.0, 2.0 * b - 1.0, 0.0])


def eso_rates(
    x_hat: FloatArray, g_hat: FloatArray, x: FloatArray, input_accel: FloatArray, *, k1: float, k2: float,
    k3: float, k4: float, k0: float, a: float, b: float, sig_terms: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray]:
    """(x_hat', g_hat') for arrays (N,), with x~ = x_hat - x and input_accel = tau / m.

    x_hat' = -k1 [x~]^a - k2 [x~]^b + g_hat + tau/m
    g_hat' = -k3 [x~]^{2a-1} - k4 [x~]^{2b-1} - k0 sign(x~)
    [reading] SPEC 9: the printed "+ k0 sign" is read as negative feedback; the "+" raised the estimation
    error by ~35-40%. `sig_terms` (5, N) may be passed precomputed.
    """
    if sig_terms is None:
        sig_terms = sig_stack(x_hat - x, eso_exponents(a, b))
    x_hat_dot = -k1 * sig_terms[0] - k2 * sig_terms[1] + g_hat + input_accel
    g_hat_dot = -k3 * sig_terms[2] - k4 * sig_terms[3] - k0 * sig_terms[4]
    return x_hat_dot, g_hat_dot
