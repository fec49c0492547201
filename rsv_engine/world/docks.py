"""Shared charging docks: capacity, holding points outside the dock radius, a queue ordered by energy margin."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from rsv_engine.world.water import Water

__all__ = ["Docks"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
BoolArray = npt.NDArray[np.bool_]

HOLD_GAP_M = 1.0  # extra distance between holding points, and between the dock disk and the first ring
N_HOLD_CANDIDATES = 24  # candidate holding points per ring


class Docks:
    """Which boats may charge at each dock, and where the others wait.

    A boat that turns for home (COVER -> RETURN) is admitted if its dock has a free place, else it queues
    and steers for a holding point outside the dock's charging disk (so it neither charges nor crowds the
    boat that does). A place frees when its boat has left the disk again (LEAVE -> COVER); the queued boat
    with the smallest energy margin h_en is admitted next. Holding points lie on rings around the dock,
    at least d_safe + HOLD_GAP_M apart and outside the disk, in the water at least the clearance from land,
    nearest to the open water first.

    [reading] A queued boat is home: the reserve E_res is what it waits on. Its energy barrier therefore
    measures h_en = E - E_min - K_dis/v_ret * (distance to the dock - d_ch), without E_res, so waiting
    does not push it into the busy disk; the reserve (524 mV by default, ~2600 s of drain) bounds the wait.
    """

    def __init__(self, station_xy: FloatArray, radius_m: FloatArray, capacity: IntArray, home: IntArray, *,
                 water: Water, d_safe_m: float) -> None:
        self.station_xy = np.asarray(station_xy, dtype=float)  # (S, 2)
        self.radius = np.asarray(radius_m, dtype=float)  # (S,)
        self.capacity = np.asarray(capacity, dtype=int)  # (S,)
        self.home = np.asarray(home, dtype=np.intp)  # (N,) station index of each boat
        n = len(self.home)
        self.admitted: list[set[int]] = [set() for _ in range(len(self.station_xy))]
        self.queue: list[list[int]] = [[] for _ in range(len(self.station_xy))]
        self.queued = np.zeros(n, dtype=bool)
        self.holds = np.zeros(n, dtype=bool)  # holds a place at its dock (admitted)
        self._n_admitted = np.zeros(len(self.station_xy), dtype=np.intp)
        self._free = self.capacity > 0  # (S,) a place free and nobody waiting, kept up to date
        self._slot = np.full(n, -1, dtype=np.intp)
        self.hold_points = [self._holding_points(k, water, d_safe_m) for k in range(len(self.station_xy))]

    def _holding_points(self, k: int, water: Water, d_safe_m: float) -> FloatArray:
        """(H, 2) holding points of dock k, best first."""
        c, r = self.station_xy[k], self.radius[k]
        spacing = d_safe_m + HOLD_GAP_M
        # Seaward direction: away from the nearest land.
        cp, dist, _ = water.nearest_land(c[None, :], k=1)
        away = c - cp[0, 0]
        base = math.atan2(away[1], away[0]) if np.hypot(*away) > 1e-9 else 0.0
        pts = []
        for ring in range(1, 6):
            rad = r + ring * spacing
            n_ring = max(1, min(N_HOLD_CANDIDATES, int(2 * math.pi * rad / spacing)))
            offs = np.arange(n_ring) * (2 * math.pi / n_ring)
            offs = np.where(offs > math.pi, offs - 2 * math.pi, offs)
            ang = base + offs[np.argsort(np.abs(offs), kind="stable")]
            cand = c + rad * np.column_stack([np.cos(ang), np.sin(ang)])
            ok = water.in_nav(cand) & (water.land_distance(cand) >= water.clearance_m)
            pts.extend(cand[ok])
            if len(pts) >= 8:
                break
        # Keep points at least `spacing` apart.
        kept: list[FloatArray] = []
        for q in pts:
            if all(np.hypot(*(q - o)) >= spacing - 1e-9 for o in kept):
                kept.append(q)
        if not kept:  # a dock in a tiny pocket of water: wait just outside the disk, seaward
            kept = [c + (r + spacing) * np.array([math.cos(base), math.sin(base)])]
        return np.array(kept)

    # ------------------------------------------------------------------------------------- transitions

    def request(self, i: int) -> bool:
        """Boat i turns for home: True if admitted, False if it queues."""
        k = int(self.home[i])
        if i in self.admitted[k]:
            return True
        if len(self.admitted[k]) < self.capacity[k] and not self.queue[k]:
            self._admit(k, i)
            return True
        self.queue[k].append(i)
        self.queued[i] = True
        self._free[k] = False
        used = {int(self._slot[j]) for j in self.queue[k] if j != i}
        self._slot[i] = next(s for s in range(len(self.queue[k]) + 1) if s not in used)
        return False

    def release(self, i: int, margin_mv: FloatArray) -> list[int]:
        """Boat i has left its dock: free its place, admit queued boats (smallest margin first); returns them."""
        k = int(self.home[i])
        self.admitted[k].discard(i)
        self.holds[i] = False
        self._n_admitted[k] = len(self.admitted[k])
        out = []
        while self.queue[k] and len(self.admitted[k]) < self.capacity[k]:
            j = min(self.queue[k], key=lambda b: (float(margin_mv[b]), b))
            self.queue[k].remove(j)
            self.queued[j] = False
            self._slot[j] = -1
            self._admit(k, j)
            out.append(j)
        self._free[k] = len(self.admitted[k]) < self.capacity[k] and not self.queue[k]
        return out

    def _admit(self, k: int, i: int) -> None:
        self.admitted[k].add(i)
        self.holds[i] = True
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
        self.hold_points[k] = self._holding_points(k, water, d_safe_m)

    # ------------------------------------------------------------------------------------- goals

    def goals(self) -> FloatArray:
        """(N, 2) where each boat heads when going home: its dock, or its holding point while queued."""
        g = self.station_xy[self.home].copy()
        for i in np.flatnonzero(self.queued):
            pts = self.hold_points[int(self.home[i])]
            g[i] = pts[min(int(self._slot[i]), len(pts) - 1)]
        return g

    def occupancy(self) -> list[dict[str, object]]:
        return [{"admitted": sorted(a), "queue": list(q)} for a, q in zip(self.admitted, self.queue, strict=True)]
