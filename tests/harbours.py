"""A seeded battery of hard harbours, and a log checker that does not use the engine's code.

`battery(seed)` gives scenario dicts (plain JSON, no engine types) of the classes that break naive coverage
control: narrow channels with two-way traffic, zig-zag and dog-leg inlets, docks behind islands, comb
harbours with piers, crowds of 24-40 boats on one or two docks, an island inside a cell with a hotspot
behind it, strong disturbances near the coast, thin islands with gaps just above twice the clearance, and
real-shaped harbours given in lon/lat. Each case says whether it is meant to be feasible; the infeasible ones
(a boat below its reserve, a basin behind a gap narrower than twice the clearance, an overloaded dock, a boat
cut off from its dock) must be caught by the plan-time check.

`check_log(path)` opens a run's MCAP log with the `mcap` reader and checks every sampled position with
shapely and numpy alone: depth on land, pairwise separation, and the logged margins h_en.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely
from shapely.geometry import LineString, Point, Polygon, box
from shapely.geometry.polygon import orient

__all__ = ["CLASSES", "Harbour", "LogCheck", "battery", "check_log", "sample"]

CLEARANCE_M = 2.0
D_SAFE_M = 2.0
LAND_TOL_M = 0.1  # depth on land allowed (the bound)
SEP_TOL_M = 0.1  # separation below d_safe allowed
H_EN_TOL_MV = -1.0  # the lowest margin allowed
EARTH_RADIUS_M = 6_371_008.8


@dataclass(frozen=True)
class Harbour:
    """One battery case: the scenario (a dict for Scenario.model_validate), its class, whether it is meant to
    be feasible, and what makes it hard."""

    name: str
    cls: str
    scenario: dict[str, Any]
    feasible: bool
    note: str = ""


@dataclass
class LogCheck:
    """What the log shows: the worst of each invariant and how many samples broke it."""

    n_samples: int = 0
    min_separation_m: float = math.inf
    max_land_depth_m: float = 0.0
    min_h_en_mv: float = math.inf
    separation_violations: int = 0
    land_violations: int = 0
    energy_violations: int = 0
    first: list[str] = field(default_factory=list)

    @property
    def violations(self) -> int:
        return self.separation_violations + self.land_violations + self.energy_violations


# --- geometry helpers --------------------------------------------------------------------------------------


def _rings(poly: Polygon) -> tuple[list[list[float]], list[list[list[float]]]]:
    poly = orient(poly.simplify(0.01), sign=1.0)
    ext = [[round(x, 3), round(y, 3)] for x, y in list(poly.exterior.coords)[:-1]]
    holes = [[[round(x, 3), round(y, 3)] for x, y in list(r.coords)[:-1]] for r in poly.interiors]
    return ext, holes


def _inlet(points: list[tuple[float, float]], width: float) -> Polygon:
    return LineString(points).buffer(width / 2, cap_style="flat", join_style="mitre", mitre_limit=4.0)


def _free_points(rng: np.random.Generator, water: Polygon, n: int, *, avoid: list[tuple[float, float]],
                 gap: float = D_SAFE_M + 2.0, inset: float = CLEARANCE_M + 1.5,
                 within: Polygon | None = None) -> list[tuple[float, float]]:
    """n points in `water` at least `inset` from land, `gap` apart and from `avoid` (docks)."""
    area = water.buffer(-inset)
    if within is not None:
        area = area.intersection(within)
    x0, y0, x1, y1 = area.bounds
    pts: list[tuple[float, float]] = []
    tries = 0
    while len(pts) < n:
        tries += 1
        if tries > 200_000:
            raise RuntimeError("no room for the boats")
        p = (float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1)))
        if not area.contains(Point(p)):
            continue
        if any(math.dist(p, q) < gap for q in pts) or any(math.dist(p, q) < gap + 2.0 for q in avoid):
            continue
        pts.append((round(p[0], 2), round(p[1], 2)))
    return pts


def _scenario(name: str, water: Polygon, docks: list[dict[str, Any]], boats: list[tuple[float, float]],
              homes: list[str], energies: list[float], *, duration_s: float, rng: np.random.Generator,
              density: dict[str, Any] | None = None, **extra: Any) -> dict[str, Any]:
    ext, holes = _rings(water)
    vehicles = [
        {"id": f"b{i + 1}", "position": list(p), "heading_rad": round(float(rng.uniform(-math.pi, math.pi)), 3),
         "energy_mv": round(float(e), 1), "station": h}
        for i, (p, h, e) in enumerate(zip(boats, homes, energies, strict=True))
    ]
    d: dict[str, Any] = {
        "name": name[:64], "region": {"exterior": ext, "holes": holes}, "clearance_m": CLEARANCE_M,
        "d_safe_m": D_SAFE_M, "stations": docks, "vehicles": vehicles, "duration_s": float(duration_s),
    }
    if density is not None:
        d["density"] = density
    d.update(extra)
    return d


def _energies(rng: np.random.Generator, n: int, lo: float = 3600.0, hi: float = 4150.0) -> list[float]:
    """Start energies spread over [lo, hi] (mV): boats return at different times within the run."""
    e = np.linspace(lo, hi, n)
    rng.shuffle(e)
    return [float(x) for x in e]


def _dock(id_: str, xy: tuple[float, float], capacity: int = 1, radius: float | None = None) -> dict[str, Any]:
    if radius is None:  # 1.5 m, or the disk that fits the berths d_safe + 0.9 m apart (rsv check's bound)
        radius = 1.5 if capacity <= 1 else max(1.5, math.ceil(
            ((D_SAFE_M + 0.9) / (2.0 * math.sin(math.pi / capacity)) + 0.3) * 10.0) / 10.0)
    return {"id": id_, "position": [round(xy[0], 3), round(xy[1], 3)], "radius_m": radius, "capacity": capacity}


def _hotspot(xy: tuple[float, float], sigma: float, weight: float = 4.0, floor: float = 0.2) -> dict[str, Any]:
    return {"kind": "gaussian_mixture", "floor": floor,
            "components": [{"mean": [round(xy[0], 2), round(xy[1], 2)], "sigma": [sigma, sigma], "weight": weight}]}


# --- the classes -------------------------------------------------------------------------------------------


def narrow_channel(rng: np.random.Generator, k: int, duration_s: float) -> Harbour:
    """Two basins joined by a 6-10 m channel; the dock in one, a hotspot in the other: two-way traffic."""
    w = [6.0, 7.0, 8.0, 10.0][k % 4]
    length = float(rng.uniform(35, 60))
    west, east = box(0, 0, 50, 50), box(50 + length, 0, 100 + length, 50)
    water = west.union(east).union(box(49, 25 - w / 2, 51 + length, 25 + w / 2))
    n = int(rng.integers(6, 9))
    docks = [_dock("d1", (6.0, 25.0), capacity=2)]
    boats = (_free_points(rng, water, n // 2, avoid=[(6.0, 25.0)], within=west)
             + _free_points(rng, water, n - n // 2, avoid=[], within=east))
    sc = _scenario(f"channel-{w:g}m-{k}", water, docks, boats, ["d1"] * n, _energies(rng, n), duration_s=duration_s,
                   rng=rng, density=_hotspot((75 + length, 25), 10.0))
    return Harbour(sc["name"], "narrow_channel", sc, True, f"{w:g} m channel, {length:.0f} m long, {n} boats")


def zigzag_inlet(rng: np.random.Generator, k: int, duration_s: float) -> Harbour:
    """An inlet with three bends, the dock at its head, the boats out in the bay."""
    w = float(rng.uniform(10, 14))
    amp = float(rng.uniform(12, 18))
    bay = box(0, 0, 110, 60)
    pts = [(55.0, 58.0), (55.0 + amp, 80.0), (55.0 - amp, 102.0), (55.0 + amp, 124.0), (55.0 + amp, 140.0)]
    water = bay.union(_inlet(pts, w))
    head = (55.0 + amp, 137.0 - w / 2)
    docks = [_dock("head", head, capacity=1)]
    n = int(rng.integers(4, 7))
    boats = _free_points(rng, water, n, avoid=[head], within=bay)
    sc = _scenario(f"zigzag-{k}", water, docks, boats, ["head"] * n, _energies(rng, n), duration_s=duration_s,
                   rng=rng)
    return Harbour(sc["name"], "zigzag_inlet", sc, True, f"{w:.1f} m inlet, 3 bends, {n} boats")


def dogleg_inlet(rng: np.random.Generator, k: int, duration_s: float) -> Harbour:
    """A dog-leg inlet (one sharp bend) 10-12 m wide, docks at its head and in the bay."""
    w = float(rng.uniform(10, 12))
    bay = box(0, 0, 100, 70)
    pts = [(20.0, 68.0), (20.0, 110.0), (80.0, 110.0)]
    water = bay.union(_inlet(pts, w))
    head = (78.0 - w / 2, 110.0)
    docks = [_dock("head", head), _dock("bay", (95.0, 5.0))]
    n = int(rng.integers(4, 7))
    boats = _free_points(rng, water, n, avoid=[head, (95.0, 5.0)], within=bay)
    homes = ["head" if i % 2 == 0 else "bay" for i in range(n)]
    sc = _scenario(f"dogleg-{k}", water, docks, boats, homes, _energies(rng, n), duration_s=duration_s, rng=rng)
    return Harbour(sc["name"], "dogleg_inlet", sc, True, f"{w:.1f} m dog-leg, {n} boats")


def dock_behind_island(rng: np.random.Generator, k: int, duration_s: float) -> Harbour:
    """The dock sits between the coast and an island: every return goes around it."""
    gap = float(rng.uniform(12, 16))
    basin = box(0, 0, 120, 90)
    island = box(35, gap, 85, gap + float(rng.uniform(10, 20)))
    water = basin.difference(island)
    dock_xy = (60.0, gap / 2)
    docks = [_dock("d1", dock_xy, capacity=1)]
    n = int(rng.integers(4, 7))
    boats = _free_points(rng, water, n, avoid=[dock_xy], within=box(0, gap + 22, 120, 90))
    sc = _scenario(f"behind-island-{k}", water, docks, boats, ["d1"] * n, _energies(rng, n), duration_s=duration_s,
                   rng=rng, density=_hotspot((60, 70), 15.0, weight=2.0))
    return Harbour(sc["name"], "dock_behind_island", sc, True, f"{gap:.0f} m behind the island, {n} boats")


def comb_harbour(rng: np.random.Generator, k: int, duration_s: float) -> Harbour:
    """Piers from the south quay; docks in the slips between them."""
    n_piers = int(rng.integers(3, 5))
    slip = float(rng.uniform(14, 20))
    pier_len = float(rng.uniform(22, 32))
    width = (n_piers + 1) * slip + n_piers * 3.0
    water = box(0, 0, width, pier_len + 50)
    docks, dock_xy = [], []
    for j in range(n_piers):
        x = (j + 1) * slip + j * 3.0
        water = water.difference(box(x, -1, x + 3.0, pier_len))
    for j in range(2):
        x = slip / 2 + j * (slip + 3.0) * (n_piers // 2 + 1)
        xy = (round(x, 2), 6.0)
        docks.append(_dock(f"slip{j}", xy, capacity=1))
        dock_xy.append(xy)
    n = int(rng.integers(6, 9))
    boats = _free_points(rng, water, n, avoid=dock_xy, within=box(0, pier_len + 4, width, pier_len + 50))
    homes = [f"slip{i % 2}" for i in range(n)]
    sc = _scenario(f"comb-{k}", water, docks, boats, homes, _energies(rng, n), duration_s=duration_s, rng=rng)
    return Harbour(sc["name"], "comb_harbour", sc, True, f"{n_piers} piers, {slip:.0f} m slips, {n} boats")


def crowd(rng: np.random.Generator, k: int, duration_s: float) -> Harbour:
    """24-40 boats on one or two docks of several berths."""
    n = int(rng.integers(24, 41))
    two = k % 2 == 1
    side = 160.0
    water = box(0, 0, side, side)
    if two:
        dock_xy = [(6.0, 6.0), (side - 6.0, side - 6.0)]
        docks = [_dock("d1", dock_xy[0], capacity=3, radius=2.0), _dock("d2", dock_xy[1], capacity=3, radius=2.0)]
        homes = [f"d{1 + i % 2}" for i in range(n)]
    else:
        dock_xy = [(6.0, side / 2)]
        docks = [_dock("d1", dock_xy[0], capacity=5, radius=3.0)]  # five berths 3.17 m apart
        homes = ["d1"] * n
    boats = _free_points(rng, water, n, avoid=dock_xy, gap=D_SAFE_M + 4.0)
    sc = _scenario(f"crowd-{n}-{k}", water, docks, boats, homes, _energies(rng, n, 3620.0, 4200.0),
                   duration_s=duration_s, rng=rng)
    return Harbour(sc["name"], "crowd", sc, True, f"{n} boats on {len(docks)} dock(s)")


def island_in_cell(rng: np.random.Generator, k: int, duration_s: float) -> Harbour:
    """Few boats, so one cell holds a whole island, with the hotspot behind it."""
    basin = box(0, 0, 100, 100)
    cx, cy = float(rng.uniform(55, 70)), float(rng.uniform(40, 60))
    r = float(rng.uniform(8, 14))
    island = Point(cx, cy).buffer(r, quad_segs=3)
    water = basin.difference(island)
    docks = [_dock("d1", (5.0, 50.0))]
    n = int(rng.integers(3, 5))
    boats = _free_points(rng, water, n, avoid=[(5.0, 50.0)], within=box(0, 0, 40, 100))
    sc = _scenario(f"island-cell-{k}", water, docks, boats, ["d1"] * n, _energies(rng, n), duration_s=duration_s,
                   rng=rng, density=_hotspot((min(cx + r + 10, 94.0), cy), 6.0, weight=6.0))
    return Harbour(sc["name"], "island_in_cell", sc, True, f"island r = {r:.0f} m, hotspot behind, {n} boats")


def strong_disturbance(rng: np.random.Generator, k: int, duration_s: float) -> Harbour:
    """A fjord 30-40 m wide with strong, gusty loads pushing the boats towards the coast."""
    w = float(rng.uniform(30, 40))
    water = Polygon([(0, 0), (80, 5), (180, 0), (180, w), (100, w - 6), (0, w)])
    docks = [_dock("d1", (6.0, w / 2), capacity=2)]
    n = int(rng.integers(4, 7))
    boats = _free_points(rng, water, n, avoid=[(6.0, w / 2)])
    s = float(rng.uniform(1.0, 1.8))
    disturbance = {
        "surge_n": {"constant": round(s, 2), "terms": [{"amplitude": round(0.6 * s, 2), "omega_rad_per_s": 0.3}]},
        "sway_n": {"constant": round(0.8 * s, 2), "terms": [{"amplitude": round(0.5 * s, 2), "omega_rad_per_s": 0.2}]},
        "yaw_nm": {"terms": [{"amplitude": 0.2, "omega_rad_per_s": 0.4}]},
    }
    sc = _scenario(f"fjord-gusts-{k}", water, docks, boats, ["d1"] * n, _energies(rng, n), duration_s=duration_s,
                   rng=rng, disturbance=disturbance)
    return Harbour(sc["name"], "strong_disturbance", sc, True, f"{w:.0f} m fjord, surge {s:.1f} N, {n} boats")


def thin_gaps(rng: np.random.Generator, k: int, duration_s: float) -> Harbour:
    """A row of thin islands with gaps just above twice the clearance."""
    basin = box(0, 0, 120, 100)
    gap = 2 * CLEARANCE_M + float(rng.uniform(0.2, 1.0))
    islands = []
    x = 10.0
    while x < 110:
        length = float(rng.uniform(14, 22))
        islands.append(box(x, 48, min(x + length, 110), 50))
        x += length + gap
    water = basin.difference(shapely.union_all(islands))
    docks = [_dock("d1", (60.0, 6.0))]
    n = int(rng.integers(4, 7))
    boats = _free_points(rng, water, n, avoid=[(60.0, 6.0)], within=box(0, 55, 120, 100))
    sc = _scenario(f"thin-gaps-{k}", water, docks, boats, ["d1"] * n, _energies(rng, n), duration_s=duration_s,
                   rng=rng, density=_hotspot((60, 85), 15.0, weight=2.0))
    return Harbour(sc["name"], "thin_gaps", sc, True, f"gaps {gap:.2f} m, {len(islands)} islands, {n} boats")


def lonlat_harbour(rng: np.random.Generator, k: int, duration_s: float) -> Harbour:
    """A real-shaped harbour drawn in lon/lat (an irregular coast with a breakwater island), given as GeoJSON
    around a geographic origin: the scenario projects it to metres."""
    lon0, lat0 = [(10.73, 59.90), (4.89, 52.37), (-70.25, 43.65), (151.21, -33.86)][k % 4]
    ang = np.linspace(0, 2 * math.pi, 28, endpoint=False)
    rad = 80 + 25 * np.sin(3 * ang + rng.uniform(0, 6)) + rng.uniform(-8, 8, len(ang))
    coast = Polygon(np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])).buffer(0)
    breakwater = box(-25, -10, 25, -4)
    water = coast.difference(breakwater)
    if not water.is_valid or water.geom_type != "Polygon":
        water = coast
    ext, holes = _rings(water)

    def lonlat(ring: list[list[float]]) -> list[list[float]]:
        # Equirectangular about the origin (within millimetres of the service's aeqd over a few hundred metres).
        out = [[lon0 + math.degrees(x / (EARTH_RADIUS_M * math.cos(math.radians(lat0)))),
                lat0 + math.degrees(y / EARTH_RADIUS_M)] for x, y in ring]
        return [*out, out[0]]

    geojson = {"type": "Polygon", "coordinates": [lonlat(ext), *(lonlat(h) for h in holes)]}
    dock_xy = (0.0, -20.0)
    docks = [_dock("quay", dock_xy, capacity=2)]
    n = int(rng.integers(5, 9))
    boats = _free_points(rng, water, n, avoid=[dock_xy], inset=CLEARANCE_M + 3.0)
    sc = _scenario(f"lonlat-{k}", water, docks, boats, ["quay"] * n, _energies(rng, n), duration_s=duration_s, rng=rng)
    sc["region"] = geojson
    sc["geo"] = {"lon_deg": lon0, "lat_deg": lat0}
    return Harbour(sc["name"], "lonlat_harbour", sc, True, f"around ({lon0}, {lat0}), {n} boats")


# --- the infeasible ones ----------------------------------------------------------------------------------


def below_reserve(rng: np.random.Generator, k: int, duration_s: float) -> Harbour:
    """A boat far from its dock (around an island) with less energy than the trip home with the reserve."""
    basin = box(0, 0, 120, 100)
    water = basin.difference(box(30, 20, 90, 80))
    docks = [_dock("d1", (5.0, 50.0))]
    boats = [(105.0, 50.0), (15.0, 90.0)]
    # Straight to the dock is 100 m; around the island it is ~125 m: 3000 + 524 + 0.4 * 120 = 3572 mV.
    sc = _scenario(f"below-reserve-{k}", water, docks, boats, ["d1", "d1"], [3550.0 - 10 * k, 4000.0],
                   duration_s=duration_s, rng=rng)
    return Harbour(sc["name"], "infeasible_start", sc, False, "a boat starts below its geodesic reserve")


def unreachable_basin(rng: np.random.Generator, k: int, duration_s: float) -> Harbour:
    """A basin whose only way in is narrower than twice the clearance."""
    gap = 2 * CLEARANCE_M - float(rng.uniform(0.5, 1.5))
    water = box(0, 0, 60, 60).union(box(59, 30 - gap / 2, 71, 30 + gap / 2)).union(box(70, 0, 130, 60))
    docks = [_dock("d1", (6.0, 30.0))]
    boats = _free_points(rng, water, 4, avoid=[(6.0, 30.0)], within=box(0, 0, 60, 60))
    sc = _scenario(f"unreachable-{k}", water, docks, boats, ["d1"] * 4, _energies(rng, 4), duration_s=duration_s,
                   rng=rng, density=_hotspot((100, 30), 12.0))
    return Harbour(sc["name"], "infeasible_unreachable", sc, False, f"{gap:.1f} m way in, clearance 2 m")


def overloaded_dock(rng: np.random.Generator, k: int, duration_s: float) -> Harbour:
    """Many boats, low on energy, on one slow dock of capacity 1 or 2."""
    n = 36 if k % 2 == 0 else 14
    water = box(0, 0, 150, 150)
    cap = 2 if n == 36 else 1
    docks = [_dock("d1", (6.0, 75.0), capacity=cap, radius=2.0)]
    boats = _free_points(rng, water, n, avoid=[(6.0, 75.0)], gap=D_SAFE_M + 3.0)
    sc = _scenario(f"overloaded-{n}-{k}", water, docks, boats, ["d1"] * n, _energies(rng, n, 3610.0, 3700.0),
                   duration_s=duration_s, rng=rng, battery={"charge_mv_per_s": 1.0})
    return Harbour(sc["name"], "infeasible_dock", sc, False, f"{n} boats on capacity {cap}, K_chg 1 mV/s")


def cut_off(rng: np.random.Generator, k: int, duration_s: float) -> Harbour:
    """A boat in a basin that does not connect to its dock through the clearance."""
    water = box(0, 0, 60, 60).union(box(59, 28.5, 71, 31.5)).union(box(70, 0, 130, 60))
    docks = [_dock("d1", (6.0, 30.0)), _dock("d2", (124.0, 30.0))]
    boats = [(30.0, 30.0), (100.0, 30.0), (110.0, 45.0)]
    sc = _scenario(f"cut-off-{k}", water, docks, boats, ["d1", "d1", "d2"], [4000.0, 4000.0, 4000.0],
                   duration_s=duration_s, rng=rng)
    return Harbour(sc["name"], "infeasible_cut_off", sc, False, "boat b2's dock is in the other basin")


CLASSES = {
    "narrow_channel": narrow_channel,
    "zigzag_inlet": zigzag_inlet,
    "dogleg_inlet": dogleg_inlet,
    "dock_behind_island": dock_behind_island,
    "comb_harbour": comb_harbour,
    "crowd": crowd,
    "island_in_cell": island_in_cell,
    "strong_disturbance": strong_disturbance,
    "thin_gaps": thin_gaps,
    "lonlat_harbour": lonlat_harbour,
}
INFEASIBLE = {
    "infeasible_start": below_reserve,
    "infeasible_unreachable": unreachable_basin,
    "infeasible_dock": overloaded_dock,
    "infeasible_cut_off": cut_off,
}


def battery(seed: int = 0, *, per_class: int = 4, duration_s: float = 1200.0, infeasible: int = 2) -> list[Harbour]:
    """per_class cases of each class (40 by default) and `infeasible` of each infeasible kind, seeded."""
    out = []
    for c, make in enumerate(CLASSES.values()):
        for k in range(per_class):
            out.append(make(np.random.default_rng([seed, c, k]), k, duration_s))
    for c, make in enumerate(INFEASIBLE.values()):
        for k in range(infeasible):
            out.append(make(np.random.default_rng([seed, 100 + c, k]), k, duration_s))
    return out


def sample(seed: int = 0, *, n: int = 8, duration_s: float = 300.0) -> list[Harbour]:
    """n feasible cases, one per class in turn (the CI tier), shorter."""
    names = list(CLASSES)
    return [CLASSES[names[i % len(names)]](np.random.default_rng([seed, i % len(names), i // len(names)]),
                                           i // len(names), duration_s) for i in range(n)]


# --- the independent log check ----------------------------------------------------------------------------


def _fleet_messages(path: str) -> tuple[dict[str, Any] | None, list[dict[str, Any]]]:
    """The /scenario and every /fleet message, read record by record (a log cut short by a killed run is read
    up to its last whole record)."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    scenario, fleet, topics = None, [], {}
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Channel):
                    topics[record.id] = record.topic
                elif isinstance(record, Message):
                    topic = topics.get(record.channel_id)
                    if topic == "/scenario":
                        scenario = json.loads(record.data)
                    elif topic == "/fleet":
                        fleet.append(json.loads(record.data))
        except (McapError, EOFError, ValueError):
            pass  # a truncated tail: what was read stands
    return scenario, fleet


def _columns(msg: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, y, h_en) of one /fleet message: columnar ({'x': [...], ...}) or one record per vehicle."""
    if "x" in msg:
        return np.asarray(msg["x"], float), np.asarray(msg["y"], float), np.asarray(msg["h_en"], float)
    vs = msg["vehicles"]
    return (np.array([v["x"] for v in vs], float), np.array([v["y"] for v in vs], float),
            np.array([v["h_en"] for v in vs], float))


def check_log(path: str, *, max_first: int = 5) -> LogCheck:
    """Every /fleet sample of the log against the hard constraints, with shapely and numpy only."""
    scenario, fleet = _fleet_messages(path)
    if scenario is None:
        raise ValueError(f"{path}: no /scenario message")
    region = scenario["region"]
    if isinstance(region, dict) and "exterior" in region:
        water = Polygon(region["exterior"], region.get("holes") or [])
    else:
        water = Polygon(region)
    shapely.prepare(water)
    d_safe = float(scenario.get("d_safe_m", 2.0))
    out = LogCheck()
    for msg in fleet:
        x, y, h_en = _columns(msg)
        t = float(msg.get("t_s", 0.0))
        out.n_samples += 1
        inside = shapely.contains_xy(water, x, y)
        if not inside.all():
            pts = shapely.points(np.column_stack([x[~inside], y[~inside]]))
            depth = shapely.distance(water, pts)
            worst = float(depth.max())
            out.max_land_depth_m = max(out.max_land_depth_m, worst)
            bad = int((depth > LAND_TOL_M).sum())
            out.land_violations += bad
            if bad and len(out.first) < max_first:
                out.first.append(f"t={t:.2f} s: {bad} boat(s) on land, {worst:.2f} m deep")
        if len(x) > 1:
            dx = x[:, None] - x[None, :]
            dy = y[:, None] - y[None, :]
            dist = np.hypot(dx, dy)
            iu = np.triu_indices(len(x), k=1)
            pair = dist[iu]
            m = float(pair.min())
            out.min_separation_m = min(out.min_separation_m, m)
            bad = int((pair < d_safe - SEP_TOL_M).sum())
            out.separation_violations += bad
            if bad and len(out.first) < max_first:
                out.first.append(f"t={t:.2f} s: {bad} pair(s) closer than {d_safe - SEP_TOL_M:g} m (min {m:.2f} m)")
        if len(h_en):
            m = float(np.min(h_en))
            out.min_h_en_mv = min(out.min_h_en_mv, m)
            bad = int((h_en < H_EN_TOL_MV).sum())
            out.energy_violations += bad
            if bad and len(out.first) < max_first:
                out.first.append(f"t={t:.2f} s: {bad} boat(s) with h_en < {H_EN_TOL_MV:g} mV (min {m:.1f} mV)")
    return out
