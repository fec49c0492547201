"""Mission modes implied by the energy barriers, latched with hysteresis [reading, SPEC 6]."""

from __future__ import annotations

from enum import IntEnum

import numpy as np
import numpy.typing as npt

__all__ = [
    "MARGIN_COLORS",
    "MARGIN_DANGER_MV",
    "MARGIN_WARN_MV",
    "MODE_COLORS",
    "MODE_LABELS",
    "MODE_NAMES",
    "Mode",
    "mode_hex",
    "next_modes",
]

IntArray = npt.NDArray[np.int8]
FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


class Mode(IntEnum):
    COVER = 0
    RETURN = 1
    CHARGE = 2
    LEAVE = 3


# The one definition of the modes as every reader shows them: their names in code order, the words the page
# uses for them, their colours (RGB in 0..1: the log's scene, the 3D view and the page, which reads all of this
# from GET /api/config) and the thresholds of the energy margin h_en that colour a battery in the 3D view and
# the page (MARGIN_COLORS): amber below MARGIN_WARN_MV (the margin is thin), red below MARGIN_DANGER_MV (the
# boat is using its reserve).
MODE_NAMES: tuple[str, ...] = tuple(m.name for m in Mode)
MODE_COLORS: dict[str, tuple[float, float, float]] = {
    "COVER": (0.20, 0.55, 0.95),
    "RETURN": (1.00, 0.55, 0.10),
    "CHARGE": (0.95, 0.85, 0.15),
    "LEAVE": (0.30, 0.85, 0.85),
}
MODE_LABELS: dict[str, str] = {"COVER": "covering", "RETURN": "returning", "CHARGE": "charging", "LEAVE": "leaving"}
MARGIN_WARN_MV = 60.0
MARGIN_DANGER_MV = 0.0
MARGIN_COLORS: dict[str, str] = {"ok": "#2ecc71", "warn": "#ffb300", "danger": "#e74c3c"}


def mode_hex(name: str) -> str:
    """A mode's colour as #rrggbb."""
    return "#" + "".join(f"{round(255 * c):02x}" for c in MODE_COLORS[name])


def next_modes(
    modes: IntArray, h_en: FloatArray, energy_mv: FloatArray, inside: BoolArray, *, trigger_mv: float,
    full_mv: float,
) -> IntArray:
    """One step of the latched mode logic, (N,) int8.

    COVER -> RETURN when h_en <= h_trig; RETURN -> CHARGE on entering the disk; CHARGE -> LEAVE when
    E >= E_max - K_chg / alpha (`full_mv`), CHARGE -> RETURN on leaving the disk before; LEAVE -> COVER on
    leaving the disk. Without the latches the pure
    CBF made a vehicle chatter on the disk edge and never charge.
    """
    new = modes.copy()
    new[(modes == _COVER) & (h_en <= trigger_mv)] = _RETURN
    new[(modes == _RETURN) & inside] = _CHARGE
    new[(modes == _CHARGE) & (energy_mv >= full_mv)] = _LEAVE
    # [reading] A boat pushed out of its disk while charging (by a disturbance, or making way for another) goes
    # back to RETURN and steers for its berth again: it never sits in CHARGE draining outside the disk.
    new[(modes == _CHARGE) & ~inside & (energy_mv < full_mv)] = _RETURN
    new[(modes == _LEAVE) & ~inside] = _COVER
    return new


# Plain ints for the hot loop (Enum attribute access costs more than the comparison).
_COVER, _RETURN, _CHARGE, _LEAVE = (int(m) for m in Mode)
