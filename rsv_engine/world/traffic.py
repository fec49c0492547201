"""Traffic in narrow water: the one-way segments of a harbour, reserved one direction at a time.

Where the shrunk water (the region less the clearance) is narrower than d_safe + TWO_WAY_MARGIN_M, two boats
cannot pass each other (the region is narrower than 2 clearance + d_safe + margin). Such a part of the water
(a channel, a gap between islands, a narrow inlet) is a `Narrow`: boats use it one direction at a time. A
boat whose route enters a narrow (within LOOKAHEAD_M along the route) or that is in it needs it; the boats
that hold it all leave through the same mouth. Another boat is `blocked`: it steers for a waiting place of
its own at its mouth, outside the narrow's keep-out zone (d_safe + KEEP_OUT_GAP_M around it) and off the
lane through the mouth, until the narrow is free or held in its own direction. Among boats that want a free
narrow the smallest energy margin goes first. Deadlocks (a boat in a narrow facing the holders, or two boats
each holding what the other waits for) are resolved by the boat with the larger margin: it `yield`s, backing
out to a waiting place on its own side.

[reading] The paper has open water only; this is the harbour master's rule for a channel too narrow to pass.
Wider water is left to the keep-apart barrier.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry import Polygon
from shapely.ops import unary_union

from rsv_engine.world.water import Water

__all__ = [
    "LANE_M", "LOOKAHEAD_M", "TWO_WAY_MARGIN_M", "Narrow", "Traffic", "TrafficEvent", "clear_lanes", "find_narrows",
]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

# Lateral room two passing boats need beyond d_safe: the keep-apart barrier's 0.3 m margin and both boats'
# tracking error (sim/feasibility.py marks the same segments on the plan).
TWO_WAY_MARGIN_M = 1.0
KEEP_OUT_GAP_M = 1.0  # a waiting boat stays d_safe + this from the narrow
LOOKAHEAD_M = 15.0  # a boat needs a narrow its route enters within this distance
WAIT_GAP_M = 1.0  # waiting places are d_safe + this apart
MAX_WAIT_PLACES = 24  # per mouth


# A covering boat keeps its target this far beyond d_safe from the route of a boat going home: the
# keep-apart barrier's margin (0.3 m), both boats' tracking error and room for the passing boat to steer.
LANE_M = 1.5


def clear_lanes(water: Water, targets: FloatArray, movable: BoolArray, routes: list[FloatArray],
                d_safe_m: float) -> tuple[FloatArray, BoolArray]:
    """Targets (N, 2) of the `movable` (N,) boats moved off the routes of boats going home: a target closer
    than d_safe + LANE_M to a route (each (P, 2), from the boat that follows it) goes that far from the route,
    on its own side (else the other side) where that is in the shrunk water; returns the targets and which
    moved.

    [reading] The paper's boats park on their cell's centroid wherever it falls. In a harbour the centroid
    can fall in the passage a returning boat must take (round an island's corner, a basin's mouth): that boat
    then squeezes between the parked boat and the coast, or waits behind it on its reserve. A covering boat
    gives way instead, for as long as the route is near (targets are re-planned at the guidance rate).
    """
    out = targets.copy()
    moved = np.zeros(len(targets), dtype=bool)
    lines = [shapely.linestrings(r) for r in routes if len(r) >= 2]
    idx = np.flatnonzero(movable)
    if not lines or not len(idx):
        return out, moved
    reach = d_safe_m + LANE_M
    pts = shapely.points(targets[idx])
    d = shapely.distance(pts[:, None], np.asarray(lines, dtype=object)[None, :])  # (M, L)
    for m, i in enumerate(idx.tolist()):
        for k in np.flatnonzero(d[m] < reach):
            line = lines[int(k)]
            on = shapely.line_interpolate_point(line, shapely.line_locate_point(line, shapely.points(out[i])))
            c = np.asarray(shapely.get_coordinates(on))[0]
            away = out[i] - c
            norm = float(np.hypot(*away))
            if norm >= reach:
                continue  # an earlier route already moved it clear of this one
            if norm < 1e-9:  # on the route: its left normal there
                seg = np.asarray(shapely.get_coordinates(line))
                j = int(np.argmin(np.hypot(*(seg[:-1] - c).T))) if len(seg) > 1 else 0
                t = seg[min(j + 1, len(seg) - 1)] - seg[j]
                away = np.array([-t[1], t[0]])
                norm = float(np.hypot(*away)) or 1.0
            for side in (1.0, -1.0):
                q = c + side * away / norm * reach
                if water.in_nav(q[None])[0]:
                    out[i] = q
                    moved[i] = True
                    break
    return out, moved


@dataclass
class Narrow:
    """One one-way segment: its polygon, keep-out zone, mouths and waiting places per mouth."""

    id: str
    poly: Polygon
    keep_out: Polygon
    length_m: float
    mouths: FloatArray  # (M, 2) where the narrow opens into wide water
    waits: list[FloatArray]  # per mouth (P, 2) waiting places, best first
    holders: set[int] = field(default_factory=set)
    exit_mouth: int = -1  # the mouth the holders leave by (-1: none / they stay inside)
    clear_m: float = 0.0  # the most route its holders still have in the keep-out zone


@dataclass(frozen=True)
class TrafficEvent:
    kind: str  # "blocked", "yield", "clear"
    vehicle: int
    narrow: str
    message: str


def _parts(g: object) -> list[Polygon]:
    if g is None or g.is_empty:  # type: ignore[attr-defined]
        return []
    if isinstance(g, Polygon):
        return [g]
    return [p for p in getattr(g, "geoms", []) if isinstance(p, Polygon) and not p.is_empty]


def find_narrows(water: Water, d_safe_m: float, margin_m: float = TWO_WAY_MARGIN_M) -> list[Narrow]:
    """The one-way segments of `water` for boats d_safe_m apart (none in convex water)."""
    nav = water.nav
    if water.convex or nav.is_empty:
        return []
    w = d_safe_m + margin_m  # the width of shrunk water two boats need side by side
    core = nav.buffer(-w / 2, quad_segs=4)
    if core.is_empty:
        return []  # all of the water is narrow: one boat at a time everywhere is not a traffic rule
    core = core.buffer(w / 2 + 0.05, quad_segs=4)
    narrow = nav.difference(core)
    out: list[Narrow] = []
    core_b = core.boundary
    for g in _parts(narrow):
        if g.area < 1e-6:
            continue
        touch = g.boundary.intersection(core_b.buffer(0.2))
        mouths = [np.asarray(m.centroid.coords)[0] for m in _parts(touch.buffer(0.3))]
        # A sliver cut off a convex corner of the water is no channel: keep parts with two mouths (a channel
        # or a gap) or a long dead end (an inlet).
        mrr = g.minimum_rotated_rectangle
        xy = np.asarray(mrr.exterior.coords)[:4]
        sides = np.hypot(*(np.roll(xy, -1, axis=0) - xy).T)
        length = float(sides.max())
        if len(mouths) < 2 and (length < 2.0 * w or g.area < 1.5 * w * w):
            continue
        if not mouths:
            continue
        keep_out = g.buffer(d_safe_m + KEEP_OUT_GAP_M, quad_segs=4)
        out.append(Narrow(id=f"narrow{len(out) + 1}", poly=g, keep_out=keep_out, length_m=length,
                          mouths=np.array(mouths), waits=[]))
    for nar in out:
        shapely.prepare(nar.keep_out)
    every = unary_union([n.keep_out for n in out]) if out else None
    for nar in out:
        nar.waits = [_wait_places(water, nar, m, d_safe_m, every) for m in nar.mouths]
    return out


def _wait_places(water: Water, nar: Narrow, mouth: FloatArray, d_safe_m: float, avoid: object) -> FloatArray:
    """Waiting places at one mouth: outside every keep-out zone, off the lane out of the mouth, in the shrunk
    water, d_safe + WAIT_GAP_M apart, nearest first."""
    spacing = d_safe_m + WAIT_GAP_M
    # The lane: where boats come out of the mouth (towards the nearest core water).
    probe = mouth + np.column_stack([np.cos(np.linspace(0, 2 * math.pi, 32, endpoint=False)),
                                     np.sin(np.linspace(0, 2 * math.pi, 32, endpoint=False))]) * (2 * spacing)
    outside = water.in_nav(probe) & ~np.asarray(shapely.intersects_xy(nar.keep_out, probe[:, 0], probe[:, 1]))
    if outside.any():
        d = (probe[outside] - mouth).mean(axis=0)
        out_dir = d / max(float(np.hypot(*d)), 1e-9)
    else:
        out_dir = np.array([1.0, 0.0])
    lane = shapely.buffer(shapely.linestrings([mouth, mouth + out_dir * 40.0]), d_safe_m / 2 + 0.5)
    base = math.atan2(out_dir[1], out_dir[0])
    kept: list[FloatArray] = []
    r0 = d_safe_m + KEEP_OUT_GAP_M + spacing
    for ring in range(12):
        rad = r0 + ring * spacing
        n_ring = max(8, int(2 * math.pi * rad / spacing))
        offs = np.arange(n_ring) * (2 * math.pi / n_ring)
        offs = np.where(offs > math.pi, offs - 2 * math.pi, offs)
        ang = base + offs[np.argsort(np.abs(offs), kind="stable")]
        cand = mouth + rad * np.column_stack([np.cos(ang), np.sin(ang)])
        ok = water.in_nav(cand) & ~np.asarray(shapely.intersects_xy(lane, cand[:, 0], cand[:, 1]))
        if avoid is not None:
            ok &= ~np.asarray(shapely.intersects_xy(avoid, cand[:, 0], cand[:, 1]))
        for q in cand[ok]:
            if all(np.hypot(*(q - o)) >= spacing - 1e-9 for o in kept):
                kept.append(q)
        if len(kept) >= MAX_WAIT_PLACES:
            break
    if not kept:
        kept = [mouth + out_dir * r0]
    return np.array(kept[:MAX_WAIT_PLACES])


class Traffic:
    """The reservations of the narrows for a fleet of n boats (updated at the guidance rate)."""

    def __init__(self, water: Water, d_safe_m: float, n: int) -> None:
        self.narrows = find_narrows(water, d_safe_m)
        self.n = n
        self.blocked = np.full(n, -1, dtype=np.intp)  # the narrow each boat waits for (-1: none)
        self.yielding = np.zeros(n, dtype=bool)
        self._slot: dict[int, tuple[int, int, int]] = {}  # boat -> (narrow, mouth, place)
        self.blocked_s = np.zeros(n)
        self.yielding_s = np.zeros(n)
        self._t_last: float | None = None
        keep = [nr.keep_out for nr in self.narrows]
        self.keep_out = unary_union(keep) if keep else None
        if self.keep_out is not None:
            shapely.prepare(self.keep_out)
        self._free_water: object = None
        self._sides: list[Polygon] | None = None
        self._out_m = np.zeros((0, n))  # (S, N) route each boat has left in each keep-out zone (last update)
        self._d_safe = float(d_safe_m)

    @property
    def active(self) -> bool:
        return bool(self.narrows)

    def free_water(self, water: Water) -> object:
        """The shrunk water outside every keep-out zone (where a covering boat may stop)."""
        if self._free_water is None:
            fw = water.nav.difference(self.keep_out) if self.keep_out is not None else water.nav
            self._free_water = fw if not fw.is_empty else water.nav
        return self._free_water

    def out_of_narrows(self, water: Water, pts: FloatArray, boats: FloatArray | None = None) -> FloatArray:
        """pts (K, 2), those inside a keep-out zone moved to the nearest free water (a covering boat never
        parks on a channel others need): on the side of the narrows of the boat it is the target of, when
        `boats` (K, 2) are given (so a centroid in a channel does not flip the boat from mouth to mouth)."""
        if self.keep_out is None or not len(pts):
            return pts
        bad = np.asarray(shapely.intersects_xy(self.keep_out, pts[:, 0], pts[:, 1]), dtype=bool)
        if not bad.any():
            return pts
        out = pts.copy()
        fw = self.free_water(water)
        sides = self._side_parts(water)
        own = self._side_of(boats[bad]) if boats is not None else np.full(int(bad.sum()), -1)
        for j, i in enumerate(np.flatnonzero(bad)):
            into = sides[own[j]] if own[j] >= 0 else fw
            line = shapely.shortest_line(shapely.Point(pts[i]), into)
            out[i] = np.asarray(line.coords)[1]
        return out

    def _side_parts(self, water: Water) -> list[Polygon]:
        """The pieces of free water the narrows separate (prepared), computed once."""
        if self._sides is None:
            self._sides = _parts(self.free_water(water))
            for g in self._sides:
                shapely.prepare(g)
        return self._sides

    def _side_of(self, q: FloatArray) -> npt.NDArray[np.intp]:
        """(K,) the piece of free water each point is in (-1: in a keep-out zone)."""
        out = np.full(len(q), -1, dtype=np.intp)
        for k, g in enumerate(self._sides or []):
            out[np.asarray(shapely.intersects_xy(g, q[:, 0], q[:, 1]), dtype=bool) & (out < 0)] = k
        return out

    def crossing_wait_s(self, water: Water, p: FloatArray, home: FloatArray, speed_m_per_s: float) -> FloatArray:
        """(N,) a bound on the time a boat at p (N, 2) may wait for narrows on its way to `home` (N, 2): for a
        boat on another side of the narrows than its dock, the time to cross each narrow at `speed_m_per_s`
        (keep-out zone to keep-out zone), for the boats holding it the other way when it arrives; for a
        blocked boat, the holders' remaining route in the keep-out zone; none for a holder.

        [reading] One crossing per narrow: the holders going the other way cross it together (they follow
        one another, and none joins them ahead of a boat with a smaller margin waiting the other way)."""
        n = len(p)
        if not self.narrows:
            return np.zeros(n)
        self._side_parts(water)
        mine, dock = self._side_of(p), self._side_of(home)
        crossing = sum(nr.length_m + 2.0 * (self._d_safe + KEEP_OUT_GAP_M) for nr in self.narrows) / speed_m_per_s
        wait = np.where(mine != dock, crossing, 0.0)
        held = np.zeros(n, dtype=bool)
        for nr in self.narrows:
            held[[h for h in nr.holders if h < n]] = True
        wait[held] = 0.0  # crossing now: the crossing is its trip (in the geodesic distance), not a wait
        for i in np.flatnonzero(self.blocked[:n] >= 0):
            # waiting now: until the holders are out (it falls as they go, so h_en holds while it waits)
            wait[i] = self.narrows[int(self.blocked[i])].clear_m / speed_m_per_s
        return wait

    # --------------------------------------------------------------------------------------- reservation

    def _need(self, p: FloatArray, paths: tuple[FloatArray, ...]) -> tuple[BoolArray, BoolArray, npt.NDArray[np.intp],
                                                                       npt.NDArray[np.intp]]:
        """(S, N) in the keep-out zone, (S, N) needs the narrow, (S, N) entry and exit mouths (-1 none)."""
        s, n = len(self.narrows), len(p)
        inside = np.zeros((s, n), dtype=bool)
        need = np.zeros((s, n), dtype=bool)
        entry = np.full((s, n), -1, dtype=np.intp)
        exit_ = np.full((s, n), -1, dtype=np.intp)
        lines = [shapely.linestrings(pa) if len(pa) >= 2 and np.ptp(pa, axis=0).any() else None for pa in paths]
        for k, nar in enumerate(self.narrows):
            inside[k] = shapely.intersects_xy(nar.keep_out, p[:, 0], p[:, 1])
            for i in range(n):
                ln = lines[i] if i < len(lines) else None
                if ln is None or not shapely.intersects(ln, nar.poly):
                    continue
                cut = ln.intersection(nar.keep_out)
                pts = shapely.get_coordinates(cut)
                if not len(pts):
                    continue
                along = np.array([ln.project(shapely.Point(q)) for q in pts])
                first, last = pts[int(np.argmin(along))], pts[int(np.argmax(along))]
                # (a boat already waiting for it keeps needing it over twice the distance: no blocked / clear
                # chatter as its route wobbles at the edge of the look-ahead)
                ahead = LOOKAHEAD_M * (2.0 if self.blocked[i] == k else 1.0)
                if inside[k, i] or float(along.min()) <= ahead:
                    need[k, i] = True
                    entry[k, i] = int(np.argmin(np.hypot(*(nar.mouths - first).T)))
                    goal_inside = shapely.intersects_xy(nar.keep_out, paths[i][-1, 0], paths[i][-1, 1])
                    exit_[k, i] = -1 if goal_inside else int(np.argmin(np.hypot(*(nar.mouths - last).T)))
                    self._out_m[k, i] = nar.length_m if goal_inside else float(along.max())
            need[k] |= inside[k]
        return inside, need, entry, exit_

    def update(self, t_s: float, p: FloatArray, paths: tuple[FloatArray, ...], margin: FloatArray,
               ) -> tuple[dict[int, FloatArray], list[TrafficEvent]]:
        """Reserve the narrows for the boats at p (N, 2) on their routes `paths`; returns the waiting place
        each blocked or yielding boat steers for instead, and the events of this update."""
        if self._t_last is not None and t_s > self._t_last:
            span = t_s - self._t_last
            self.blocked_s += span * ((self.blocked >= 0) & ~self.yielding)
            self.yielding_s += span * self.yielding
        self._t_last = t_s
        events: list[TrafficEvent] = []
        if not self.narrows:
            return {}, events
        self._out_m = np.zeros((len(self.narrows), len(p)))
        inside, need, entry, exit_ = self._need(p, paths)
        was_blocked, was_yielding = self.blocked.copy(), self.yielding.copy()
        self.blocked[:] = -1
        self.yielding[:] = False
        goals: dict[int, FloatArray] = {}
        order = np.lexsort((np.arange(len(p)), margin))  # smallest margin first
        for k, nar in enumerate(self.narrows):
            nar.holders = {h for h in nar.holders if need[k, h]}
            if not nar.holders:
                nar.exit_mouth = -1
            waiting = False  # a boat with a smaller margin waits for this narrow the other way
            for i in order.tolist():
                if not need[k, i] or i in nar.holders:
                    continue
                same_way = nar.holders and exit_[k, i] == nar.exit_mouth and exit_[k, i] >= 0 and all(
                    entry[k, h] == entry[k, i] for h in nar.holders) and not (waiting and not inside[k, i])
                if not nar.holders or same_way:
                    if not nar.holders:
                        nar.exit_mouth = int(exit_[k, i])
                    nar.holders.add(i)
                    continue
                # The narrow is held the other way: wait at this boat's own mouth (or back out to it).
                back = bool(inside[k, i] and shapely.intersects_xy(nar.poly.buffer(0.5), p[i, 0], p[i, 1]))
                mouth = int(entry[k, i]) if entry[k, i] >= 0 else int(np.argmin(np.hypot(*(nar.mouths - p[i]).T)))
                if back:
                    # in the narrow, facing its holders: back out by the mouth the holders leave by (behind it)
                    mouth = nar.exit_mouth if nar.exit_mouth >= 0 else mouth
                goals[i] = self._place(i, k, mouth, nar)
                self.blocked[i] = k
                self.yielding[i] = back
                waiting = True
            # how long its holders may still need it (the most remaining route in its keep-out zone)
            nar.clear_m = max((float(self._out_m[k, h]) for h in nar.holders), default=0.0)
        # Deadlocks: a holder blocked on another narrow whose holders wait for one it holds: the larger margin
        # yields what it holds.
        for k, nar in enumerate(self.narrows):
            for a in list(nar.holders):
                b_k = int(self.blocked[a])
                if b_k < 0:
                    continue
                for b in list(self.narrows[b_k].holders):
                    if int(self.blocked[b]) == k:
                        loser = a if (margin[a], a) > (margin[b], b) else b
                        lost = k if loser == a else b_k
                        self.narrows[lost].holders.discard(loser)
                        mouth = int(entry[lost, loser]) if entry[lost, loser] >= 0 else 0
                        goals[loser] = self._place(loser, lost, mouth, self.narrows[lost])
                        self.yielding[loser] = True
        for i in range(len(p)):
            if self.blocked[i] < 0 and not self.yielding[i]:
                self._slot.pop(i, None)
        for i in np.flatnonzero(self.yielding & ~was_yielding):
            held = self.narrows[int(self.blocked[i])] if self.blocked[i] >= 0 else None
            name = held.id if held else "a narrow"
            events.append(TrafficEvent("yield", int(i), name, f"yields {name} (larger energy margin), backing out"))
        for i in np.flatnonzero((self.blocked >= 0) & ~self.yielding & (was_blocked < 0)):
            nar = self.narrows[int(self.blocked[i])]
            events.append(TrafficEvent("blocked", int(i), nar.id, f"waits outside {nar.id} (one-way, in use)"))
        for i in np.flatnonzero((was_blocked >= 0) & (self.blocked < 0) & ~self.yielding):
            nar = self.narrows[int(was_blocked[i])]
            events.append(TrafficEvent("clear", int(i), nar.id, f"{nar.id} clear, going through"))
        return goals, events

    def _place(self, i: int, k: int, mouth: int, nar: Narrow) -> FloatArray:
        """Boat i's own waiting place at `mouth` of narrow k (kept while it waits there)."""
        mine = self._slot.get(i)
        if mine is not None and mine[:2] == (k, mouth):
            return nar.waits[mouth][mine[2]]
        used = {s[2] for j, s in self._slot.items() if j != i and s[:2] == (k, mouth)}
        places = nar.waits[mouth]
        slot = next((s for s in range(len(places)) if s not in used), len(places) - 1)
        self._slot[i] = (k, mouth, slot)
        return places[slot]

    def summary(self) -> list[dict[str, object]]:
        """The narrows for the summary and the maps: id, length, mouths and outline."""
        return [{"id": n.id, "length_m": round(n.length_m, 2), "mouths": np.round(n.mouths, 2).tolist(),
                 "outline": np.round(np.asarray(n.poly.exterior.coords), 2).tolist()} for n in self.narrows]
