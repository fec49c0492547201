"""Nonlinear tracking differentiator, eq. (8): a smooth estimate of a command and of its derivative."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from rsv_engine._math import sig_stack

__all__ = ["td_exponents", "td_rates"]

FloatArray = npt.NDArray[np.float64]


def td_exponents(k3: float) -> FloatArray:
    """Exponents (2,) of the two sig terms: 1 - 1/k3 and 1 - 2/k3 (k3 > 2)."""
    return np.array([1.0 - 1.0 / k3, 1.0 - 2.0 / k3])


def td_rates(
    x_hat: FloatArray, x_dot_hat: FloatArray, command: FloatArray, *, k1: float, k2: float, k3: float,
    sig_terms: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray]:
    """(x_hat', x_dot_hat') for arrays (N,).

    x_hat' = x_dot_hat - k1 sig^{1-1/k3}(x_hat - x_c), x_dot_hat' = -k2 sig^{1-2/k3}(x_hat - x_c).
    [reading] (METHOD M8) in the error system (9), e^d = U_d - U_c' and the stray factor U_di is dropped.
    `sig_terms` (2, N) may be passed precomputed (the simulation stacks all sig terms of a step).
    """
    if sig_terms is None:
        sig_terms = sig_stack(x_hat - command, td_exponents(k3))
    return x_dot_hat - k1 * sig_terms[0], -k2 * sig_terms[1]
