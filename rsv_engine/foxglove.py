"""Foxglove messages in JSON form: `foxglove.SceneUpdate` (the 3D scene) and `foxglove.Log` (events)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = [
    "AMBER_MARGIN_MV",
    "FRAME_ID",
    "LEVEL_INFO",
    "LEVEL_WARNING",
    "LINE_LIST",
    "LINE_LOOP",
    "SceneStyle",
    "event_log",
    "log_message",
    "scene_update",
    "timestamp",
]

FRAME_ID = "map"  # every entity is drawn in the world frame of the scenario (x east, y north, metres)

# foxglove.LogLevel and foxglove.LineType values.
LEVEL_INFO = 2
LEVEL_WARNING = 3
LINE_LOOP = 1
LINE_LIST = 2

# Battery bars are green above this margin h_en, amber down to the return trigger h_trig, red below it.
AMBER_MARGIN_MV = 100.0

_MODE_COLORS: dict[str, tuple[float, float, float]] = {
    "COVER": (0.20, 0.55, 0.95),
    "RETURN": (1.00, 0.55, 0.10),
    "CHARGE": (0.95, 0.85, 0.15),
    "LEAVE": (0.30, 0.85, 0.85),
}
_GREEN = {"r": 0.15, "g": 0.80, "b": 0.25, "a": 0.95}
_AMBER = {"r": 1.00, "g": 0.70, "b": 0.00, "a": 0.95}
_RED = {"r": 0.90, "g": 0.10, "b": 0.10, "a": 0.95}
_WHITE = {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0}
_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
_ZERO_DURATION = {"sec": 0, "nsec": 0}


def timestamp(t_s: float) -> dict[str, int]:
    """Simulation time as a Foxglove `time` ({"sec", "nsec"}); negative times clamp to 0."""
    ns = max(0, int(round(t_s * 1e9)))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def log_message(t_s: float, level: int, message: str, *, name: str = "rsv") -> dict[str, Any]:
    """A `foxglove.Log` message."""
    return {
        "timestamp": timestamp(t_s),
        "level": level,
        "message": message,
        "name": name,
        "file": "",
        "line": 0,
    }


def event_log(event: dict[str, Any]) -> dict[str, Any]:
    """An engine event (`Event.to_dict()`) as a `foxglove.Log`: INFO for mode and coverage events, WARNING
    for alerts.

    `name` is the vehicle id (or "fleet"), so Foxglove's Log panel can filter by vehicle.
    """
    kind = event.get("kind", "")
    level = LEVEL_WARNING if kind == "alert" else LEVEL_INFO
    text = str(event.get("message") or "")
    if not text:
        if kind == "mode":
            text = f"{event.get('vehicle')}: {event.get('from')} -> {event.get('to')}"
        else:
            text = kind.replace("_", " ")
    energy = event.get("energy_mv")
    if kind == "mode" and energy is not None and "mV" not in text:
        text += f" (E = {float(energy):.1f} mV)"
    return log_message(float(event.get("t_s", 0.0)), level, text, name=str(event.get("vehicle") or "fleet"))


def _color(rgb: tuple[float, float, float], a: float = 1.0) -> dict[str, float]:
    return {"r": rgb[0], "g": rgb[1], "b": rgb[2], "a": a}


def _pose(x: float, y: float, z: float = 0.0, yaw: float | None = None) -> dict[str, Any]:
    # A heading psi about +z is the quaternion (0, 0, sin(psi/2), cos(psi/2)).
    q = _IDENTITY if yaw is None else {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}
    return {"position": {"x": x, "y": y, "z": z}, "orientation": q}


def _entity(stamp: dict[str, int], entity_id: str, **primitives: Any) -> dict[str, Any]:
    """A `foxglove.SceneEntity` with every required field (unused primitive lists empty)."""
    ent: dict[str, Any] = {
        "timestamp": stamp,
        "frame_id": FRAME_ID,
        "id": entity_id,
        "lifetime": _ZERO_DURATION,
        "frame_locked": False,
        "metadata": primitives.pop("metadata", []),
        "arrows": [],
        "cubes": [],
        "spheres": [],
        "cylinders": [],
        "lines": [],
        "triangles": [],
        "texts": [],
        "models": [],
    }
    ent.update(primitives)
    return ent


def _text(x: float, y: float, z: float, text: str, size_px: float = 13.0) -> dict[str, Any]:
    return {
        "pose": _pose(x, y, z),
        "billboard": True,
        "font_size": size_px,
        "scale_invariant": True,
        "color": _WHITE,
        "text": text,
    }


def _line(
    kind: int,
    points: list[dict[str, float]],
    color: dict[str, float],
    *,
    indices: list[int] | None = None,
    thickness_px: float = 1.5,
) -> dict[str, Any]:
    return {
        "type": kind,
        "pose": _pose(0.0, 0.0),
        "thickness": thickness_px,
        "scale_invariant": True,
        "points": points,
        "color": color,
        "colors": [],
        "indices": indices or [],
    }


class SceneStyle:
    """Sizes of the drawn objects, scaled to the region so a 100 m square and a 5 km bay both read well."""

    def __init__(
        self, region: Sequence[Sequence[float]], e_min_mv: float, e_max_mv: float, trigger_mv: float
    ) -> None:
        pts = np.asarray(region, dtype=float)
        extent_m = float(np.max(pts.max(axis=0) - pts.min(axis=0)))
        self.boat_m = max(extent_m / 40.0, 0.25)  # boat (arrow) length
        self.bar_height_m = 2.0 * self.boat_m  # battery bar height at E = E_max
        self.e_min_mv = e_min_mv
        self.e_max_mv = e_max_mv
        self.trigger_mv = trigger_mv
        ring = [{"x": float(x), "y": float(y), "z": 0.0} for x, y in pts]
        self.region_line = _line(LINE_LOOP, ring, {"r": 0.8, "g": 0.8, "b": 0.8, "a": 1.0}, thickness_px=2.0)

    def battery_color(self, h_en_mv: float) -> dict[str, float]:
        if h_en_mv <= self.trigger_mv:
            return _RED
        if h_en_mv <= AMBER_MARGIN_MV:
            return _AMBER
        return _GREEN


def scene_update(
    t_s: float,
    style: SceneStyle,
    *,
    ids: Sequence[str],
    modes: Sequence[str],
    x: Sequence[float],
    y: Sequence[float],
    psi_b: Sequence[float],
    energy_mv: Sequence[float],
    h_en_mv: Sequence[float],
    cells: Sequence[Sequence[np.ndarray]] = (),
    centroids: np.ndarray | None = None,
    stations: Sequence[tuple[str, float, float, float]] = (),
    gaussians: Sequence[tuple[float, float, float, float, float]] = (),
    H: float | None = None,
) -> dict[str, Any]:
    """A `foxglove.SceneUpdate` of the whole scene at `t_s`.

    Per-vehicle sequences have length N. `cells` are the rings (M, 2) of each cell, `centroids` (K, 2),
    `stations` (id, x, y, radius_m), `gaussians` (mean x, mean y, sigma x, sigma y, weight). Entities:
    `region` (LINE_LOOP), `density` (flat ellipses at 2 sigma), `stations` (cylinders of the charging radius,
    labelled), `voronoi` (cell edges as one LINE_LIST), `centroids` (spheres) and one `vehicle/<id>` per boat
    (an arrow along psi_b coloured by mode, a battery bar whose height is E, coloured green/amber/red by the
    margin h_en, and a label).
    """
    stamp = timestamp(t_s)
    L = style.boat_m
    entities: list[dict[str, Any]] = [_entity(stamp, "region", lines=[style.region_line])]

    if gaussians:
        w_max = max(g[4] for g in gaussians)
        discs = [
            {
                "pose": _pose(mx, my, -0.01),
                "size": {"x": 4.0 * sx, "y": 4.0 * sy, "z": 0.01},
                "bottom_scale": 1.0,
                "top_scale": 1.0,
                "color": {"r": 0.6, "g": 0.2, "b": 0.8, "a": 0.10 + 0.25 * w / w_max},
            }
            for mx, my, sx, sy, w in gaussians
        ]
        entities.append(_entity(stamp, "density", cylinders=discs))

    entities.append(
        _entity(
            stamp,
            "stations",
            cylinders=[
                {
                    "pose": _pose(sx, sy, 0.05 * L),
                    "size": {"x": 2.0 * r, "y": 2.0 * r, "z": 0.1 * L},
                    "bottom_scale": 1.0,
                    "top_scale": 1.0,
                    "color": {"r": 0.2, "g": 0.9, "b": 0.4, "a": 0.45},
                }
                for _sid, sx, sy, r in stations
            ],
            texts=[_text(sx, sy - 0.8 * L, 0.2 * L, sid, 11.0) for sid, sx, sy, _r in stations],
        )
    )

    if len(cells):
        points: list[dict[str, float]] = []
        indices: list[int] = []
        for rings in cells:
            for ring in rings:
                arr = np.asarray(ring, dtype=float)
                if len(arr) > 1 and np.array_equal(arr[0], arr[-1]):
                    arr = arr[:-1]
                m = len(arr)
                if m < 2:
                    continue
                k0 = len(points)
                points.extend({"x": px, "y": py, "z": 0.0} for px, py in arr.tolist())
                for k in range(m):
                    indices.append(k0 + k)
                    indices.append(k0 + (k + 1) % m)
        entities.append(
            _entity(
                stamp,
                "voronoi",
                lines=[_line(LINE_LIST, points, {"r": 0.9, "g": 0.9, "b": 0.9, "a": 0.8}, indices=indices)],
            )
        )
    if centroids is not None and len(centroids):
        d = 0.3 * L
        entities.append(
            _entity(
                stamp,
                "centroids",
                spheres=[
                    {"pose": _pose(cx, cy, 0.0), "size": {"x": d, "y": d, "z": d}, "color": _WHITE}
                    for cx, cy in np.asarray(centroids, dtype=float).tolist()
                ],
            )
        )

    span = max(style.e_max_mv - style.e_min_mv, 1e-9)
    for vid, mode, px, py, yaw, e, h_en in zip(ids, modes, x, y, psi_b, energy_mv, h_en_mv, strict=True):
        frac = min(max((e - style.e_min_mv) / span, 0.0), 1.0)
        bar_h = max(frac * style.bar_height_m, 0.02 * L)
        entities.append(
            _entity(
                stamp,
                f"vehicle/{vid}",
                metadata=[
                    {"key": "mode", "value": mode},
                    {"key": "E_mv", "value": f"{e:.1f}"},
                    {"key": "h_en_mv", "value": f"{h_en:.1f}"},
                ],
                arrows=[
                    {
                        "pose": _pose(
                            px - 0.5 * L * math.cos(yaw), py - 0.5 * L * math.sin(yaw), 0.1 * L, yaw
                        ),
                        "shaft_length": 0.65 * L,
                        "shaft_diameter": 0.18 * L,
                        "head_length": 0.35 * L,
                        "head_diameter": 0.40 * L,
                        "color": _color(_MODE_COLORS.get(mode, (0.7, 0.7, 0.7))),
                    }
                ],
                cubes=[
                    {
                        "pose": _pose(px + 0.6 * L, py + 0.6 * L, bar_h / 2),
                        "size": {"x": 0.2 * L, "y": 0.2 * L, "z": bar_h},
                        "color": style.battery_color(h_en),
                    }
                ],
                texts=[_text(px, py, style.bar_height_m + 0.5 * L, f"{vid} {mode} {e:.0f} mV")],
            )
        )
    if H is not None:
        pts = style.region_line["points"]
        top = max(p["y"] for p in pts)
        left = min(p["x"] for p in pts)
        entities.append(
            _entity(
                stamp, "status", texts=[_text(left, top + 2.0 * L, 0.0, f"t = {t_s:.1f} s   H = {H:.4g}")]
            )
        )
    return {"deletions": [], "entities": entities}
