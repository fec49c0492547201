"""Shared charging docks: berths, holding places outside the dock radius, a line of the boats without a
place ordered by energy, and the wait a boat may have at its dock (the queue-aware part of the energy reserve)."""

from __future__ import annotations

import heapq
import math

import numpy as np
import numpy.typing as npt
import shapely
from shapely.ops import polylabel

from rsv_engine.world.water import Water

__all__ = ["BERTH_EDGE_M", "HOLD_GAP_M", "Docks"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
BoolArray = npt.NDArray[np.bool_]

HOLD_GAP_M = 1.0  # extra distance between holding points, and between the dock disk and the first ring
N_HOLD_CANDIDATES = 24  # candidate holding points per ring (more on the outer rings: their circumference)
MAX_HOLD_RINGS = 60  # rings searched for holding places (a pocket of water may hold fewer than asked)
BERTH_EDGE_M = 0.3  # a berth lies at least this far inside its dock's disk (a boat on it is in the disk)
# Spacing the berths keep (on top of d_safe): the keep-apart barrier's own margin (barrier.SEPARATION_MARGIN_M)
# plus what two boats drift off their berths: a boat holds its berth only to within ~0.3 m (it drifts
# sideways at up to ~0.2 m/s in the disturbances, measured). Measured on the crowd battery: five berths
# 2.59 m apart and two 2.4 m apart broke d_safe (min 1.55 m, 1.89 m), three 2.94 m apart held it.
BERTH_GAP_M = 0.9
# A boat on its berth or holding place is pulled only once it has drifted this far from it: with a pull of
# K_q |e| / sqrt(|e|^2 + Delta_q^2) right down to the point, an underactuated boat overshoots its place, turns
# at the yaw-rate limit and circles it, sliding sideways into the boats on the places beside it.
PLACE_DEADBAND_M = 0.15


def berth_gap_m(capacity: int, d_safe_m: float) -> float:
    """The least distance between two berths of a dock [m] (the plan check's bound; one berth: 0)."""
    return d_safe_m + BERTH_GAP_M if capacity > 1 else 0.0


class Docks:
    """Which boats may charge at each dock, where each charges (its berth) and where the others wait.

    A dock of capacity k has k berths: points in its charging disk at least d_safe + BERTH_GAP_M apart (the
    centre for k = 1, the paper's station; for k > 1 a ring across the approach, so the near berth does not
    stand in the way of the far one). A boat that turns for home (COVER -> RETURN) is admitted if its dock
    has a free place (it books that berth and steers for it), else it queues and steers for a holding place
    of its own outside the dock's charging disk (so it neither charges nor crowds the boats that do). A place
    frees when its boat has left the disk again (LEAVE -> COVER). Where a dock has more boats than places, the
    boats without one form a line, lowest energy first (`line`), and a free place is the front's: a queued
    front is admitted; a covering front is called in as soon as anybody queues behind it (so the place is
    never held empty for a boat that may cover for an hour while others wait). Holding places lie on rings
    around the dock, at least d_safe + HOLD_GAP_M apart and outside the disk, in the water at least the
    clearance from land, off the approach corridor (the water path from the dock to the open water, which
    admitted boats need), nearest to the dock first; there are as many as the dock's boats can queue.

    [reading] The reserve counts the wait: `wait_s` bounds the time each boat would wait for a place at its
    dock (a c-server schedule of the boats holding places, then the line); the energy
    barrier adds K_dis times it to E_res (simulation.py), so a boat turns home early enough to wait as well.
    """

    def __init__(self, station_xy: FloatArray, radius_m: FloatArray, capacity: IntArray, home: IntArray, *,
                 water: Water, d_safe_m: float, avoid: object = None) -> None:
        self.station_xy = np.asarray(station_xy, dtype=float)  # (S, 2)
        self.radius = np.asarray(radius_m, dtype=float)  # (S,)
        self.capacity = np.asarray(capacity, dtype=int)  # (S,)
        self.home = np.asarray(home, dtype=np.intp)  # (N,) station index of each boat
        n = len(self.home)
        s = len(self.station_xy)
        self.admitted: list[set[int]] = [set() for _ in range(s)]
        self.queue: list[list[int]] = [[] for _ in range(s)]
        self.queued = np.zeros(n, dtype=bool)
        self.holds = np.zeros(n, dtype=bool)  # holds a place at its dock (admitted)
        self._n_admitted = np.zeros(s, dtype=np.intp)
        self._free = self.capacity > 0  # (S,) a place free and nobody waiting, kept up to date
        self._slot = np.full(n, -1, dtype=np.intp)  # holding place of a queued boat
        self.berth = np.full(n, -1, dtype=np.intp)  # berth of an admitted boat
        self._n_homed = np.bincount(self.home, minlength=s)
        self._over = self._n_homed > self.capacity  # (S,) more boats than places: they take turns (`line`)
        self.d_safe_m = float(d_safe_m)
        self._avoid = avoid  # water no holding place may take (the one-way narrows' keep-out zones)
        self._seaward_cache = [self._seaward(k, water) for k in range(s)]
        self.berths = [self._berth_points(k, water) for k in range(s)]
        self.hold_points = [self._holding_points(k, water) for k in range(s)]

    # ------------------------------------------------------------------------------------- geometry

    def _seaward(self, k: int, water: Water) -> float:
        """Direction (rad) from dock k away from its nearest land."""
        c = self.station_xy[k]
        cp, _, _ = water.nearest_land(c[None, :], k=1)
        away = c - cp[0, 0]
        return math.atan2(away[1], away[0]) if np.hypot(*away) > 1e-9 else 0.0

    def _berth_points(self, k: int, water: Water) -> FloatArray:
        """(capacity, 2) berths of dock k: the centre for one, else a ring across the seaward direction.

        [reading] `berth_gap_m` apart where the disk allows (a ring of radius r - BERTH_EDGE_M holds k berths
        2 (r - BERTH_EDGE_M) sin(pi / k) apart, `berth_spacing_m`), so boats holding them (within
        PLACE_DEADBAND_M and what they drift) seldom meet each other's keep-apart rows; the plan check refuses a
        dock whose berths would be closer."""
        c, r, cap = self.station_xy[k], float(self.radius[k]), int(self.capacity[k])
        if cap <= 1:
            return c[None, :].copy()
        # no further out than the spacing needs, so a boat that drifts off its berth stays in the disk
        need = berth_gap_m(cap, self.d_safe_m) / (2.0 * math.sin(math.pi / cap))
        rho = max(0.0, min(need, r - BERTH_EDGE_M))
        base = self._seaward(k, water) + math.pi / 2  # the first berth beside the approach, not in it
        ang = base + np.arange(cap) * (2.0 * math.pi / cap)
        return c + rho * np.column_stack([np.cos(ang), np.sin(ang)])

    def berth_spacing_m(self, k: int) -> float:
        """Smallest distance between two berths of dock k (inf for one berth)."""
        b = self.berths[k]
        if len(b) < 2:
            return math.inf
        d = np.hypot(*(b[:, None, :] - b[None, :, :]).transpose(2, 0, 1))
        return float(d[np.triu_indices(len(b), k=1)].min())

    def _corridor(self, k: int, water: Water) -> object:
        """The approach corridor of dock k: its water path to the open water (the point of the shrunk water
        farthest from land), d_safe + HOLD_GAP_M either side."""
        c = self.station_xy[k]
        nav = water.nav
        half = self.d_safe_m + HOLD_GAP_M
        if nav.is_empty:
            return shapely.Point(c).buffer(half)
        far = np.asarray(polylabel(max(getattr(nav, "geoms", [nav]), key=lambda g: g.area), tolerance=1.0).coords)[0]
        path = water.route(c[None, :], far[None, :], with_paths=True).paths
        line = shapely.linestrings(path[0]) if path and len(path[0]) >= 2 else shapely.linestrings([c, far])
        return shapely.buffer(line, half)

    def _holding_points(self, k: int, water: Water) -> FloatArray:
        """(H, 2) holding places of dock k, best first: as many as its boats can queue (when the water has
        room for them)."""
        c, r = self.station_xy[k], self.radius[k]
        spacing = self.d_safe_m + HOLD_GAP_M
        want = max(1, int(self._n_homed[k]) - int(self.capacity[k]))
        base = self._seaward(k, water)
        corridor = self._corridor(k, water)
        kept: list[FloatArray] = []
        for ring in range(1, MAX_HOLD_RINGS + 1):
            rad = r + ring * spacing
            n_ring = max(1, min(max(N_HOLD_CANDIDATES, ring * 8), int(2 * math.pi * rad / spacing)))
            offs = np.arange(n_ring) * (2 * math.pi / n_ring)
            offs = np.where(offs > math.pi, offs - 2 * math.pi, offs)
            ang = base + offs[np.argsort(np.abs(offs), kind="stable")]
            cand = c + rad * np.column_stack([np.cos(ang), np.sin(ang)])
            ok = water.in_nav(cand) & (water.land_distance(cand) >= water.clearance_m)
            ok &= ~np.asarray(shapely.intersects_xy(corridor, cand[:, 0], cand[:, 1]), dtype=bool)
            if self._avoid is not None:
                ok &= ~np.asarray(shapely.intersects_xy(self._avoid, cand[:, 0], cand[:, 1]), dtype=bool)
            for q in cand[ok]:
                if all(np.hypot(*(q - o)) >= spacing - 1e-9 for o in kept):
                    kept.append(q)
            if len(kept) >= want:
                break
        if not kept:  # a dock in a tiny pocket of water: wait just outside the disk, seaward
            kept = [c + (r + spacing) * np.array([math.cos(base), math.sin(base)])]
        return np.array(kept[:max(want, 1)])

    # ------------------------------------------------------------------------------------- transitions

    def line(self, k: int, energy_mv: FloatArray) -> list[int]:
        """The boats of dock k without a place (queued or still covering), lowest energy first.

        [reading] Energy, not the margin, orders the line: every boat without a place drains at the same
        K_dis, so the order never changes while they wait or cover, and no boat's place in the schedule (its
        wait reserve) jumps back when another turns home first (ordered by margin, which moves with the trip
        home, it did: h_en stepped down by a whole charge cycle)."""
        idx = np.flatnonzero((self.home == k) & ~self.holds)
        return sorted((int(b) for b in idx), key=lambda b: (float(energy_mv[b]), b))

    def request(self, i: int, energy_mv: FloatArray | None = None) -> bool:
        """Boat i turns for home: True if admitted, False if it queues.

        On a dock with more boats than places a free place belongs to the front of the line (`line`): boat
        i is admitted only if it is the front, else it queues (and `fill` calls the front in)."""
        k = int(self.home[i])
        if i in self.admitted[k]:
            return True
        if len(self.admitted[k]) < self.capacity[k] and not self.queue[k]:
            if energy_mv is None or not self._over[k] or self.line(k, energy_mv)[0] == i:
                self._admit(k, i)
                return True
        self.queue[k].append(i)
        self.queued[i] = True
        self._free[k] = False
        used = {int(self._slot[j]) for j in self.queue[k] if j != i}
        self._slot[i] = next(s for s in range(len(self.queue[k]) + 1) if s not in used)
        return False

    def release(self, i: int, energy_mv: FloatArray) -> tuple[list[int], list[int]]:
        """Boat i has left its dock: free its place and `fill` the dock; returns (admitted from the queue,
        called in while covering)."""
        k = int(self.home[i])
        self.admitted[k].discard(i)
        self.holds[i] = False
        self.berth[i] = -1
        self._n_admitted[k] = len(self.admitted[k])
        return self.fill(k, energy_mv)

    def fill(self, k: int, energy_mv: FloatArray) -> tuple[list[int], list[int]]:
        """Give dock k's free places to the front of its line: a queued boat is admitted; a covering boat
        is called in (admitted; the caller turns it home) when somebody queues behind it, else the place
        stays booked for it. Returns (admitted from the queue, called in)."""
        dequeued: list[int] = []
        called: list[int] = []
        while len(self.admitted[k]) < self.capacity[k]:
            line = self.line(k, energy_mv) if self._over[k] else sorted(
                self.queue[k], key=lambda b: (float(energy_mv[b]), b))
            if not line:
                break
            j = line[0]
            if self.queued[j]:
                self.queue[k].remove(j)
                self.queued[j] = False
                self._slot[j] = -1
                dequeued.append(j)
            elif self.queue[k]:
                called.append(j)
            else:
                break
            self._admit(k, j)
        self._free[k] = len(self.admitted[k]) < self.capacity[k] and not self.queue[k]
        return dequeued, called

    def _admit(self, k: int, i: int) -> None:
        used = {int(self.berth[j]) for j in self.admitted[k]}
        self.admitted[k].add(i)
        self.holds[i] = True
        self.berth[i] = next(b for b in range(int(self.capacity[k])) if b not in used)
        self._n_admitted[k] = len(self.admitted[k])
        self._free[k] = len(self.admitted[k]) < self.capacity[k] and not self.queue[k]

    def may_charge(self) -> BoolArray:
        """(N,) whether each boat would charge in its dock's disk: it holds a place there, or the dock has a
        free one and nobody waiting (a boat passing through a full dock does not charge)."""
        return self.holds | self._free[self.home]

    def move_station(self, k: int, xy: FloatArray, radius_m: float, water: Water, d_safe_m: float) -> None:
        """A live edit moved or resized dock k."""
        self.station_xy[k] = xy
        self.radius[k] = radius_m
        self.d_safe_m = float(d_safe_m)
        self._seaward_cache[k] = self._seaward(k, water)
        self.berths[k] = self._berth_points(k, water)
        self.hold_points[k] = self._holding_points(k, water)

    # ------------------------------------------------------------------------------------- goals

    def clear_of_docks(self, targets: FloatArray, water: Water) -> FloatArray:
        """(M, 2) covering targets moved out of the shared docks: a target within r + d_safe + HOLD_GAP_M of
        a dock with more than one place or more boats than places goes radially out to that circle (where it
        is navigable water), so no covering boat parks among the boats charging there. The paper's docks
        (one boat, one place) keep their targets."""
        shared = np.flatnonzero((self.capacity > 1) | self._over)
        if shared.size == 0 or len(targets) == 0:
            return targets
        out = np.array(targets, dtype=float, copy=True)
        for k in shared:
            c = self.station_xy[k]
            reach = float(self.radius[k]) + self.d_safe_m + HOLD_GAP_M
            e = out - c
            d = np.hypot(e[:, 0], e[:, 1])
            near = np.flatnonzero(d < reach)
            if near.size == 0:
                continue
            away = np.where(d[near, None] > 1e-9, e[near] / np.maximum(d[near], 1e-9)[:, None],
                            np.array([math.cos(self._seaward_cache[k]), math.sin(self._seaward_cache[k])]))
            moved = c + reach * away
            ok = water.in_nav(moved)
            out[near[ok]] = moved[ok]
        return out


    def goals(self, p: FloatArray | None = None) -> FloatArray:
        """(N, 2) where each boat heads when going home: its berth, or its holding place while queued.

        With positions p (N, 2): on a shared dock (capacity > 1, or more boats than places) the goal of a boat
        within PLACE_DEADBAND_M of its berth or holding place is where it is, and the nearest point of that
        disk further out, so it holds its place instead of circling it [reading: the paper's one boat per
        dock steers for the dock's centre, unchanged]."""
        g = self.station_xy[self.home].copy()
        for i in np.flatnonzero(self.holds):
            g[i] = self.berths[int(self.home[i])][int(self.berth[i])]
        for i in np.flatnonzero(self.queued):
            pts = self.hold_points[int(self.home[i])]
            g[i] = pts[min(int(self._slot[i]), len(pts) - 1)]
        if p is not None:
            shared = (self.capacity > 1) | (self._n_homed > self.capacity)
            placed = (self.holds | self.queued) & shared[self.home]
            if placed.any():
                e = p[placed] - g[placed]
                d = np.hypot(e[:, 0], e[:, 1])
                g[placed] += e * (np.minimum(d, PLACE_DEADBAND_M) / np.maximum(d, 1e-12))[:, None]
        return g

    # ------------------------------------------------------------------------------------- waiting

    def wait_s(self, travel_s: FloatArray, energy_mv: FloatArray, charging: BoolArray, leaving: BoolArray, *,
               full_mv: float, charge_mv_per_s: float, discharge_mv_per_s: float, return_speed_m_per_s: float,
               ) -> FloatArray:
        """(N,) a bound on how long each boat would wait at its dock for a place, were it to head home now.

        Per dock of capacity c, a c-server schedule: each place frees when its boat has reached it
        (`travel_s`, at v_ret), charged to `full_mv` (`charging` ones are charging now) and left the disk
        (LEAVE ones: about to); then the dock's line (`line`: queued and covering boats, lowest energy first,
        the order in which places are given) each take the next place to free. A boat whose place frees at
        f waits f less its trip to its holding place (which it makes meanwhile; the trip is in eps already),
        and its place then frees after its last leg in, its charge and its exit. The bound falls by a second
        per second as the schedule runs, so h_en holds while a boat waits. Zero for a dock with room for all
        its boats (the paper: one boat per dock).
        """
        n = len(self.home)
        wait = np.zeros(n)
        kd, kc = discharge_mv_per_s, charge_mv_per_s
        for k in range(len(self.station_xy)):
            cap = int(self.capacity[k])
            if not self._over[k]:
                continue
            exit_s = 2.0 * float(self.radius[k]) + 2.0  # from the berth out of the disk at ~1 m/s, with margin
            free_at: list[float] = []
            for j in self.admitted[k]:
                if leaving[j]:
                    free_at.append(exit_s)
                    continue
                e_arr = energy_mv[j] if charging[j] else energy_mv[j] - kd * travel_s[j]
                free_at.append(travel_s[j] + max(full_mv - e_arr, 0.0) / kc + exit_s)
            free_at.extend([0.0] * (cap - len(free_at)))
            heapq.heapify(free_at)
            pts = self.hold_points[k]
            leg = (np.hypot(*(pts - self.station_xy[k]).T) - float(self.radius[k])) / return_speed_m_per_s
            n_queued = len(self.queue[k])
            for b in self.line(k, energy_mv):
                f = heapq.heappop(free_at)
                # the last leg, from its holding place (the one it has, or would get) into the disk
                slot = int(self._slot[b]) if self.queued[b] else n_queued
                last = min(float(leg[min(slot, len(leg) - 1)]), float(travel_s[b]))
                wait[b] = max(0.0, f - (travel_s[b] - last))
                arrive = max(f + last, float(travel_s[b]))
                e_arr = energy_mv[b] - kd * arrive
                heapq.heappush(free_at, arrive + max(full_mv - e_arr, 0.0) / kc + exit_s)
        return wait

    def occupancy(self) -> list[dict[str, object]]:
        return [{"admitted": sorted(a), "queue": list(q), "berths": {int(b): int(self.berth[b]) for b in a}}
                for a, q in zip(self.admitted, self.queue, strict=True)]
