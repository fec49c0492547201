"""Hard harbours for the run-time guarantees (crowded docks, narrow channels, docks behind islands).

Each builder returns a Scenario whose boats start a little above their reserve, so they go home, queue and
meet each other within the first few hundred seconds. Used by benchmarks/harbour_safety.py and
tests/engine/test_harbour_safety.py.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from shapely.geometry import Point, Polygon

from rsv_engine.mission.scenario import RegionSpec, Scenario, StationSpec, VehicleSpec

__all__ = ["HARBOURS", "channel", "crowd", "island_dock"]


def _fleet(region: Polygon, n: int, stations: list[StationSpec], homes: list[int], *, seed: int,
           slack_mv: tuple[float, float] = (20.0, 250.0), clearance_m: float = 2.0, min_gap_m: float = 4.0,
           box: tuple[float, float, float, float] | None = None, detour: float = 1.3) -> list[VehicleSpec]:
    """n boats at random points of `region` (at least the clearance + 1 m from land, min_gap_m apart), each
    starting with its straight-line reserve (times `detour`) plus a random slack."""
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = box or region.bounds
    inner = region.buffer(-(clearance_m + 1.0))
    pts: list[tuple[float, float]] = []
    while len(pts) < n:
        q = (float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1)))
        if inner.covers(Point(q)) and all(np.hypot(q[0] - a, q[1] - b) >= min_gap_m for a, b in pts):
            pts.append(q)
    out = []
    for i, (q, k) in enumerate(zip(pts, homes, strict=True)):
        st = stations[k].position
        need = 3000.0 + 524.0 + 0.4 * detour * float(np.hypot(q[0] - st[0], q[1] - st[1]))
        e = min(4200.0, need + float(rng.uniform(*slack_mv)))
        out.append(VehicleSpec(id=f"b{i}", position=q, heading_rad=float(rng.uniform(-3.1, 3.1)), energy_mv=e,
                               station=stations[k].id))
    return out


def crowd(n: int = 36, capacity: int = 2, *, seed: int = 1) -> Scenario:
    """n boats on one dock of the given capacity in a 160 m square."""
    ext = [(0.0, 0.0), (160.0, 0.0), (160.0, 160.0), (0.0, 160.0)]
    st = [StationSpec(id="d1", position=(6.0, 80.0), radius_m=1.5, capacity=capacity)]
    vs = _fleet(Polygon(ext), n, st, [0] * n, seed=seed)
    return Scenario(name=f"crowd{n}", region=ext, stations=st, vehicles=vs, duration_s=900.0)


def channel(width_m: float = 7.0, *, n_left: int = 4, n_right: int = 6, seed: int = 2) -> Scenario:
    """Two 60 m basins joined by a 40 m channel of the given width; the only dock (capacity 2) is in the west
    basin, so the east boats cross the channel both ways."""
    lo, hi = 30.0 - width_m / 2, 30.0 + width_m / 2
    ext = [(0.0, 0.0), (60.0, 0.0), (60.0, lo), (100.0, lo), (100.0, 0.0), (160.0, 0.0), (160.0, 60.0),
           (100.0, 60.0), (100.0, hi), (60.0, hi), (60.0, 60.0), (0.0, 60.0)]
    st = [StationSpec(id="d1", position=(6.0, 30.0), radius_m=1.5, capacity=2)]
    region = Polygon(ext)
    left = _fleet(region, n_left, st, [0] * n_left, seed=seed, box=(0, 0, 60, 60))
    right = _fleet(region, n_right, st, [0] * n_right, seed=seed + 1, box=(100, 0, 160, 60), detour=1.1)
    vs = [v.model_copy(update={"id": f"w{i}"}) for i, v in enumerate(left)] + \
        [v.model_copy(update={"id": f"e{i}"}) for i, v in enumerate(right)]
    return Scenario(name=f"channel{width_m:g}", region=ext, stations=st, vehicles=vs, duration_s=900.0)


def island_dock(n: int = 12, *, seed: int = 3) -> Scenario:
    """A dock (capacity 2) in the lee of an island 6 m off the west shore of a 120 m square."""
    ext = [(0.0, 0.0), (120.0, 0.0), (120.0, 120.0), (0.0, 120.0)]
    island = [(14.0, 40.0), (28.0, 40.0), (28.0, 80.0), (14.0, 80.0)]
    st = [StationSpec(id="d1", position=(6.0, 60.0), radius_m=1.5, capacity=2)]
    region = Polygon(ext, [island])
    vs = _fleet(region, n, st, [0] * n, seed=seed, box=(30, 0, 120, 120), detour=1.3)
    return Scenario(name="island_dock", region=RegionSpec(exterior=ext, holes=[island]), stations=st,
                    vehicles=vs, duration_s=900.0)


HARBOURS: dict[str, Callable[[], Scenario]] = {
    "crowd36": crowd,
    "crowd24": lambda: crowd(24, 2, seed=4),
    "channel6": lambda: channel(6.0),
    "channel7": channel,
    "channel10": lambda: channel(10.0, seed=5),
    "island_dock": island_dock,
}
