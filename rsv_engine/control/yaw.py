"""Yaw guidance, eq. (6): commanded yaw rate from the course error and the filtered angle rates."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from rsv_engine._math import rownorm, wrap

__all__ = ["course_command", "yaw_rate_command"]

FloatArray = npt.NDArray[np.float64]


def course_command(q_star: FloatArray, previous: FloatArray, *, hold_speed_m_per_s: float) -> FloatArray:
    """psi_c = atan2(q*_y, q*_x), held where |q*| < hold speed (else vehicles spin on their centroids).

    [reading] the yaw hold (METHOD M7): eq. (6) uses atan2 of q* always; near q* = 0 that is noise.
    """
    speed = rownorm(q_star)
    return np.where(speed >= hold_speed_m_per_s, np.arctan2(q_star[:, 1], q_star[:, 0]), previous)


def yaw_rate_command(
    psi: FloatArray, psi_c: FloatArray, beta_rate: FloatArray, psi_c_rate: FloatArray, *, k_r: float,
    delta_r: float, r_max: float,
) -> FloatArray:
    """r_c = clip(-k_r e / sqrt(e^2 + Delta_r^2) - beta' + psi_c', +-r_max), e = wrap(psi - psi_c).

    [reading] (METHOD M7) eq. (6) with the course error wrapped (the short way across +-pi) and r_c clipped
    at r_max (the paper has neither).
    """
    e = wrap(psi - psi_c)
    r_c = -k_r * e / np.sqrt(e * e + delta_r * delta_r) - beta_rate + psi_c_rate
    return np.minimum(np.maximum(r_c, -r_max), r_max)
