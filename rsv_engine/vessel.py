"""3-DOF surface vessel, eqs. (1)-(2): the plant, with CyberShip II hidden dynamics the controller never reads."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from rsv_engine.scenario import VesselSpec

__all__ = ["VesselParams", "course", "hidden_forces", "sideslip_weight"]

FloatArray = npt.NDArray[np.float64]

# [reading] SPEC 1: sideslip is faded out at low surge, beta = w(u) atan2(v, max(u, 1e-9)); the literal
# atan2(v, u) is undefined at U = 0 (the paper's initial condition) and flips the input gain for u < 0.
BLEND_START_M_PER_S = 0.05
BLEND_WIDTH_M_PER_S = 0.15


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

    @classmethod
    def from_spec(cls, s: VesselSpec) -> VesselParams:
        return cls(
            s.m_u_kg, s.m_v_kg, s.m_r_kg_m2, s.x_u, s.x_uu, s.x_uuu, s.y_v, s.y_vv, s.n_r, s.n_rr,
            s.tau_u_max_n, s.tau_r_max_nm,
        )


def hidden_forces(
    u: FloatArray, v: FloatArray, r: FloatArray, p: VesselParams
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """f_u, f_v, f_r of eq. (1) for arrays (N,): Coriolis and nonlinear damping."""
    f_u = p.m_v * v * r - (p.x_u + p.x_uu * np.abs(u) + p.x_uuu * u * u) * u
    f_v = -p.m_u * u * r - (p.y_v + p.y_vv * np.abs(v)) * v
    f_r = (p.m_u - p.m_v) * u * v - (p.n_r + p.n_rr * np.abs(r)) * r
    return f_u, f_v, f_r


def sideslip_weight(u: FloatArray) -> FloatArray:
    """w(u) in [0, 1]: 0 below 0.05 m/s surge, 1 above 0.2 m/s."""
    return np.clip((u - BLEND_START_M_PER_S) / BLEND_WIDTH_M_PER_S, 0.0, 1.0)


def course(u: FloatArray, v: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Sideslip beta and total speed U (N,) of eq. (2), with the low-speed fade [reading, SPEC 1]."""
    beta = sideslip_weight(u) * np.arctan2(v, np.maximum(u, 1e-9))
    return beta, u * np.cos(beta) + v * np.sin(beta)
