"""Plan-time feasibility: what a scenario cannot do, or may not, found before it runs, each with a fix.

A finding is `infeasible` when the plan breaks a guarantee whatever the controller does (a boat starts below
the energy it needs to get home, a boat's water does not connect to its dock, water the coverage assigns
cannot be reached through the clearance, a dock cannot recharge its boats as fast as they drain within the
run) and `doubtful` when it holds only with luck or patience (one-way channels, queues at a dock, a fleet
that spends most of its time charging).

The energy numbers are the battery model's (SPEC 2 and 5): a boat drains K_dis whenever it is outside its
charging disk, charges at K_chg inside it, and its reserve is eps(p) = E_res + K_dis / v_ret * (geodesic
distance home - d_ch), with the geodesic distance along the shortest path in the clearance-shrunk water
(water.py, the route the engine itself steers). Docks are modelled as k identical berths serving a queue in
order of energy margin, which for boats that all arrive at their reserve is first come, first served.
"""

from __future__ import annotations

import heapq
import math
import threading
from collections import OrderedDict
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Point, Polygon
from shapely.ops import polylabel

from rsv_engine.mission.scenario import Scenario
from rsv_engine.world.docks import BERTH_EDGE_M, Docks, berth_gap_m
from rsv_engine.world.water import Water

__all__ = [
    "DockBudget",
    "Feasibility",
    "Finding",
    "OneWaySegment",
    "START_MARGIN_S",
    "TWO_WAY_MARGIN_M",
    "check",
    "water_of",
]

Severity = Literal["infeasible", "doubtful"]

# beyond 2 x clearance + d_safe: room for two boats' tracking errors when passing; the engine's one-way rule
# (world/traffic.py) uses the same, so the segments the check marks are the ones the boats take turns in
from rsv_engine.world.traffic import TWO_WAY_MARGIN_M  # noqa: E402

# A boat that starts just above its reserve, facing away from home, drains while it stops and turns: this
# many seconds of K_dis, on top of the reserve, mark its start as doubtful.
START_MARGIN_S = 10.0
# The dock queue's model runs to the scenario's duration, but at most this many return cycles per boat.
MAX_CYCLES = 200
BUSY_DOCK_FRACTION = 0.8  # a dock whose berths are busier than this in the long run: queues are the rule
LOW_AVAILABILITY = 0.5  # fewer than this fraction of the fleet covering on average: doubtful
UNREACHABLE_AREA_C2 = 4.0  # unreachable basins smaller than this x clearance^2 are not reported
UNREACHABLE_INFEASIBLE_FRACTION = 0.005  # of the water's area: above it, coverage assigns cells there
HOLD_TOLERANCE_MV = 1.0  # what a queued boat may sit below its hold margin (the engine's -1 mV tolerance)


@dataclass(frozen=True)
class Finding:
    """One thing the plan cannot do (infeasible) or may not (doubtful), with what to change."""

    severity: Severity
    code: str = field(metadata={"doc": "stable identifier, e.g. 'start_below_reserve', 'dock_overloaded'"})
    message: str
    loc: tuple[str | int, ...] = field(metadata={"doc": "the scenario field, e.g. ('vehicles', 3, 'energy_mv')"})
    subject: str | None = field(default=None, metadata={"doc": "the boat or dock id, or 'region'"})
    location: tuple[float, float] | None = field(default=None, metadata={"doc": "[x, y] in m, where to look"})
    path: tuple[tuple[float, float], ...] | None = field(default=None, metadata={"doc": "a polyline (one-way)"})

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["loc"] = list(self.loc)
        d["location"] = list(self.location) if self.location is not None else None
        d["path"] = [list(p) for p in self.path] if self.path is not None else None
        return d


@dataclass(frozen=True)
class OneWaySegment:
    """A stretch of water too narrow for two boats to pass: `path` (K, 2) along it, its width in m."""

    path: tuple[tuple[float, float], ...]
    width_m: float
    needed_m: float


@dataclass(frozen=True)
class DockBudget:
    """What a dock can sustain: `sustainable` boats in the long run (duty cycle), `assigned`, the busiest
    berth fraction, the longest wait of the queue model and how long a queued boat's reserve lasts."""

    id: str
    capacity: int
    assigned: int
    sustainable: int
    utilisation: float
    max_wait_s: float
    wait_budget_s: float
    n_waiting: int
    stranded: tuple[str, ...]


@dataclass(frozen=True)
class Feasibility:
    """Every finding of the plan, the one-way segments (for the maps), the docks' budgets and the fleet's
    expected availability (fraction of boat time spent covering, over the run)."""

    findings: tuple[Finding, ...]
    one_way: tuple[OneWaySegment, ...]
    docks: tuple[DockBudget, ...]
    availability: float

    @property
    def infeasible(self) -> tuple[Finding, ...]:
        return tuple(f for f in self.findings if f.severity == "infeasible")

    @property
    def doubtful(self) -> tuple[Finding, ...]:
        return tuple(f for f in self.findings if f.severity == "doubtful")

    @property
    def feasible(self) -> bool:
        return not self.infeasible

    def to_dict(self) -> dict[str, Any]:
        return {
            "feasible": self.feasible,
            "findings": [f.to_dict() for f in self.findings],
            "one_way": [{"path": [list(p) for p in s.path], "width_m": s.width_m, "needed_m": s.needed_m}
                        for s in self.one_way],
            "docks": [{**asdict(d), "stranded": list(d.stranded)} for d in self.docks],
            "availability": self.availability,
        }


# --- the water, shared by repeated checks of one geometry ------------------------------------------------

_WATER_CACHE: OrderedDict[tuple[Any, ...], Water] = OrderedDict()
_WATER_LOCK = threading.Lock()
_WATER_CACHE_SIZE = 8


def water_of(scenario: Scenario) -> Water:
    """The scenario's Water (its visibility graph is built once per geometry; the plan page checks often)."""
    key = (tuple(scenario.exterior()), tuple(tuple(h) for h in scenario.holes()), scenario.clearance_m)
    with _WATER_LOCK:
        hit = _WATER_CACHE.get(key)
        if hit is not None:
            _WATER_CACHE.move_to_end(key)
            return hit
    water = Water(scenario.polygon(), clearance_m=scenario.clearance_m)
    with _WATER_LOCK:
        _WATER_CACHE[key] = water
        while len(_WATER_CACHE) > _WATER_CACHE_SIZE:
            _WATER_CACHE.popitem(last=False)
    return water


def _pieces(geom: Any) -> list[Polygon]:
    if geom.is_empty:
        return []
    if isinstance(geom, Polygon):
        return [geom]
    if isinstance(geom, MultiPolygon):
        return list(geom.geoms)
    return [g for g in getattr(geom, "geoms", []) if isinstance(g, Polygon) and not g.is_empty]


def _piece_of(pieces: list[Polygon], xy: tuple[float, float]) -> int | None:
    """Index of the piece of shrunk water that holds (or lies within 1 mm of) xy, else None."""
    pt = Point(xy)
    best, best_d = None, 1e-3
    for k, piece in enumerate(pieces):
        d = piece.distance(pt)
        if d <= best_d:
            best, best_d = k, d
    return best


def _xy(p: Any) -> tuple[float, float]:
    return (round(float(p[0]), 3), round(float(p[1]), 3))


# --- the checks ------------------------------------------------------------------------------------------


def check(scenario: Scenario, *, water: Water | None = None) -> Feasibility:
    """Every feasibility finding of `scenario` (see the module's docstring)."""
    water = water or water_of(scenario)
    findings: list[Finding] = []
    pieces = _pieces(water.nav)
    station_piece = [_piece_of(pieces, s.position) for s in scenario.stations]
    findings += _connectivity(scenario, water, pieces, station_piece)
    findings += _start_energy(scenario, water, pieces, station_piece)
    one_way, narrow = _narrow_channels(scenario, water)
    findings += narrow
    docks, dock_findings, availability = _docks(scenario, water)
    findings += dock_findings
    if availability < LOW_AVAILABILITY:
        findings.append(Finding(
            "doubtful", "low_availability",
            f"the fleet is expected to cover with {100 * availability:.0f}% of its boats on average (the rest "
            "charging, queued or on the way): add docks or berths, or raise the charge rate",
            ("stations",), subject="fleet"))
    order = {"infeasible": 0, "doubtful": 1}
    findings.sort(key=lambda f: order[f.severity])
    return Feasibility(tuple(findings), tuple(one_way), tuple(docks), availability)


def _connectivity(scenario: Scenario, water: Water, pieces: list[Polygon],
                  station_piece: list[int | None]) -> list[Finding]:
    """Boats cut off from their dock; water no dock reaches through the clearance."""
    out: list[Finding] = []
    c = scenario.clearance_m
    idx = scenario.station_index()
    for k, v in enumerate(scenario.vehicles):
        if v.station not in idx:
            continue
        mine, theirs = _piece_of(pieces, v.position), station_piece[idx[v.station]]
        if mine is None or theirs is None or mine != theirs:
            out.append(Finding(
                "infeasible", "boat_cut_off",
                f"boat {v.id} cannot reach dock {v.station}: the water between them is nowhere {2 * c:g} m wide "
                f"(twice the {c:g} m clearance); move the boat or the dock into the same water, or lower "
                "clearance_m", ("vehicles", k, "station"), subject=v.id, location=_xy(v.position)))
    docked = set(station_piece)
    region = scenario.polygon()
    total = region.area
    centres = [Point(g.mean) for g in scenario.density.components]
    # Water a boat may be in (the shrunk water) but no dock connects to: the coverage still hands it out, and
    # the boat sent there presses against the coast towards a target it cannot reach.
    lost = [p for k, p in enumerate(pieces) if k not in docked]
    for piece in sorted(lost, key=lambda g: -g.area):
        basin = piece.buffer(c, quad_segs=8).intersection(region) if c > 0 else piece
        if basin.area < max(UNREACHABLE_AREA_C2 * c * c, 1e-6 * total):
            continue
        hot = [k for k, ct in enumerate(centres) if basin.covers(ct)]
        big = basin.area >= UNREACHABLE_INFEASIBLE_FRACTION * total or bool(hot)
        at = polylabel(piece, tolerance=max(0.05, 0.01 * math.sqrt(piece.area)))
        what = f" (holds hotspot {hot[0]})" if hot else ""
        out.append(Finding(
            "infeasible" if big else "doubtful", "unreachable_water",
            f"{basin.area:.0f} m^2 of water around ({at.x:.0f}, {at.y:.0f}){what} cannot be reached from any dock "
            f"through the {c:g} m clearance (its way in is narrower than {2 * c:g} m): widen the gap, lower "
            "clearance_m, put a dock there, or cut it out of the region",
            ("region",), subject="region", location=_xy((at.x, at.y))))
    return out


def _start_energy(scenario: Scenario, water: Water, pieces: list[Polygon],
                  station_piece: list[int | None]) -> list[Finding]:
    """Each boat's E(0) against its geodesic reserve E_min + eps(p0) plus, on a dock with more boats than
    places, K_dis x the wait the engine's line gives it at the start (world/docks.Docks.wait_s: the boats
    lower in energy charge first), so a plan the engine would start below h_en = 0 is refused here."""
    b = scenario.battery
    idx = scenario.station_index()
    vs = [(k, v) for k, v in enumerate(scenario.vehicles) if v.station in idx]
    if not vs:
        return []
    p = np.array([v.position for _, v in vs], dtype=float)
    st = np.array([scenario.stations[idx[v.station]].position for _, v in vs], dtype=float)
    length = water.route(p, st).length_m
    slope = b.discharge_mv_per_s / b.return_speed_m_per_s
    margin_mv = b.discharge_mv_per_s * START_MARGIN_S
    wait = _start_waits(scenario, water, vs, length)
    out = []
    for (k, v), dist, w in zip(vs, length, wait, strict=True):
        s = scenario.stations[idx[v.station]]
        if _piece_of(pieces, v.position) != station_piece[idx[v.station]]:
            continue  # boat_cut_off says so
        trip_mv = slope * max(float(dist) - s.radius_m, 0.0)
        wait_mv = b.discharge_mv_per_s * float(w)
        need = b.e_min_mv + b.reserve_mv + trip_mv + wait_mv
        h_en = v.energy_mv - need
        waits = (f" + {wait_mv:.0f} for {w:.0f} s waiting for a berth behind the boats of dock {s.id} lower in "
                 "energy" if wait_mv > 0 else "")
        what = (f"boat {v.id} starts with {v.energy_mv:g} mV; getting home to dock {s.id} ({dist:.0f} m along the "
                f"water) with its reserve needs {need:.0f} mV (E_min {b.e_min_mv:g} + reserve {b.reserve_mv:g} + "
                f"{trip_mv:.0f} for the trip{waits})")
        if h_en < 0:
            if wait_mv > 0:
                fix = (f"start it with at least {math.ceil(need):.0f} mV, raise dock {s.id}'s capacity, or start "
                       "its boats with more energy (or more staggered energies)")
            else:
                near = max(0.0, (v.energy_mv - b.e_min_mv - b.reserve_mv) / slope + s.radius_m)
                fix = f"start it with at least {math.ceil(need):.0f} mV, or within {near:.0f} m of its dock"
            out.append(Finding(
                "infeasible", "start_below_reserve", f"{what}: {fix}",
                ("vehicles", k, "energy_mv"), subject=v.id, location=_xy(v.position)))
        elif h_en < margin_mv:
            out.append(Finding(
                "doubtful", "start_near_reserve",
                f"{what}: {h_en:.1f} mV to spare, less than {START_MARGIN_S:g} s of drain while it turns for home; "
                f"start it with at least {math.ceil(need + margin_mv):.0f} mV",
                ("vehicles", k, "energy_mv"), subject=v.id, location=_xy(v.position)))
    return out


def _start_waits(scenario: Scenario, water: Water, vs: list[tuple[int, Any]], length_m: np.ndarray) -> np.ndarray:
    """(len(vs),) the engine's wait reserve at t = 0 [s]: every boat covering, every place free."""
    b = scenario.battery
    idx = scenario.station_index()
    home = np.array([idx[v.station] for _, v in vs], dtype=np.intp)
    counts = np.bincount(home, minlength=len(scenario.stations))
    cap = np.array([s.capacity for s in scenario.stations])
    if not (counts > cap).any():
        return np.zeros(len(vs))
    st_xy = np.array([s.position for s in scenario.stations], dtype=float)
    st_r = np.array([s.radius_m for s in scenario.stations], dtype=float)
    docks = Docks(st_xy, st_r, cap, home, water=water, d_safe_m=scenario.d_safe_m)
    travel = np.maximum(np.asarray(length_m, dtype=float) - st_r[home], 0.0) / b.return_speed_m_per_s
    energy = np.array([v.energy_mv for _, v in vs], dtype=float)
    none = np.zeros(len(vs), dtype=bool)
    full_mv = b.e_max_mv - b.charge_mv_per_s / scenario.gains.barrier.alpha_per_s  # Simulation._full_mv
    return docks.wait_s(travel, energy, none, none, full_mv=full_mv, charge_mv_per_s=b.charge_mv_per_s,
                        discharge_mv_per_s=b.discharge_mv_per_s, return_speed_m_per_s=b.return_speed_m_per_s)


def _narrow_channels(scenario: Scenario, water: Water) -> tuple[list[OneWaySegment], list[Finding]]:
    """Stretches of water narrower than two-way traffic needs: 2 clearance + d_safe + margin.

    In the shrunk water (boats' positions) two boats pass where it is d_safe + margin wide: its parts that a
    disk of that diameter cannot sweep (the shrunk water minus its morphological opening) are one-way, once
    corner slivers are set aside. Each is drawn as the engine's route between its mouths.
    """
    c, d = scenario.clearance_m, scenario.d_safe_m
    need_nav = d + TWO_WAY_MARGIN_M
    needed = 2 * c + need_nav
    r = need_nav / 2
    nav = water.nav
    if nav.is_empty or r <= 0:
        return [], []
    opened = nav.buffer(-r, quad_segs=8).buffer(r, quad_segs=8)
    narrow = nav.difference(opened.buffer(1e-6))
    segments: list[OneWaySegment] = []
    findings: list[Finding] = []
    for piece in sorted(_pieces(narrow), key=lambda g: -g.area):
        rect = piece.minimum_rotated_rectangle
        xy = np.asarray(rect.exterior.coords)[:4] if isinstance(rect, Polygon) else np.zeros((0, 2))
        sides = np.hypot(*(np.roll(xy, -1, axis=0) - xy).T) if len(xy) == 4 else np.zeros(1)
        if piece.area < r * r or float(sides.max()) < 2 * r:
            continue  # a corner the disk does not reach into, not a channel
        mouths = _mouths(piece, opened)
        ends = _ends(piece, mouths)
        path = _route_path(water, ends)
        at = polylabel(piece, tolerance=0.05)
        half = nav.boundary.distance(at)
        width = 2 * half + 2 * c
        seg = OneWaySegment(tuple(_xy(q) for q in path), round(width, 2), round(needed, 2))
        segments.append(seg)
        mid = path[len(path) // 2] if len(path) > 2 else (np.asarray(path[0]) + np.asarray(path[-1])) / 2
        length = float(np.sum(np.hypot(*np.diff(np.asarray(path), axis=0).T))) if len(path) > 1 else 0.0
        findings.append(Finding(
            "doubtful", "one_way_channel",
            f"the channel around ({mid[0]:.0f}, {mid[1]:.0f}) is about {width:.1f} m wide for {length:.0f} m; two "
            f"boats pass where it is {needed:g} m wide (2 x {c:g} m clearance + {d:g} m d_safe + "
            f"{TWO_WAY_MARGIN_M:g} m): one boat at a time; widen it or lower clearance_m / d_safe_m",
            ("region",), subject="region", location=_xy(mid), path=seg.path))
    return segments, findings


def _mouths(piece: Polygon, opened: Any) -> list[tuple[float, float]]:
    """Centres of the stretches of `piece`'s boundary that open onto the wide water."""
    if opened.is_empty:
        return []
    shared = piece.boundary.intersection(opened.buffer(1e-4))
    parts = [g for g in getattr(shared, "geoms", [shared]) if not g.is_empty and g.length > 1e-3]
    if not parts:
        return []
    merged = shapely.line_merge(shapely.union_all(parts)) if len(parts) > 1 else parts[0]
    lines = [g for g in getattr(merged, "geoms", [merged]) if g.length > 1e-3]
    return [_xy(line.interpolate(0.5, normalized=True).coords[0]) for line in lines]


def _ends(piece: Polygon, mouths: list[tuple[float, float]]) -> tuple[np.ndarray, np.ndarray]:
    """The two ends of a one-way stretch: its two farthest mouths, or a mouth and the farthest point (a dead
    end), or the piece's two farthest vertices (no wide water at all)."""
    pts = np.asarray(piece.exterior.coords)[:-1, :2]
    if len(mouths) >= 2:
        m = np.asarray(mouths)
        dd = np.hypot(*(m[:, None, :] - m[None, :, :]).transpose(2, 0, 1))
        i, j = np.unravel_index(int(np.argmax(dd)), dd.shape)
        return m[i], m[j]
    a = np.asarray(mouths[0]) if mouths else pts[0]
    far = pts[int(np.argmax(np.hypot(*(pts - a).T)))]
    if not mouths:
        a = pts[int(np.argmax(np.hypot(*(pts - far).T)))]
    return a, far


def _route_path(water: Water, ends: tuple[np.ndarray, np.ndarray]) -> list[tuple[float, float]]:
    a, b = ends
    try:
        r = water.route(a[None, :], b[None, :], with_paths=True)
        path = [(float(q[0]), float(q[1])) for q in r.paths[0]]
    except Exception:  # the route is a drawing aid: a straight segment if the router cannot give one
        path = [(float(a[0]), float(a[1])), (float(b[0]), float(b[1]))]
    return path


# --- docks: duty cycle and the queue of the run ----------------------------------------------------------


def _docks(scenario: Scenario, water: Water) -> tuple[list[DockBudget], list[Finding], float]:
    """Each dock's sustainable fleet and the queue model of the run; the fleet's expected availability.

    Long run: a boat spends dE / K_dis outside its disk (working, travelling, waiting) for every dE / K_chg in
    a berth, so k berths sustain at most floor(k (1 + K_chg / K_dis)) boats, whatever the trip.
    The run: each boat drains to its reserve and arrives home with E_min + E_res (a boat that returns at v_ret
    drains exactly eps on the way), queues, charges to E_max and leaves; the queue is first come, first
    served (the lowest margin first, which is the longest waiter). A queued boat lives on its reserve: one
    whose wait would take it below E_min (less the hold margin of its place in the queue) is stranded.
    """
    b = scenario.battery
    sc = scenario
    kdis, kchg = b.discharge_mv_per_s, b.charge_mv_per_s
    slope = kdis / b.return_speed_m_per_s
    work_mv = b.e_max_mv - b.e_min_mv - b.reserve_mv  # drained per cycle outside the disk, before any wait
    budgets: list[DockBudget] = []
    findings: list[Finding] = []
    covering_s = 0.0
    idx = sc.station_index()
    by_dock: dict[int, list[int]] = {k: [] for k in range(len(sc.stations))}
    for i, v in enumerate(sc.vehicles):
        if v.station in idx:
            by_dock[idx[v.station]].append(i)
    region_trip = _typical_trip_m(sc, water)
    for k, s in enumerate(sc.stations):
        boats = by_dock[k]
        n = len(boats)
        sustain = int(math.floor(s.capacity * (1.0 + kchg / kdis) + 1e-9))
        util = n * kdis / (kdis + kchg) / s.capacity if s.capacity else math.inf
        # The queue's hold points lie on rings d_safe + 1 m apart around the disk (docks.py): the margin the
        # hold distance takes from a queued boat's reserve.
        hold_mv = slope * (sc.d_safe_m + 1.0) * (1 + max(0, n - s.capacity) // 8)
        budget_s = max(0.0, (b.reserve_mv - hold_mv) / kdis)
        waits, stranded, covering = _queue(sc, boats, s.capacity, budget_s, work_mv, region_trip[k])
        covering_s += covering
        max_wait = max(waits.values(), default=0.0)
        n_wait = sum(1 for w in waits.values() if w > 1e-6)
        budgets.append(DockBudget(s.id, s.capacity, n, sustain, round(util, 3), round(max_wait, 1),
                                  round(budget_s, 1), n_wait, tuple(sc.vehicles[i].id for i in stranded)))
        loc = ("stations", k, "capacity")
        if s.capacity > 1:
            # world/docks.Docks._berth_points: a ring of radius r - BERTH_EDGE_M
            spacing = 2.0 * max(0.0, s.radius_m - BERTH_EDGE_M) * math.sin(math.pi / s.capacity)
            need_m = berth_gap_m(s.capacity, sc.d_safe_m)
            if spacing < need_m - 1e-9:
                r_need = need_m / (2.0 * math.sin(math.pi / s.capacity)) + BERTH_EDGE_M
                findings.append(Finding(
                    "infeasible", "berths_too_close",
                    f"dock {s.id}'s {s.capacity} berths fit its {s.radius_m:g} m disk only {spacing:.2f} m apart; "
                    f"boats charging side by side need d_safe + {need_m - sc.d_safe_m:g} m = {need_m:g} m: raise its "
                    f"radius_m to {math.ceil(r_need * 10) / 10:g} or lower its capacity",
                    ("stations", k, "radius_m"), subject=s.id, location=_xy(s.position)))
        more = max(0, math.ceil(n / (1.0 + kchg / kdis)) - s.capacity) + s.capacity
        fix = (f"raise its capacity to {more}, raise battery.charge_mv_per_s, or assign "
               f"{n - sustain} of its boats to another dock")
        if stranded:
            names = ", ".join(sc.vehicles[i].id for i in stranded[:6]) + (", ..." if len(stranded) > 6 else "")
            over = f"dock {s.id} sustains at most {sustain} boats; {n} assigned. " if n > sustain else ""
            findings.append(Finding(
                "infeasible", "dock_overloaded",
                f"{over}Within the run, {len(stranded)} boat(s) ({names}) would wait for a berth at dock {s.id} "
                f"longer than a queued boat's reserve lasts ({budget_s:.0f} s; up to {max_wait:.0f} s): "
                + (fix if n > sustain else f"raise its capacity to {s.capacity + 1}, raise the charge rate, or "
                   "stagger the boats' start energies"),
                loc, subject=s.id, location=_xy(s.position)))
        elif n > sustain:
            findings.append(Finding(
                "doubtful", "dock_overloaded",
                f"dock {s.id} sustains at most {sustain} boats; {n} assigned: within this run's "
                f"{sc.duration_s:g} s no boat waits beyond its reserve, a longer mission would strand boats; {fix}",
                loc, subject=s.id, location=_xy(s.position)))
        elif n_wait:
            findings.append(Finding(
                "doubtful", "dock_queue",
                f"{n_wait} boat(s) queue for a berth at dock {s.id} during the run (up to {max_wait:.0f} s of the "
                f"{budget_s:.0f} s a queued boat's reserve lasts): raise its capacity or stagger the start energies",
                loc, subject=s.id, location=_xy(s.position)))
        elif util > BUSY_DOCK_FRACTION:
            findings.append(Finding(
                "doubtful", "dock_busy",
                f"dock {s.id}'s berths are busy {100 * util:.0f}% of the time in the long run ({n} boats, sustains "
                f"{sustain}): expect queues on a longer mission",
                loc, subject=s.id, location=_xy(s.position)))
    total = len(sc.vehicles) * sc.duration_s
    availability = covering_s / total if total > 0 else 1.0
    return budgets, findings, round(float(availability), 4)


def _typical_trip_m(scenario: Scenario, water: Water) -> list[float]:
    """Per dock: the geodesic distance from the dock to the centre of its water (a boat's typical trip)."""
    region = scenario.polygon()
    centre = polylabel(region, tolerance=max(0.5, 0.01 * math.sqrt(region.area)))
    st = np.array([s.position for s in scenario.stations], dtype=float)
    goal = np.broadcast_to(np.array([centre.x, centre.y]), st.shape)
    try:
        return [float(x) for x in water.route(st, np.ascontiguousarray(goal)).length_m]
    except Exception:  # an estimate for the availability only
        return [float(x) for x in np.hypot(*(st - goal).T)]


def _queue(scenario: Scenario, boats: list[int], capacity: int, budget_s: float, work_mv: float,
           trip_m: float) -> tuple[dict[int, float], list[int], float]:
    """The dock's queue over the run: (longest wait per boat, boats stranded, boat-seconds spent covering)."""
    b = scenario.battery
    kdis, kchg = b.discharge_mv_per_s, b.charge_mv_per_s
    horizon = scenario.duration_s
    trip_s = trip_m / b.return_speed_m_per_s
    arrivals: list[tuple[float, int, int]] = []  # (time, boat, cycle)
    for i in boats:
        e0 = scenario.vehicles[i].energy_mv
        t = max(0.0, (e0 - b.e_min_mv - b.reserve_mv) / kdis)
        heapq.heappush(arrivals, (t, i, 0))
    berths = [0.0] * capacity
    heapq.heapify(berths)
    waits: dict[int, float] = {i: 0.0 for i in boats}
    stranded: list[int] = []
    busy_s = 0.0  # boat-seconds not covering within the horizon: trips, waits, charging
    first = {i: True for i in boats}
    while arrivals:
        t, i, cyc = heapq.heappop(arrivals)
        if t >= horizon:
            break
        free = heapq.heappop(berths)
        start = max(t, free)
        wait = start - t
        # A wait that starts within the run counts in full, even if the run ends before it does: the reserve
        # has to cover it either way.
        waits[i] = max(waits[i], wait)
        if wait > budget_s + HOLD_TOLERANCE_MV / kdis and i not in stranded:
            stranded.append(i)
        e_in = b.e_min_mv + b.reserve_mv - kdis * wait
        done = start + max(0.0, b.e_max_mv - e_in) / kchg
        heapq.heappush(berths, done)
        # Not covering: the trip home (the last trip_s before arriving), the wait, the charge, the trip out.
        lead = trip_s if not first[i] or t > trip_s else t
        first[i] = False
        busy_s += min(horizon, done + trip_s) - max(0.0, t - lead)
        if cyc + 1 < MAX_CYCLES:
            heapq.heappush(arrivals, (done + work_mv / kdis, i, cyc + 1))
    covering = len(boats) * horizon - busy_s
    return waits, stranded, max(0.0, covering)
