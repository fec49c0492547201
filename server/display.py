"""How every view of the service shows a fleet: the modes and margins (`rsv_engine.control.modes`) and the
vehicle palette, in one place for the 3D view and the page (GET /api/config's `display`)."""

from __future__ import annotations

import colorsys
from typing import Any

from rsv_engine.control.modes import MARGIN_COLORS, MARGIN_DANGER_MV, MARGIN_WARN_MV, MODE_LABELS, MODE_NAMES, mode_hex

__all__ = ["VEHICLE_PALETTE", "display_config", "vehicle_color"]

# The first vehicles' colours; beyond them, golden-angle hues (the page's `vehicleColor` computes the same).
VEHICLE_PALETTE: tuple[tuple[int, int, int], ...] = (
    (255, 112, 67),
    (41, 182, 246),
    (255, 213, 79),
    (171, 71, 188),
    (102, 187, 106),
    (236, 64, 122),
    (38, 198, 218),
    (255, 167, 38),
    (126, 87, 194),
    (212, 225, 87),
    (239, 83, 80),
    (77, 208, 225),
)


def vehicle_color(i: int) -> tuple[int, int, int]:
    """Colour of the i-th vehicle (RGB 0..255)."""
    if i < len(VEHICLE_PALETTE):
        return VEHICLE_PALETTE[i]
    r, g, b = colorsys.hls_to_rgb(((i * 137.508) % 360) / 360, 0.6, 0.65)
    return (round(r * 255), round(g * 255), round(b * 255))


def display_config() -> dict[str, Any]:
    """The fields of `DisplayPublic`."""
    return {
        "modes": list(MODE_NAMES),
        "mode_labels": {m: MODE_LABELS[m] for m in MODE_NAMES},
        "mode_colors": {m: mode_hex(m) for m in MODE_NAMES},
        "margin_warn_mv": MARGIN_WARN_MV,
        "margin_danger_mv": MARGIN_DANGER_MV,
        "margin_colors": dict(MARGIN_COLORS),
        "vehicle_palette": ["#" + "".join(f"{c:02x}" for c in rgb) for rgb in VEHICLE_PALETTE],
    }
