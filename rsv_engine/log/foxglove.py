"""Foxglove messages in JSON form: `foxglove.SceneUpdate` (the 3D scene) and `foxglove.Log` (events)."""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from itertools import chain
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from rsv_engine.control.modes import MARGIN_WARN_MV, MODE_COLORS, Mode
from rsv_engine.coverage.cvt import flat_rings

if TYPE_CHECKING:
    from rsv_engine.mission.scenario import Scenario

__all__ = [
    "AMBER_MARGIN_MV",
    "FRAME_ID",
    "LEVEL_INFO",
    "LEVEL_WARNING",
    "LINE_LIST",
    "LINE_LOOP",
    "SceneBuilder",
    "draw_decimals",
    "rounded_rings",
    "voronoi_entity",
    "event_log",
    "land_entities",
    "log_message",
    "path_entity",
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
AMBER_MARGIN_MV = MARGIN_WARN_MV

_MODE_COLORS = MODE_COLORS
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


def stamp_json(t_s: float) -> bytes:
    """`timestamp(t_s)` as JSON text."""
    st = timestamp(t_s)
    return b'{"sec":%d,"nsec":%d}' % (st["sec"], st["nsec"])


@functools.lru_cache(maxsize=64)
def escaped_ids(ids: tuple[str, ...], encode: Callable[[Any], bytes]) -> tuple[bytes, ...]:
    """Each id as the inside of its JSON string (what the templates put between quotes)."""
    return tuple(encode(v)[1:-1] for v in ids)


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


_EMPTY: tuple[()] = ()  # shared by every unused primitive list (encodes as [])
_STAMP_PLACEHOLDER = "@@rsv-stamp@@"  # stands for the timestamp in the cached encoding of the static entities
_MARK_X, _MARK_Y = 918273.645, 546372.819  # stand for a centroid's coordinates in marks_json's sphere template
_STATION_COLOR = {"r": 0.2, "g": 0.9, "b": 0.4, "a": 0.45}
_EDGE_COLOR = {"r": 0.9, "g": 0.9, "b": 0.9, "a": 0.8}
_REGION_COLOR = {"r": 0.8, "g": 0.8, "b": 0.8, "a": 1.0}
_MODE_COLOR_DICTS = {mode: _color(rgb) for mode, rgb in _MODE_COLORS.items()}
_OTHER_COLOR = _color((0.7, 0.7, 0.7))


def _color_json(c: dict[str, float]) -> bytes:
    return b'{"r":%r,"g":%r,"b":%r,"a":%r}' % (c["r"], c["g"], c["b"], c["a"])


# The colours of VEHICLE_TEMPLATE (jsonscene's vehicle kernel), as JSON.
_MODE_COLOR_JSON = {mode: _color_json(c) for mode, c in _MODE_COLOR_DICTS.items()}
_OTHER_COLOR_JSON = _color_json(_OTHER_COLOR)
_BATTERY_JSON = tuple(_color_json(c) for c in (_GREEN, _AMBER, _RED))  # indexed by SceneBuilder._battery_level


def rounded_rings(cells: Sequence[Sequence[Any]], decimals: int) -> tuple[list[list[float]], list[list[int]]]:
    """Every ring vertex of `cells` (per cell, its rings (M, 2)) rounded to `decimals`, as one list [x, y],
    and the ring lengths per cell: what /coverage and the scene's `voronoi` both draw, rounded once."""
    flat, lengths, counts = flat_rings(cells)
    lens, ends = lengths.tolist(), np.cumsum(counts).tolist()
    return np.round(flat, decimals).tolist(), [lens[e - c:e] for c, e in zip(counts.tolist(), ends, strict=True)]


def voronoi_entity(stamp: dict[str, int], flat: list[list[float]], lengths: list[list[int]]) -> dict[str, Any]:
    """The scene's `voronoi` entity from `rounded_rings` output: one LINE_LIST of every ring (a closed ring
    without its repeated last vertex, rings of under 2 vertices left out), what jsonscene's kernel writes."""
    points: list[dict[str, float]] = []
    indices: list[int] = []
    k = 0
    for cell in lengths:
        for m in cell:
            ring = flat[k : k + m]
            k += m
            if m > 1 and ring[0] == ring[-1]:
                ring = ring[:-1]  # closed ring: the LINE_LIST closes it through the indices
            n = len(ring)
            if n < 2:
                continue
            k0 = len(points)
            points.extend({"x": px, "y": py, "z": 0.0} for px, py, *_ in ring)
            for i in range(n):
                indices.extend((k0 + i, k0 + (i + 1) % n))
    return _entity(stamp, "voronoi", lines=[_line(LINE_LIST, points, _EDGE_COLOR, indices=indices)])


def draw_decimals(extent_m: float) -> int:
    """Decimals of drawn geometry (scene positions, cell vertices): 1e-4 of the area's extent, so 1 cm in a
    100 m area and 10 cm in a 1 km one, between 1 mm and 1 m. Finer digits are invisible and are most of what
    zstd cannot compress in a log."""
    return int(min(3, max(0, round(4.0 - math.log10(max(extent_m, 1e-9))))))


# One `vehicle/<id>` entity as `vehicle_entities` encodes it: the layout jsonscene's vehicle kernel fills (its
# program, `jsonscene.VehicleProgram`, is read from it), the %-directives in this order:
# stamp, id, mode, E (%.1f), h_en (%.1f), arrow x, y, z, qz, qw, the arrow's sizes, mode colour, bar x, y, z,
# bar width twice, bar height, battery colour, label x, y, z, id, mode, E (%.0f) (see vehicle_template_slots).
VEHICLE_TEMPLATE = (
    b'{"timestamp":%b,"frame_id":"map","id":"vehicle/%b","lifetime":{"sec":0,"nsec":0},'
    b'"frame_locked":false,"metadata":[{"key":"mode","value":"%b"},'
    b'{"key":"E_mv","value":"%.1f"},{"key":"h_en_mv","value":"%.1f"}],"arrows":[{"pose":{"position":'
    b'{"x":%r,"y":%r,"z":%r},"orientation":{"x":0.0,"y":0.0,"z":%r,"w":%r}},%b"color":%b}],'
    b'"cubes":[{"pose":{"position":{"x":%r,"y":%r,"z":%r},"orientation":{"x":0.0,"y":0.0,"z":0.0,'
    b'"w":1.0}},"size":{"x":%r,"y":%r,"z":%r},"color":%b}],"spheres":[],"cylinders":[],"lines":[],'
    b'"triangles":[],"texts":[{"pose":{"position":'
    b'{"x":%r,"y":%r,"z":%r},"orientation":{"x":0.0,"y":0.0,"z":0.0,"w":1.0}},"billboard":true,'
    b'"font_size":13.0,"scale_invariant":true,"color":{"r":1.0,"g":1.0,"b":1.0,"a":1.0},'
    b'"text":"%b %b %.0f mV"}],"models":[]}'
)  # fmt: skip
BATTERY_JSON = _BATTERY_JSON
_MODE_NAMES = tuple(m.name for m in Mode)
_MODE_CODE = {name: code for code, name in enumerate(_MODE_NAMES)}


def mode_color_json(mode: str) -> bytes:
    """The vehicle arrow's colour of a mode, as JSON."""
    return _MODE_COLOR_JSON.get(mode, _OTHER_COLOR_JSON)


def vehicle_template_slots(builder: SceneBuilder) -> list[tuple[str, Any]]:
    """What fills each directive of VEHICLE_TEMPLATE (for jsonscene's compiled writer): ("num", column of
    `_vehicle_numbers`), ("const", its text) or a name (stamp, id, mode, color, battery, energy1, h_en1,
    energy0: E and h_en with one decimal, E with none)."""
    arrow_z, bar_w = b"%r" % builder._arrow_z, b"%r" % builder._bar_w
    return [("stamp", None), ("id", None), ("mode", None), ("energy1", None), ("h_en1", None), ("num", 2),
            ("num", 3), ("const", arrow_z), ("num", 4), ("num", 5), ("const", builder._arrow_json), ("color", None),
            ("num", 6), ("num", 7), ("num", 8), ("const", bar_w), ("const", bar_w), ("num", 9), ("battery", None),
            ("num", 0), ("num", 1), ("num", 10), ("id", None), ("mode", None), ("energy0", None)]


class SceneBuilder:
    """Builds the `foxglove.SceneUpdate` of a run; what only an edit can change is computed once.

    Sizes scale with the region (a boat is 1/40 of its extent), so a 100 m square and a 5 km bay both read
    well. Entities: `region` (LINE_LOOP), `density` (flat ellipses at 2 sigma, Gaussian mixtures only),
    `stations` (cylinders of the charging radius, labelled), `voronoi` (cell edges as one LINE_LIST),
    `centroids` (spheres), `status` (t and H) and one `vehicle/<id>` per boat: an arrow along psi_b coloured
    by mode, a battery bar whose height is E (empty at E_min, 2 boat lengths at E_max) coloured green / amber
    / red by the margin h_en, and a label.
    """

    def __init__(
        self,
        region: Sequence[Sequence[float]],
        *,
        e_min_mv: float,
        e_max_mv: float,
        trigger_mv: float,
        stations: Sequence[tuple[str, float, float, float]] = (),
        gaussians: Sequence[tuple[float, float, float, float, float]] = (),
    ) -> None:
        """`stations` are (id, x, y, radius_m); `gaussians` (mean x, mean y, sigma x, sigma y, weight)."""
        pts = np.asarray(region, dtype=float)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        L = self.boat_m = max(float(np.max(hi - lo)) / 40.0, 0.25)  # boat (arrow) length, m
        self.decimals = d = draw_decimals(float(np.max(hi - lo)))
        # 10**decimals of the rows of _vehicle_numbers: positions as drawn, quaternion 1e-3, bar height finer.
        self._vehicle_scale = np.array([10.0**d] * 4 + [1000.0] * 2 + [10.0**d] * 2 + [10.0 ** (d + 1)] * 3)[:, None]
        self.bar_height_m = 2.0 * L  # battery bar height at E = E_max, m
        self.e_min_mv, self.e_max_mv, self.trigger_mv = e_min_mv, e_max_mv, trigger_mv
        self._status_xy = (float(lo[0]), float(hi[1]) + 2.0 * L)
        ring = [{"x": float(x), "y": float(y), "z": 0.0} for x, y in pts]
        static: list[dict[str, Any]] = [
            _entity(_STAMP_PLACEHOLDER, "region",  # type: ignore[arg-type]
                    lines=[_line(LINE_LOOP, ring, _REGION_COLOR, thickness_px=2.0)])
        ]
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
            static.append(_entity(_STAMP_PLACEHOLDER, "density", cylinders=discs))  # type: ignore[arg-type]
        static.append(
            _entity(
                _STAMP_PLACEHOLDER,  # type: ignore[arg-type]
                "stations",
                cylinders=[
                    {
                        "pose": _pose(sx, sy, 0.05 * L),
                        "size": {"x": 2.0 * r, "y": 2.0 * r, "z": 0.1 * L},
                        "bottom_scale": 1.0,
                        "top_scale": 1.0,
                        "color": _STATION_COLOR,
                    }
                    for _sid, sx, sy, r in stations
                ],
                texts=[_text(sx, sy - 0.8 * L, 0.2 * L, sid, 11.0) for sid, sx, sy, _r in stations],
            )
        )
        self._static = static
        self._static_bytes: dict[Callable[[Any], bytes], bytes] = {}
        # Per-vehicle constants.
        self._arrow_back = 0.5 * L  # the arrow is centred on the boat: its tail half a length behind
        self._arrow_z = 0.1 * L
        self._bar_offset = 0.6 * L
        self._bar_w = 0.2 * L
        self._bar_min = 0.02 * L
        self._label_z = self.bar_height_m + 0.5 * L
        self._sphere = {"x": 0.3 * L, "y": 0.3 * L, "z": 0.3 * L}
        # The arrow's sizes, m, rounded to 1 mm: a product such as 0.18 * 2.5 is not exact in float64 and would be
        # written with 17 digits in every scene.
        self._arrow_sizes = tuple(round(f * L, 3) for f in (0.65, 0.18, 0.35, 0.40))
        self._arrow_json = (b'"shaft_length":%r,"shaft_diameter":%r,"head_length":%r,"head_diameter":%r,'
                            % self._arrow_sizes)  # in vehicle_entities_json
        self._vehicle_program: Any = None  # jsonscene.VehicleProgram of this builder (made at first use)
        self._voronoi_template: list[bytes] | None = None  # voronoi_json's entity, split at its timestamp
        self._marks_template: tuple[bytes, ...] | None = None  # marks_json's pieces

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> SceneBuilder:
        b = scenario.battery
        builder = cls(
            scenario.exterior(),
            e_min_mv=b.e_min_mv,
            e_max_mv=b.e_max_mv,
            trigger_mv=scenario.gains.barrier.trigger_mv,
            stations=[(s.id, float(s.position[0]), float(s.position[1]), float(s.radius_m)) for s in scenario.stations],
            gaussians=[(c.mean[0], c.mean[1], c.sigma[0], c.sigma[1], c.weight) for c in scenario.density.components],
        )
        builder._static.extend(land_entities(_STAMP_PLACEHOLDER, scenario))  # real waters (water.py)
        return builder

    def battery_color(self, h_en_mv: float) -> dict[str, float]:
        return (_GREEN, _AMBER, _RED)[self._battery_level(h_en_mv)]

    def static_entities(self, stamp: dict[str, int]) -> list[dict[str, Any]]:
        """Region, density and stations at `stamp`."""
        return [{**ent, "timestamp": stamp} for ent in self._static]

    def dynamic_entities(
        self,
        t_s: float,
        stamp: dict[str, int],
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
        H: float | None = None,
        paths: Sequence[np.ndarray] = (),
    ) -> list[dict[str, Any]]:
        """Voronoi edges, centroids, status and the vehicles. Per-vehicle sequences have length N; `cells`
        are the rings (M, 2) of each cell, `centroids` (K, 2)."""
        return self.cell_entities(t_s, stamp, cells=cells, centroids=centroids, H=H, paths=paths) + \
            self.vehicle_entities(stamp, ids=ids, modes=modes, x=x, y=y, psi_b=psi_b, energy_mv=energy_mv,
                                  h_en_mv=h_en_mv)

    def cell_entities(
        self,
        t_s: float,
        stamp: dict[str, int],
        *,
        cells: Sequence[Sequence[np.ndarray]] = (),
        centroids: np.ndarray | None = None,
        H: float | None = None,
        paths: Sequence[np.ndarray] = (),
    ) -> list[dict[str, Any]]:
        """Planned paths, Voronoi edges and centroids (to `decimals`) and the status text."""
        out: list[dict[str, Any]] = []
        if len(paths):
            out.append(path_entity(stamp, paths))
        d = self.decimals
        if len(cells):
            out.append(voronoi_entity(stamp, *rounded_rings(cells, d)))
        if centroids is not None and len(centroids):
            size = self._sphere
            spheres = [
                {"pose": {"position": {"x": cx, "y": cy, "z": 0.0}, "orientation": _IDENTITY}, "size": size,
                 "color": _WHITE}
                for cx, cy in np.round(np.asarray(centroids, dtype=float), d).tolist()
            ]  # fmt: skip
            out.append(_entity(stamp, "centroids", spheres=spheres))
        if H is not None:
            sx, sy = self._status_xy
            out.append(_entity(stamp, "status", texts=[_text(sx, sy, 0.0, f"t = {t_s:.1f} s   H = {H:.4g}")]))

        return out

    def _vehicle_numbers(
        self, x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray, psi_b: Sequence[float] | np.ndarray,
        energy_mv: Sequence[float] | np.ndarray,
    ) -> np.ndarray:
        """Rows (N, 11) px, py, arrow x, arrow y, qz, qw, bar x, bar y, bar z, bar height, label z: drawn to
        `decimals` and 1e-3 of the unit quaternion (what a 3D view shows)."""
        v = np.array([x, y, psi_b, energy_mv], dtype=float)  # (4, N)
        yaw = v[2]
        span = max(self.e_max_mv - self.e_min_mv, 1e-9)
        rows = np.empty((11, v.shape[1]))
        rows[0:2] = v[0:2]
        rows[2:4] = v[0:2] - self._arrow_back * np.stack((np.cos(yaw), np.sin(yaw)))
        rows[4], rows[5] = np.sin(0.5 * yaw), np.cos(0.5 * yaw)
        rows[6:8] = v[0:2] + self._bar_offset
        rows[9] = np.maximum(np.clip((v[3] - self.e_min_mv) / span, 0.0, 1.0) * self.bar_height_m, self._bar_min)
        rows[8] = 0.0  # (set below from the rounded bar height; not left uninitialised for the product)
        rows[10] = self._label_z
        rows = np.rint(rows * self._vehicle_scale) / self._vehicle_scale  # np.round row by row
        rows[8] = 0.5 * rows[9]
        return rows.T

    def vehicle_entities(
        self, stamp: dict[str, int], *, ids: Sequence[str], modes: Sequence[str], x: Sequence[float],
        y: Sequence[float], psi_b: Sequence[float], energy_mv: Sequence[float], h_en_mv: Sequence[float],
    ) -> list[dict[str, Any]]:
        """One `vehicle/<id>` entity per boat: arrow along psi_b coloured by mode, battery bar, label."""
        w, az = self._bar_w, self._arrow_z
        shaft_l, shaft_d, head_l, head_d = self._arrow_sizes
        out = []
        for vid, mode, e, h_en, (px, py, ax, ay, qz, qw, bx, by, bz, bh, lz) in zip(
            ids, modes, energy_mv, h_en_mv, self._vehicle_numbers(x, y, psi_b, energy_mv).tolist(), strict=True
        ):
            out.append({
                "timestamp": stamp, "frame_id": FRAME_ID, "id": f"vehicle/{vid}", "lifetime": _ZERO_DURATION,
                "frame_locked": False,
                "metadata": [{"key": "mode", "value": mode}, {"key": "E_mv", "value": f"{e:.1f}"},
                             {"key": "h_en_mv", "value": f"{h_en:.1f}"}],
                "arrows": [{
                    "pose": {"position": {"x": ax, "y": ay, "z": az}, "orientation": {"x": 0.0, "y": 0.0, "z": qz,
                                                                                       "w": qw}},
                    "shaft_length": shaft_l, "shaft_diameter": shaft_d, "head_length": head_l,
                    "head_diameter": head_d, "color": _MODE_COLOR_DICTS.get(mode, _OTHER_COLOR),
                }],
                "cubes": [{"pose": {"position": {"x": bx, "y": by, "z": bz}, "orientation": _IDENTITY},
                           "size": {"x": w, "y": w, "z": bh}, "color": self.battery_color(h_en)}],
                "spheres": _EMPTY, "cylinders": _EMPTY, "lines": _EMPTY, "triangles": _EMPTY,
                "texts": [{"pose": {"position": {"x": px, "y": py, "z": lz}, "orientation": _IDENTITY},
                           "billboard": True, "font_size": 13.0, "scale_invariant": True, "color": _WHITE,
                           "text": f"{vid} {mode} {e:.0f} mV"}],
                "models": _EMPTY,
            })  # fmt: skip
        return out

    def vehicle_entities_json(
        self, stamp: dict[str, int], stamp_json: bytes, encode: Callable[[Any], bytes], *, ids: Sequence[str],
        modes: Sequence[str],
        x: Sequence[float], y: Sequence[float], psi_b: Sequence[float], energy_mv: Sequence[float],
        h_en_mv: Sequence[float],
    ) -> bytes:
        """`vehicle_entities` as JSON (comma-separated entities): jsonscene's kernel where it is loaded and
        accepts the values (finite, modes of Mode), else the dicts encoded (the same bytes)."""
        codes = [_MODE_CODE.get(m, -1) for m in modes]
        if min(codes, default=0) >= 0:
            compiled = self.vehicles_json_batch([stamp_json], encode, ids=ids, modes=[codes], x=[x], y=[y],
                                                psi_b=[psi_b], energy_mv=[energy_mv], h_en_mv=[h_en_mv])
            if compiled is not None and compiled[0] is not None:
                return compiled[0]
        return encode(self.vehicle_entities(stamp, ids=ids, modes=modes, x=x, y=y, psi_b=psi_b,
                                            energy_mv=energy_mv, h_en_mv=h_en_mv))[1:-1]

    def _voronoi_parts(self, encode: Callable[[Any], bytes]) -> list[bytes]:
        """The `voronoi` entity with no points, split at its timestamp (voronoi_json's template)."""
        template = self._voronoi_template
        if template is None:
            ent = encode(_entity(_STAMP_PLACEHOLDER, "voronoi",  # type: ignore[arg-type]
                                 lines=[_line(LINE_LIST, [], _EDGE_COLOR, indices=[])]))
            template = self._voronoi_template = ent.split(b'"' + _STAMP_PLACEHOLDER.encode() + b'"')
        return template

    def marks_json(self, t_s: float, stamp_json: bytes, encode: Callable[[Any], bytes], centroids: Any,
                   H: float | None) -> bytes:
        """cell_entities' `centroids` and `status` entities (no paths, no cells) as JSON, the same bytes, through
        templates made from the dict form: the per-message part is the stamp, the numbers and the text."""
        return self.marks_json_batch([t_s], [stamp_json], encode, [centroids], [H])[0]

    def marks_json_batch(self, times: Sequence[float], stamps_json: Sequence[bytes], encode: Callable[[Any], bytes],
                         centroids: Sequence[Any], Hs: Sequence[float | None]) -> list[bytes]:
        """marks_json of K messages (times, stamps as JSON, centroids (N, 2) or None, H or None, each (K,)):
        the centroids of all rounded and written by one encode call."""
        tpl = self._marks_template
        if tpl is None:
            stamp = b'"' + _STAMP_PLACEHOLDER.encode() + b'"'
            sx, sy = self._status_xy
            sphere = encode({"pose": {"position": {"x": _MARK_X, "y": _MARK_Y, "z": 0.0}, "orientation": _IDENTITY},
                             "size": self._sphere, "color": _WHITE})
            s0, rest = sphere.split(encode(_MARK_X))
            s1, s2 = rest.split(encode(_MARK_Y))
            c0, rest = encode(_entity(_STAMP_PLACEHOLDER, "centroids")).split(stamp)  # type: ignore[arg-type]
            c1, c2 = rest.split(b'"spheres":[]')
            status = encode(_entity(_STAMP_PLACEHOLDER, "status",  # type: ignore[arg-type]
                                    texts=[_text(sx, sy, 0.0, _STAMP_PLACEHOLDER)]))
            t0, t1, t2 = status.split(stamp)
            tpl = self._marks_template = (s0, s1, s2, c0, c1 + b'"spheres":[', b"]" + c2, t0, t1, t2)
        s0, s1, s2, c0, c1, c2, t0, t1, t2 = tpl
        drawn = [np.asarray(c, dtype=float).reshape(-1, 2) for c in centroids if c is not None and len(c)]
        nums = encode(np.round(np.concatenate(drawn), self.decimals).ravel().tolist())[1:-1].split(b",") if drawn \
            else []
        out, k0 = [], 0
        for t_s, stamp_json, c, H in zip(times, stamps_json, centroids, Hs, strict=True):
            parts = []
            if c is not None and len(c):
                xy = nums[k0:k0 + 2 * len(c)]
                k0 += 2 * len(c)
                parts.append(c0 + stamp_json + c1
                             + b",".join(s0 + x + s1 + y + s2 for x, y in zip(xy[0::2], xy[1::2], strict=True)) + c2)
            if H is not None:
                parts.append(t0 + stamp_json + t1 + encode(f"t = {t_s:.1f} s   H = {H:.4g}") + t2)
            out.append(b",".join(parts))
        return out

    def voronoi_json_batch(self, stamps_json: Sequence[bytes], encode: Callable[[Any], bytes],
                           flats: Sequence[tuple[Any, Any, Any]]) -> list[bytes] | None:
        """voronoi_json's entity of K messages (their stamps as JSON, each one's raw cells as
        coverage.flat_rings gives them: vertices (M, 2), ring lengths, rings per site) from one jsonscene
        kernel call (the same bytes), or None (the kernel missing or declining)."""
        from rsv_engine.log import jsonscene

        if not jsonscene.available():
            return None
        flat, lengths = ((flats[0][0], flats[0][1]) if len(flats) == 1 else  # (one message: no copy)
                         (np.concatenate([f[0] for f in flats] or [np.zeros((0, 2))]),
                          np.concatenate([f[1] for f in flats] or [np.zeros(0, dtype=np.int64)])))
        counts = [len(f[1]) for f in flats]
        template = cast(tuple[bytes, bytes], tuple(self._voronoi_parts(encode)))  # split at its one stamp
        return jsonscene.voronoi_json(template, stamps_json, flat, lengths, counts, self.decimals)

    def vehicles_json_batch(self, stamps_json: Sequence[bytes], encode: Callable[[Any], bytes], *,
                            ids: Sequence[str], modes: Any, x: Any, y: Any, psi_b: Any, energy_mv: Any,
                            h_en_mv: Any) -> list[bytes | None] | None:
        """vehicle_entities_json of K scene messages at once (their stamps as JSON (K,); mode codes and the
        values (K, N)): the numbers computed in one pass, the JSON by one jsonscene kernel call (the same
        bytes). None, or None for a message, where the kernel is not loaded or declines (non-finite values, a
        mode code outside Mode): vehicle_entities_json's template then."""
        from rsv_engine.log import jsonscene

        if not jsonscene.available():
            return None
        xa = np.asarray(x, dtype=float)
        k, n = xa.shape
        numbers = self._vehicle_numbers(xa.ravel(), np.ravel(y), np.ravel(psi_b), np.ravel(energy_mv))
        values = np.empty((k, n, 13))
        values[:, :, :11] = numbers.reshape(k, n, 11)
        values[:, :, 11] = energy_mv
        values[:, :, 12] = h_en_mv
        if not np.isfinite(values).all():
            return None
        prog = self._vehicle_program
        if prog is None:
            prog = self._vehicle_program = jsonscene.VehicleProgram(self, _MODE_NAMES)
        h = values[..., 12]
        levels = np.where(h <= self.trigger_mv, 2, np.where(h <= AMBER_MARGIN_MV, 1, 0))
        return jsonscene.vehicles_json(prog, stamps_json, escaped_ids(tuple(ids), encode),
                                       np.asarray(modes, dtype=np.int64), levels, values)

    def _battery_level(self, h_en_mv: float) -> int:
        return 2 if h_en_mv <= self.trigger_mv else 1 if h_en_mv <= AMBER_MARGIN_MV else 0

    def message(self, t_s: float, **dynamic: Any) -> dict[str, Any]:
        """The whole `foxglove.SceneUpdate` at `t_s` (keyword arguments as for `dynamic_entities`)."""
        stamp = timestamp(t_s)
        return {"deletions": [], "entities": self.static_entities(stamp) + self.dynamic_entities(t_s, stamp, **dynamic)}

    def static_ids(self) -> tuple[str, ...]:
        """Ids of the static entities (area, land, density, stations)."""
        return tuple(ent["id"] for ent in self._static)

    def encode(
        self, t_s: float, encode: Callable[[Any], bytes], *, with_static: bool = True, deleted: Sequence[str] = (),
        **dynamic: Any,
    ) -> bytes:
        """`message(...)` as JSON bytes with `encode`; the static entities (encoded once and reused) only
        `with_static`: they have lifetime 0, so Foxglove keeps them until they are replaced. `deleted` are
        ids of entities sent before that no longer exist (deleted by id)."""
        stamp = timestamp(t_s)
        ts = stamp_json(t_s)
        parts = []
        if with_static:
            static = self._static_bytes.get(encode)
            if static is None:
                static = self._static_bytes[encode] = encode(self._static)[1:-1]
            parts.append(static.replace(b'"' + _STAMP_PLACEHOLDER.encode() + b'"', ts))
        vehicles_text = dynamic.pop("vehicles_text", None)  # vehicles_json_batch's text of this message
        vehicle_keys = ("ids", "modes", "x", "y", "psi_b", "energy_mv", "h_en_mv")
        vehicles = {k: dynamic.pop(k, None) for k in vehicle_keys}
        vor_text = dynamic.pop("voronoi_text", None)  # voronoi_json_batch's text of this message
        rounded = dynamic.pop("cells_rounded", None)
        raw = dynamic.pop("cells_raw", None)  # the rings as the partition has them (compiled path)
        if vor_text is not None or rounded is not None or raw is not None:  # the Voronoi edges (paths first)
            paths = dynamic.pop("paths", ())
            if len(paths):
                parts.append(encode(path_entity(stamp, paths)))
            vor = vor_text
            if vor is None and raw is not None:
                # [None]: no text where the kernel declines (the dict form below then)
                vor = (self.voronoi_json_batch([ts], encode, [flat_rings(raw)]) or [None])[0]  # type: ignore[list-item]
            if vor is None:  # the kernel not loaded (or declining): the dict form, the same bytes
                vor = encode(voronoi_entity(stamp, *(rounded if rounded is not None else
                                                     rounded_rings(raw, self.decimals))))
            parts.append(vor)
            dynamic.pop("cells", None)
        marks_text = dynamic.pop("marks_text", None)  # marks_json_batch's text of this message
        if marks_text is not None and dynamic.keys() <= {"centroids", "H"}:
            dyn = marks_text
        elif dynamic.keys() <= {"centroids", "H"}:
            dyn = self.marks_json(t_s, ts, encode, dynamic.get("centroids"), dynamic.get("H"))
        else:
            dyn = encode(self.cell_entities(t_s, stamp, **dynamic))[1:-1]
        if dyn:
            parts.append(dyn)
        if vehicles_text is not None:
            parts.append(vehicles_text)
        elif len(vehicles["ids"]):
            parts.append(self.vehicle_entities_json(stamp, ts, encode, **vehicles))
        deletions = encode([{"timestamp": stamp, "type": 0, "id": i} for i in deleted])  # 0: MATCHING_ID
        return b'{"deletions":' + deletions + b',"entities":[' + b",".join(p for p in parts if p) + b"]}"


# --- real waters: land, the clearance line, planned paths ----------------------------------------------

_LAND_COLOR = {"r": 0.45, "g": 0.38, "b": 0.25, "a": 0.9}
_CLEARANCE_COLOR = {"r": 1.0, "g": 0.55, "b": 0.1, "a": 0.7}
_PATH_COLOR = {"r": 0.95, "g": 0.95, "b": 0.3, "a": 0.9}
LAND_MARGIN = 0.08  # land is drawn this fraction of the area's extent beyond the water


def land_entities(stamp: Any, scenario: Scenario) -> list[dict[str, Any]]:
    """Static entities of a scenario's land: `land` (the area around the water and the islands, as
    triangles) and `clearance` (the line `clearance_m` from land that boats keep inside, LINE_LOOPs)."""
    import shapely
    from shapely.geometry import Polygon, box

    from rsv_engine.world.water import Water

    water = scenario.polygon()
    x0, y0, x1, y1 = water.bounds
    pad = LAND_MARGIN * max(x1 - x0, y1 - y0)
    land = box(x0 - pad, y0 - pad, x1 + pad, y1 + pad).difference(Polygon(water.exterior))
    land = shapely.union(land, shapely.union_all([Polygon(r) for r in water.interiors])) if water.interiors else land
    tris = shapely.get_parts(shapely.constrained_delaunay_triangles(land))
    points: list[dict[str, float]] = []
    for t in tris:
        c = np.asarray(t.exterior.coords)[:3]
        points.extend({"x": float(px), "y": float(py), "z": -0.02} for px, py in c[:, :2])
    out = [_entity(stamp, "land", triangles=[{"pose": _pose(0.0, 0.0), "points": points, "color": _LAND_COLOR,
                                               "colors": [], "indices": []}])]
    rings = Water(water, clearance_m=scenario.clearance_m).clearance_rings() if scenario.clearance_m > 0 else []
    lines = [_line(LINE_LOOP, [{"x": float(px), "y": float(py), "z": 0.0} for px, py in r[:-1]], _CLEARANCE_COLOR,
                   thickness_px=1.0) for r in rings if len(r) > 3]
    out.append(_entity(stamp, "clearance", lines=lines))
    return out


def path_entity(stamp: dict[str, int], paths: Sequence[np.ndarray]) -> dict[str, Any]:
    """Dynamic entity `paths`: each boat's planned path (its vertices (K, 2), boat first) as one LINE_LIST."""
    points: list[dict[str, float]] = []
    indices: list[int] = []
    for path in paths:
        pts = np.asarray(path, dtype=float).tolist()
        if len(pts) < 3:
            continue  # a straight run to the target: the arrow already says it
        k0 = len(points)
        points.extend({"x": px, "y": py, "z": 0.05} for px, py in pts)
        indices.extend(chain.from_iterable((k0 + i, k0 + i + 1) for i in range(len(pts) - 1)))
    return _entity(stamp, "paths", lines=[_line(LINE_LIST, points, _PATH_COLOR, indices=indices)] if points else [])


def scene_update(t_s: float, builder: SceneBuilder, **dynamic: Any) -> dict[str, Any]:
    """A `foxglove.SceneUpdate` of the whole scene at `t_s` (see `SceneBuilder.dynamic_entities`)."""
    return builder.message(t_s, **dynamic)
