"""Small numerical helpers shared by the controller modules."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["rowdot", "rownorm", "sig", "sig_stack", "wrap"]

FloatArray = npt.NDArray[np.float64]


def sig(x: FloatArray, a: FloatArray | float) -> FloatArray:
    """sig^a(x) = |x|^a sign(x), elementwise and broadcasting (a = 0 gives sign(x), with sign(0) = +1).

    Callers stack many (error, exponent) pairs into one array so that each control step pays for three
    numpy calls instead of three per term: at N = 6 the per-call overhead dominates the arithmetic.
    """
    return np.copysign(np.abs(x) ** a, x)


def sig_stack(x: FloatArray, exponents: FloatArray) -> FloatArray:
    """sig^{a_k}(x) for each exponent: shape (K, *x.shape)."""
    x = np.asarray(x, dtype=float)
    return sig(x[None], np.asarray(exponents, dtype=float).reshape((-1,) + (1,) * x.ndim))


def wrap(angle: FloatArray | float) -> FloatArray:
    """Map angles to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(angle), 2.0 * np.pi)


def rowdot(a: FloatArray, b: FloatArray) -> FloatArray:
    """Row-wise dot product of (N, 2) arrays, (N,). Cheaper than einsum for the small N of a fleet."""
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]


def rownorm(a: FloatArray) -> FloatArray:
    """Row-wise Euclidean norm of an (N, 2) array, (N,)."""
    return np.hypot(a[:, 0], a[:, 1])
