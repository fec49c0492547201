"""Battery model (SPEC 2): E' = -delta K_dis + (1 - delta) K_chg [E < E_max], delta = 1 outside the charging disk."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from rsv_engine._math import rowdot

__all__ = ["energy_rate", "inside_station"]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


def inside_station(p: FloatArray, station: FloatArray, radius: FloatArray) -> BoolArray:
    """(N,) True where |p_i - p_bi| <= d_ch,i; p and station (N, 2), radius (N,)."""
    d = p - station
    return rowdot(d, d) <= radius * radius


def energy_rate(
    energy_mv: FloatArray, inside: BoolArray, *, e_max_mv: float, discharge_mv_per_s: float,
    charge_mv_per_s: float,
) -> FloatArray:
    """E' in mV/s, (N,). The paper's K_ch (worst discharging) is K_dis, its K_en is K_chg [reading, SPEC 2]."""
    charging = charge_mv_per_s * (energy_mv < e_max_mv)
    return np.where(inside, charging, -discharge_mv_per_s)
