"""3-DOF surface vessel, eqs. (1)-(2): the plant, with CyberShip II hidden dynamics the controller never reads."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt

from rsv_engine.mission.scenario import VesselSpec

__all__ = ["VesselParams", "course", "hidden_forces", "sideslip_weight"]

FloatArray = npt.NDArray[np.float64]

# [reading] SPEC 1: sideslip is faded out at low surge, beta = w(u) atan2(v, max(u, 1e-9)); the literal
# atan2(v, u) is undefined at U = 0 (the paper's initial condition) and flips the input gain for u < 0.
BLEND_START_M_PER_S = 0.05
BLEND_WIDTH_M_PER_S = 0.15
_PAIR_A = np.array([1, 0, 0])  # Coriolis products v r, u r, u v (index arrays: lists convert per call)
_PAIR_B = np.array([2, 2, 1])


@dataclass(frozen=True)
class VesselParams:
    """Masses [kg, kg m^2] and damping coefficients of the hidden model (Skjetne, Fossen, Kokotovic 2004)."""

    m_u: float
    m_v: float
    m_r: float
    x_u: float
    x_uu: float
    x_uuu: float
    y_v: float
    y_vv: float
    n_r: float
    n_rr: float
    tau_u_max: float | None
    tau_r_max: float | None

    # Coefficient columns (3, 1) of hidden_forces, so all three axes are one vectorised expression.
    @cached_property
    def coriolis(self) -> FloatArray:
        return np.array([[self.m_v], [-self.m_u], [self.m_u - self.m_v]])

    @cached_property
    def linear(self) -> FloatArray:
        return np.array([[self.x_u], [self.y_v], [self.n_r]])

    @cached_property
    def quadratic(self) -> FloatArray:
        return np.array([[self.x_uu], [self.y_vv], [self.n_rr]])

    @cached_property
    def cubic(self) -> FloatArray:
        return np.array([[self.x_uuu], [0.0], [0.0]])

    @classmethod
    def from_spec(cls, s: VesselSpec) -> VesselParams:
        return cls(
            s.m_u_kg, s.m_v_kg, s.m_r_kg_m2, s.x_u, s.x_uu, s.x_uuu, s.y_v, s.y_vv, s.n_r, s.n_rr,
            s.tau_u_max_n, s.tau_r_max_nm,
        )


def hidden_forces(w: FloatArray, p: VesselParams) -> FloatArray:
    """(f_u, f_v, f_r) of eq. (1), shape (3, N), for body velocities w = (u, v, r) of shape (3, N).

    f_u =  m_v v r - (X_u + X_|u|u |u| + X_uuu u^2) u
    f_v = -m_u u r - (Y_v + Y_|v|v |v|) v
    f_r = (m_u - m_v) u v - (N_r + N_|r|r |r|) r
    """
    coriolis = p.coriolis * w[_PAIR_A] * w[_PAIR_B]
    return coriolis - (p.linear + p.quadratic * np.abs(w) + p.cubic * w * w) * w


def sideslip_weight(u: FloatArray) -> FloatArray:
    """w(u) in [0, 1]: 0 below 0.05 m/s surge, 1 above 0.2 m/s."""
    # minimum/maximum rather than np.clip: a third of the cost for small arrays.
    return np.minimum(np.maximum((u - BLEND_START_M_PER_S) * (1.0 / BLEND_WIDTH_M_PER_S), 0.0), 1.0)


def course(u: FloatArray, v: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Sideslip beta and total speed U (N,) of eq. (2), with the low-speed fade [reading, SPEC 1]."""
    beta = sideslip_weight(u) * np.arctan2(v, np.maximum(u, 1e-9))
    return beta, u * np.cos(beta) + v * np.sin(beta)
