"""Navigable water: the region shrunk by the clearance, shortest paths in it, geodesic distance.

Paths come from rsv_engine.world.navigation: a constrained Delaunay triangulation of the shrunk water
(shapely / GEOS) searched by Polyanya, an exact any-angle A* over the mesh, in numba for the whole fleet at
once (that module's docstring weighs it against visibility graphs and triangle-channel funnels). Set-up is
the triangulation, so a charted coast of 5 000 vertices and 200 islands is ready in under a second of CPU;
the pairwise visibility graph it replaces grew as O(n^3) (499 vertices: ~500 s, 1.7 GB).

A route's bends sit at reflex vertices of the shrunk water, pushed PATH_MARGIN_M further from land along the
corner's bisector (back onto the corner where a push would swing a leg onto land).

Caching, because the guidance re-plans every boat at 10 Hz while boats move a few cm between plans:
- a goal asked for FIELD_AFTER times (a dock, a holding point; moving CVT targets never repeat exactly) gets
  a distance field: the geodesic distance and next corner of every mesh vertex, from one search over the
  whole water. A boat's search then covers only what it sees and ends at the first corner it reaches;
- per field, each triangle keeps the first corner found by the last search started in it. A start in that
  triangle that still sees the corner reuses it while 2 |p - p_searched| <= REUSE_TOL x the route's length:
  the route is then within REUSE_TOL of the shortest (|p - v| + d(v) <= |p - p0| + d*(p0) <= 2 |p - p0| +
  d*(p)). A fleet query is then one located point, one walk and one lookup per boat.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from dataclasses import field as dc_field

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.polygon import orient

from rsv_engine.world.navigation import FieldStore, NavMesh, assemble_paths, field_chains

__all__ = ["Route", "Water", "graph_size"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
BoolArray = npt.NDArray[np.bool_]

FIELD_AFTER = 2  # a goal asked for this many times (a dock, a holding point) gets its distance field
CACHE_GOALS = 64  # distance fields kept (least recently used dropped)
TAILS_PER_FIELD = 4096  # checked tails kept per field (all dropped when full)
ARC_SEGMENTS = 4  # segments per quarter circle of the shrunk water's rounded corners (sagitta 2% of clearance)
VISIBILITY_TOL_M = 1e-6  # a segment along the shrunk water's edge counts as inside
CONVEX_TOL = 1e-9  # relative area difference to the convex hull under which the water counts as convex
# A path's bends lie this much further from land than the clearance (pushed along the corner's bisector):
# a boat following a path then stays clear of its keep-in constraint (the arcs' chords cut 2 % of the
# radius), so it neither grinds along the barrier nor meets an energy-vs-land conflict at a corner.
PATH_MARGIN_M = 0.3
# A cached first corner is kept while the route it gives stays within this fraction of the shortest (the
# bound 2 |p - p_searched| / length; see navigation._route_field): at 10 Hz a boat re-searches every few metres.
REUSE_TOL = 2e-3
LOOKAHEAD_M = 1.5  # a boat this close to its next vertex steers for the one after (no slowing at vertices)


@dataclass(frozen=True)
class Route:
    """Shortest routes of N boats to their goals in the shrunk water.

    `next_xy` (N, 2) the point to steer for now (the goal itself when the straight segment stays in the
    shrunk water); `anchor` (N, 2) and `offset_m` (N,) give the geodesic length as
    |p - anchor| + offset_m (anchor = first vertex of the path, offset = the rest of it); `length_m` (N,);
    `direct` (N,) whether the straight segment is free; `paths` the vertex lists (start .. goal) per boat;
    `reachable` (N,) False where the goal lies in another piece of the shrunk water (the route is then the
    straight line and `direct` True: the keep-in barrier keeps the boat off the land).
    """

    next_xy: FloatArray
    anchor: FloatArray
    offset_m: FloatArray
    length_m: FloatArray
    direct: BoolArray
    paths: tuple[FloatArray, ...]
    reachable: BoolArray | None = None


@dataclass
class _Field:
    """A goal's distance field: geodesic distance and next corner of every mesh vertex, the per-triangle
    cache of first corners, and each first corner's checked tail (pushed bends, length to the goal)."""

    dist: FloatArray
    pred: npt.NDArray[np.int64]
    cache_v: npt.NDArray[np.int64]
    cache_p: FloatArray
    tails: dict[int, tuple[FloatArray, float]] = dc_field(default_factory=dict)


def _reflex_vertices(gw: Polygon | MultiPolygon) -> FloatArray:
    """(M, 2) the reflex vertices of `gw` (the only places a shortest path bends): the visibility graph's nodes."""
    polys = list(gw.geoms) if isinstance(gw, MultiPolygon) else [gw]
    nodes = []
    for poly in polys:
        poly = orient(poly, sign=1.0)  # water on the left of every ring
        for ring in (poly.exterior, *poly.interiors):
            c = np.asarray(ring.coords)[:-1, :2]
            if len(c) < 3:
                continue
            a, b = c - np.roll(c, 1, axis=0), np.roll(c, -1, axis=0) - c
            cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
            nodes.append(c[cross < -1e-12])  # a right turn with water on the left: a reflex vertex
    return np.concatenate(nodes) if nodes else np.zeros((0, 2))


def graph_size(region: Polygon, *, clearance_m: float) -> tuple[int, int]:
    """(reflex corners, boundary vertices) of the shrunk water `Water(region, clearance_m)` would route in,
    without building it: two buffers and a pass over their rings (milliseconds). The service's geometry budget:
    the navigation mesh's set-up grows with the boundary, its fields with the corners."""
    region = orient(region, sign=1.0)
    hull = region.convex_hull.area
    if not region.interiors and (hull - region.area) <= CONVEX_TOL * hull:
        return 0, 0
    nav = region.buffer(-clearance_m, quad_segs=ARC_SEGMENTS) if clearance_m > 0 else region
    if nav.is_empty:
        return 0, 0
    gw = region.buffer(-(clearance_m + PATH_MARGIN_M), quad_segs=ARC_SEGMENTS) if clearance_m > 0 else nav
    if gw.is_empty:
        gw = nav
    return len(_reflex_vertices(gw)), int(shapely.get_num_coordinates(nav))


class Water:
    """The water of a scenario (shapely polygon, may have holes) and the part of it at least `clearance_m`
    from land (the shrunk water, where boats are kept and paths run)."""

    def __init__(self, region: Polygon, *, clearance_m: float) -> None:
        self.region = orient(region, sign=1.0)
        self.clearance_m = float(clearance_m)
        rings = [self.region.exterior, *self.region.interiors]
        segs = [np.stack([c[:-1], c[1:]], axis=1) for c in (np.asarray(r.coords)[:, :2] for r in rings)]
        self.segments: FloatArray = np.concatenate(segs)  # (S, 2, 2) coast and island edges
        hull = self.region.convex_hull.area
        self.convex = not self.region.interiors and (hull - self.region.area) <= CONVEX_TOL * hull
        nav = self.region.buffer(-self.clearance_m, quad_segs=ARC_SEGMENTS) if self.clearance_m > 0 else self.region
        self.nav = nav  # the shrunk water (Polygon or MultiPolygon; may be empty for a tiny area)
        self._nav_test = nav.buffer(VISIBILITY_TOL_M, quad_segs=1) if not nav.is_empty else nav
        shapely.prepare(self._nav_test)
        shapely.prepare(self.region)
        self._mesh: NavMesh | None = None
        self._meshed = self.convex or nav.is_empty  # convex water routes straight: no mesh ever
        self._bend = np.zeros((0, 2))
        # the fields of goals asked for FIELD_AFTER times: goal -> slot of the store (least recently used first)
        self._fields: dict[tuple[float, float], int] = {}
        self._asked: dict[tuple[float, float], int] = {}
        self._store: FieldStore | None = None
        self._gen: list[int] = []  # per slot: how many goals it has held (a tail learned for an old one is dropped)
        self._ref_fields: dict[tuple[float, float], _Field] = {}
        self._ref_asked: dict[tuple[float, float], int] = {}

    @property
    def mesh(self) -> NavMesh | None:
        """The triangulated shrunk water, built at the first route (the views and docks never need it);
        None in convex water."""
        if not self._meshed:
            self._mesh = NavMesh(self.nav)
            self._bend = self._pushed_corners(PATH_MARGIN_M if self.clearance_m > 0 else 0.0)
            self._meshed = True
        return self._mesh

    @property
    def nodes(self) -> FloatArray:
        """(M, 2) the bends of every possible path: the reflex corners of the shrunk water, pushed."""
        mesh = self.mesh
        return np.zeros((0, 2)) if mesh is None else self._bend[mesh.reflex]

    def _pushed_corners(self, margin: float) -> FloatArray:
        """(nv, 2) the mesh vertices, the reflex ones moved `margin` away from land along their bisector (less
        where the water is too narrow for the full margin)."""
        mesh = self._mesh
        assert mesh is not None
        out = mesh.V.copy()
        idx = np.flatnonzero(mesh.reflex)
        if margin <= 0 or not len(idx):
            return out
        for frac in (1.0, 0.5, 0.25):
            q = mesh.V[idx] + frac * margin * mesh.bisector[idx]
            ok = mesh.locate(q)[0] >= 0  # in the shrunk water: at least the clearance from land
            out[idx[ok]] = q[ok]
            idx = idx[~ok]
            if not len(idx):
                break
        return out

    # ------------------------------------------------------------------------------------- the mesh

    def _visible(self, a: FloatArray, b: FloatArray) -> BoolArray:
        """(K,) whether each segment a[k] -> b[k] (K, 2) lies in the shrunk water."""
        if len(a) == 0:
            return np.zeros(0, dtype=bool)
        lines = shapely.linestrings(np.stack([a, b], axis=1))
        return np.asarray(shapely.covers(self._nav_test, lines), dtype=bool)

    def in_nav(self, p: FloatArray) -> BoolArray:
        """(N,) whether each point (N, 2) is in the shrunk water."""
        return np.asarray(shapely.intersects_xy(self._nav_test, p[:, 0], p[:, 1]), dtype=bool)

    def _into_nav(self, p: FloatArray) -> FloatArray:
        """(N, 2): p where it is in the shrunk water, else its nearest point there."""
        out = p.copy()
        bad = ~self.in_nav(p)
        if bad.any() and not self.nav.is_empty:
            lines = shapely.shortest_line(shapely.points(p[bad]), self.nav)
            out[bad] = shapely.get_coordinates(lines).reshape(-1, 2, 2)[:, 1]
        return out

    def _field_reference(self, tg: int, g: FloatArray) -> _Field | None:
        """The distance field of goal g (located, nudged), once it has been asked for FIELD_AFTER times."""
        key = (float(g[0]), float(g[1]))
        hit = self._ref_fields.get(key)
        if hit is not None:
            self._ref_fields[key] = self._ref_fields.pop(key)  # most recently used last
            return hit
        n = self._ref_asked.get(key, 0) + 1
        if len(self._ref_asked) > 4 * CACHE_GOALS:
            self._ref_asked.clear()
        self._ref_asked[key] = n
        if n < FIELD_AFTER:
            return None
        mesh = self.mesh
        assert mesh is not None
        gstar, gpred = mesh.field(tg, g)
        f = _Field(gstar, gpred, np.full(len(mesh.T), -1, dtype=np.int64), np.zeros((len(mesh.T), 2)))
        if len(self._ref_fields) >= CACHE_GOALS:
            self._ref_fields.pop(next(iter(self._ref_fields)))
        self._ref_fields[key] = f
        return f

    def _locate(self, p: FloatArray) -> tuple[FloatArray, npt.NDArray[np.int64], FloatArray]:
        """p moved into the shrunk water where outside it, its triangle and the nudged point."""
        mesh = self.mesh
        assert mesh is not None
        t, q = mesh.locate(p)
        out = p
        bad = t < 0
        if bad.any():
            out = p.copy()
            out[bad] = self._into_nav(p[bad])
            t[bad], q[bad] = mesh.locate(out[bad])
        return out, t, q

    # ------------------------------------------------------------------------------------- queries

    def _slot(self, tg: int, g: FloatArray, before_evict: Callable[[int], None]) -> int:
        """The field slot of goal g (located, nudged) once it has been asked for FIELD_AFTER times, else -1.
        `before_evict(slot)` runs before the least recently used goal's slot is given to this one."""
        key = (float(g[0]), float(g[1]))
        hit = self._fields.get(key)
        if hit is not None:
            self._fields[key] = self._fields.pop(key)  # most recently used last
            return hit
        n = self._asked.get(key, 0) + 1
        if len(self._asked) > 4 * CACHE_GOALS:
            self._asked.clear()
        self._asked[key] = n
        if n < FIELD_AFTER:
            return -1
        mesh = self.mesh
        assert mesh is not None
        gstar, gpred = mesh.field(tg, g)
        store = self._store
        if store is None:
            store = self._store = FieldStore(len(mesh.V), len(mesh.T), CACHE_GOALS)
        if len(self._fields) >= CACHE_GOALS:
            f = self._fields.pop(next(iter(self._fields)))
            before_evict(f)
        else:
            f = len(self._fields)  # slots are only ever handed from one goal to the next: 0 .. len - 1 are taken
            while f >= store.slots:
                store.grow()
                self._gen.extend([0] * (store.slots - len(self._gen)))
        store.reset(f, gstar, gpred)
        self._gen[f] += 1
        self._fields[key] = f
        return f

    def route(self, p: FloatArray, goal: FloatArray, *, with_paths: bool = False) -> Route:
        """Shortest routes from p (N, 2) to goal (N, 2) inside the shrunk water.

        A start outside the shrunk water (a boat in the clearance band, e.g. berthed) routes from its
        nearest point there; a goal outside it likewise. Unreachable goals (another piece of water) get the
        straight line (`reachable` False): the keep-in barrier still keeps the boat off the land.

        The boats whose goal has a field go through one kernel call (navigation._fleet_fields: cached first
        corners, searches, kept tails); the rest (goals without a field, tails not kept) as `_route_reference`
        does, which gives the same routes (tests/engine/test_navigation.py checks it on random queries).
        """
        p = np.ascontiguousarray(p, dtype=float)
        goal = np.ascontiguousarray(goal, dtype=float)
        n = len(p)
        next_xy = goal.copy()
        anchor = goal.copy()
        offset = np.zeros(n)
        direct = np.ones(n, dtype=bool)
        reachable = np.ones(n, dtype=bool)
        mesh = self.mesh
        if mesh is None or not n:
            length = np.hypot(*(p - anchor).T) + offset
            pairs = np.stack([p, goal], axis=1)
            return Route(next_xy, anchor, offset, length, direct, tuple(pairs) if with_paths else (), reachable)
        ps, gs = p, goal
        tp, pn, tg, gn, direct = mesh.locate_pairs(p, goal)
        if (tp < 0).any() or (tg < 0).any():  # some start or goal outside the shrunk water (on its edge)
            ps, tp, pn = self._locate(p)
            gs, tg, gn = self._locate(goal)
            direct = mesh.segments_free(tp, pn, tg, gn)
            lost = ~direct & ((tp < 0) | (tg < 0))  # not on the mesh (numerically at its edge): shapely decides
            if lost.any():
                direct[lost] = self._visible(ps[lost], gs[lost])
        todo = np.flatnonzero(~direct & (tp >= 0) & (tg >= 0))
        if not len(todo):  # every goal in sight (or lost): straight lines, nothing to search
            length = np.hypot(*(p - anchor).T) + offset
            pairs = np.stack([p, goal], axis=1)
            return Route(next_xy, anchor, offset, length, direct, tuple(pairs) if with_paths else (), reachable)
        slot = np.full(n, -1, dtype=np.int64)
        first = np.full(n, -1, dtype=np.int64)
        at = np.full(n, -1, dtype=np.int64)
        cnt = np.zeros(n, dtype=np.int64)
        row_gen = np.zeros(n, dtype=np.int64)
        chain_rows: list[npt.NDArray[np.intp]] = []
        chain_verts: list[npt.NDArray[np.int64]] = []
        chain_off: list[npt.NDArray[np.int64]] = []
        pending: list[npt.NDArray[np.intp]] = []
        pending_slots: set[int] = set()

        def run_pending(victim: int = -1) -> None:
            # The rows of the fields asked so far, through the kernel, and all they need of their fields (the
            # kept tails' lengths, the chains): before a slot of theirs is handed to another goal (only with
            # more than CACHE_GOALS goals in one query), and at the end.
            if (victim >= 0 and victim not in pending_slots) or not pending:
                return
            store = self._store
            assert store is not None
            rows = np.concatenate(pending) if len(pending) > 1 else pending[0]
            rows.sort()
            pending.clear()
            pending_slots.clear()
            walks = mesh.fleet_first_corners(rows, slot, tp, pn, tg, gn, store, REUSE_TOL, first, at, cnt,
                                             (ps, gs, goal, anchor, next_xy, offset, direct, reachable),
                                             LOOKAHEAD_M)
            row_gen[rows] = [self._gen[k] for k in slot[rows].tolist()]
            if not walks:
                return
            walk = rows[(first[rows] >= 0) & (at[rows] < 0)]  # the rest of the way along the field's chain
            for k in np.unique(slot[walk]).tolist():
                wr = walk[slot[walk] == k]
                verts, off = field_chains(store.pred[k], first[wr])
                chain_rows.append(wr)
                chain_verts.append(verts)
                chain_off.append(off)

        no_field: list[npt.NDArray[np.intp]] = []
        if len(todo):
            groups: dict[tuple[float, float], list[int]] = {}
            for r, key in zip(todo.tolist(), gn[todo].tolist(), strict=True):
                groups.setdefault((key[0], key[1]), []).append(r)
            for key in sorted(groups):  # the goals in np.unique's order, each goal's rows in order
                ix = np.array(groups[key], dtype=np.intp)
                f = self._slot(int(tg[ix[0]]), gn[ix[0]], run_pending)
                if f < 0:
                    no_field.append(ix)
                    continue
                slot[ix] = f
                pending.append(ix)
                pending_slots.add(f)
            run_pending()
        store = self._store
        out_of_room = np.flatnonzero(first == -2)  # (only rows with a field: the others keep -1)
        search = np.concatenate([*no_field, out_of_room]).astype(np.intp) if no_field or len(out_of_room) else ()
        if len(search):  # point to point (no field yet, or out of search capacity with one)
            length, chains = mesh.shortest(tp[search], pn[search], tg[search], gn[search])
            found = np.array([np.isfinite(ln) and len(c) > 0 for ln, c in zip(length, chains, strict=True)])
            direct[search[~found]] = True
            reachable[search[~found]] = ~np.isinf(length[~found])
            if found.any():
                cs = [c for c, f in zip(chains, found, strict=True) if f]
                chain_rows.append(search[found])
                chain_verts.append(np.concatenate(cs))
                chain_off.append(np.concatenate([[0], np.cumsum([len(c) for c in cs])]))
        at2 = np.full(n, -1, dtype=np.int64)
        cnt2 = np.zeros(n, dtype=np.int64)
        poly = np.zeros((0, 2))
        learned: list[tuple[int, int, int, int, int, float]] = []
        if chain_rows:
            rows = np.concatenate(chain_rows)
            c2 = np.concatenate([np.diff(o) for o in chain_off])
            poly, start, anchor[rows], offset[rows], next_xy[rows] = self._polylines(
                rows, np.concatenate(chain_verts), c2, ps, gs, goal)
            at2[rows], cnt2[rows] = start + 1, c2
            learned = [(int(slot[i]), int(row_gen[i]), int(first[i]), int(start[j] + 1), int(c2[j]), float(offset[i]))
                       for j, i in enumerate(rows.tolist()) if slot[i] >= 0 and first[i] >= 0]
            offset[rows] += np.hypot(*(gs[rows] - goal[rows]).T)
        paths: tuple[FloatArray, ...] = ()
        if with_paths:
            src = store.pool if store is not None else poly
            flat, off = assemble_paths(p, goal, at, cnt, src, at2, cnt2, poly)
            bounds = off.tolist()
            paths = tuple(flat[bounds[i]:bounds[i + 1]] for i in range(n))
        if learned:
            assert store is not None
            for f, gen, v, a0, k, rest in sorted(learned, key=lambda e: e[0]):  # (stable: a slot's rows in order)
                if self._gen[f] == gen:  # (the slot was not handed to another goal meanwhile)
                    store.put_tail(f, v, poly[a0:a0 + k], rest, TAILS_PER_FIELD)
        length = np.hypot(*(p - anchor).T) + offset
        return Route(next_xy, anchor, offset, length, direct, paths, reachable)

    def _route_reference(self, p: FloatArray, goal: FloatArray, *, with_paths: bool = False) -> Route:
        """`route` goal by goal in Python, with its own caches (the reference the fleet kernel is tested
        against: the same routes for the same sequence of queries)."""
        p = np.asarray(p, dtype=float)
        goal = np.asarray(goal, dtype=float)
        n = len(p)
        next_xy = goal.copy()
        anchor = goal.copy()
        offset = np.zeros(n)
        direct = np.ones(n, dtype=bool)
        reachable = np.ones(n, dtype=bool)
        bends: list[FloatArray | None] = [None] * n
        mesh = self.mesh
        if mesh is not None and n:
            ps, tp, pn = self._locate(p)
            gs, tg, gn = self._locate(goal)
            direct = mesh.segments_free(tp, pn, tg, gn)
            lost = ~direct & ((tp < 0) | (tg < 0))  # not on the mesh (numerically at its edge): shapely decides
            if lost.any():
                direct[lost] = self._visible(ps[lost], gs[lost])
            todo = np.flatnonzero(~direct & (tp >= 0) & (tg >= 0))
            _, which = np.unique(gn[todo], axis=0, return_inverse=True)  # the rows of each goal together
            which = which.ravel()
            chain_rows: list[npt.NDArray[np.intp]] = []
            chain_verts: list[npt.NDArray[np.int64]] = []
            chain_off: list[npt.NDArray[np.int64]] = []
            learn: list[tuple[_Field, npt.NDArray[np.intp], npt.NDArray[np.int64]]] = []
            for k in range(int(which.max()) + 1 if len(todo) else 0):
                ix = todo[which == k]
                field = self._field_reference(int(tg[ix[0]]), gn[ix[0]])
                if field is not None:
                    first = mesh.first_corners(tp[ix], pn[ix], int(tg[ix[0]]), gn[ix[0]], (field.dist, field.pred),
                                               (field.cache_v, field.cache_p), REUSE_TOL)
                    ok = first >= 0
                    rows_f, vs = ix[ok], first[ok]
                    if len(rows_f):
                        # A first corner seen before: its checked tail (bends, length to the goal) is kept in
                        # the field; only the boat's own first leg is walked.
                        tails = [field.tails.get(int(v)) for v in vs]
                        hit = np.array([tl is not None for tl in tails])
                        if hit.any():
                            hr = rows_f[hit]
                            b0 = np.array([tl[0][0] for tl in tails if tl is not None])
                            t0, q0 = mesh.locate(b0)
                            free = mesh.segments_free(tp[hr], pn[hr], t0, q0)
                            for i, tl, f in zip(hr, [tl for tl in tails if tl is not None], free, strict=True):
                                if not f:
                                    continue
                                pts, rest = tl
                                anchor[i] = next_xy[i] = pts[0]
                                offset[i] = rest + np.hypot(*(gs[i] - goal[i]))
                                if np.hypot(*(ps[i] - pts[0])) < LOOKAHEAD_M:
                                    next_xy[i] = pts[1] if len(pts) > 1 else goal[i]
                                bends[i] = pts
                            hit[np.flatnonzero(hit)[~free]] = False
                        if (~hit).any():
                            verts, off = field_chains(field.pred, vs[~hit])
                            chain_rows.append(rows_f[~hit])
                            chain_verts.append(verts)
                            chain_off.append(off)
                            learn.append((field, rows_f[~hit], vs[~hit]))
                    direct[ix[first == -1]] = True
                    reachable[ix[first == -1]] = False
                    direct[ix[first == -3]] = True
                    ix = ix[first == -2]  # out of search capacity: the point-to-point search below retries
                    if not len(ix):
                        continue
                length, chains = mesh.shortest(tp[ix], pn[ix], tg[ix], gn[ix])
                found = np.array([np.isfinite(ln) and len(c) > 0 for ln, c in zip(length, chains, strict=True)])
                direct[ix[~found]] = True
                reachable[ix[~found]] = ~np.isinf(length[~found])
                if found.any():
                    cs = [c for c, f in zip(chains, found, strict=True) if f]
                    chain_rows.append(ix[found])
                    chain_verts.append(np.concatenate(cs))
                    chain_off.append(np.concatenate([[0], np.cumsum([len(c) for c in cs])]))
            if chain_rows:
                rows = np.concatenate(chain_rows)
                cnt = np.concatenate([np.diff(o) for o in chain_off])
                poly, start, anchor[rows], offset[rows], next_xy[rows] = self._polylines(
                    rows, np.concatenate(chain_verts), cnt, ps, gs, goal)
                place = {int(i): j for j, i in enumerate(rows)}
                for field, lr, lv in learn:
                    for i, v in zip(lr, lv, strict=True):
                        j = place[int(i)]
                        if len(field.tails) >= TAILS_PER_FIELD:
                            field.tails.clear()
                        field.tails[int(v)] = (poly[start[j] + 1:start[j] + 1 + cnt[j]].copy(), float(offset[i]))
                offset[rows] += np.hypot(*(gs[rows] - goal[rows]).T)
                for j, i in enumerate(rows):
                    bends[i] = poly[start[j] + 1:start[j] + 1 + cnt[j]]
        length = np.hypot(*(p - anchor).T) + offset
        paths: tuple[FloatArray, ...] = ()
        if with_paths:
            pairs = np.stack([p, goal], axis=1)
            paths = tuple(pairs[i] if b is None else np.concatenate([pairs[i, :1], b, pairs[i, 1:]])
                          for i, b in enumerate(bends))
        return Route(next_xy, anchor, offset, length, direct, paths, reachable)

    def _polylines(self, rows: npt.NDArray[np.intp], verts: npt.NDArray[np.int64], cnt: npt.NDArray[np.int64],
                   ps: FloatArray, gs: FloatArray, goal: FloatArray
                   ) -> tuple[FloatArray, npt.NDArray[np.int64], FloatArray, FloatArray, FloatArray]:
        """The routes ps -> bends -> gs of `rows` (their corners `verts`, `cnt` per row, concatenated), all
        rows in one flat polyline: (points, each row's start index, anchor, offset to gs, next point).

        Bends are the pushed corners; a leg that a push moved onto land (it grazed a further corner in line
        with the pushed one) has its ends put back on the corners, which the exact path's legs join freely."""
        mesh = self.mesh
        assert mesh is not None
        n_rows = len(rows)
        start = np.cumsum(cnt + 2) - (cnt + 2)
        end = start + cnt + 1
        row_of = np.repeat(np.arange(n_rows), cnt)
        first_bend = np.cumsum(cnt) - cnt
        at = start[row_of] + 1 + np.arange(len(verts)) - first_bend[row_of]  # each bend's place in the polyline
        poly = np.empty((int(end[-1]) + 1, 2))
        poly[start] = ps[rows]
        poly[end] = gs[rows]
        poly[at] = self._bend[verts]
        leg = np.ones(len(poly) - 1, dtype=bool)
        leg[end[:-1]] = False  # no leg from one row's goal to the next row's start
        pushed = np.zeros(len(poly), dtype=bool)
        pushed[at] = self._bend[verts, 0] != mesh.V[verts, 0]
        src = np.full(len(poly), -1, dtype=np.int64)
        src[at] = verts
        for _ in range(3):
            if not pushed.any():
                break
            t, q = mesh.locate(poly)
            j = np.flatnonzero(leg)
            bad = j[~mesh.segments_free(t[j], q[j], t[j + 1], q[j + 1])]
            ends = np.concatenate([bad, bad + 1])
            ends = ends[pushed[ends]]
            if not len(ends):
                break
            poly[ends] = mesh.V[src[ends]]
            pushed[ends] = False
        lens = np.append(np.hypot(*np.diff(poly, axis=0).T), 0.0)
        # each row's legs summed on their own (a running sum over all rows would round each row's length by
        # where it sits in the batch): the sums over [start + 1, end), every other segment of reduceat
        cuts = np.column_stack([start + 1, end]).ravel()
        offset = np.add.reduceat(lens, cuts)[0::2]
        first = poly[start + 1]
        nxt = first.copy()
        near = np.hypot(*(ps[rows] - first).T) < LOOKAHEAD_M
        if near.any():  # steer for the corner after the nearby one (or the goal)
            later = np.where((cnt > 1)[:, None], poly[np.minimum(start + 2, len(poly) - 1)], goal[rows])
            nxt[near] = later[near]
        return poly, start, first, offset, nxt

    def geodesic_distance(self, p: FloatArray, goal: FloatArray) -> FloatArray:
        """(N,) length of the shortest route from p (N, 2) to goal (N, 2) in the shrunk water."""
        return self.route(p, goal).length_m

    # ------------------------------------------------------------------------------------- land

    def land_distance(self, p: FloatArray) -> FloatArray:
        """(N,) signed distance from p (N, 2) to land: positive in the water, negative on land."""
        d = self.nearest_land(p, k=1)[1][:, 0]
        inside = np.asarray(shapely.intersects_xy(self.region, p[:, 0], p[:, 1]), dtype=bool)
        return np.where(inside, d, -d)

    def line_distances(self, p: FloatArray) -> FloatArray:
        """(N, S) distance from p (N, 2) to each coast/island segment's supporting line.

        A cheap lower bound of the distance to the segment itself (one (N, S) product), used to skip
        `nearest_land` for boats nowhere near land.
        """
        a, b = self.segments[:, 0], self.segments[:, 1]
        ab = b - a
        length = np.maximum(np.hypot(ab[:, 0], ab[:, 1]), 1e-300)
        cross = (p[:, 0:1] - a[None, :, 0]) * ab[None, :, 1] - (p[:, 1:2] - a[None, :, 1]) * ab[None, :, 0]
        return np.abs(cross) / length[None, :]

    def nearest_land(self, p: FloatArray, *, k: int) -> tuple[FloatArray, FloatArray, IntArray]:
        """The k nearest coast/island segments of each point p (N, 2), nearest first.

        Returns the closest points (N, k, 2), their distances (N, k) and the segment indices (N, k); rows
        pad with +inf distances when there are fewer than k segments.
        """
        a, b = self.segments[:, 0], self.segments[:, 1]  # (S, 2)
        ab = b - a
        ll = np.maximum(np.einsum("sd,sd->s", ab, ab), 1e-300)
        t = np.clip(np.einsum("nsd,sd->ns", p[:, None, :] - a[None], ab) / ll, 0.0, 1.0)  # (N, S)
        c = a[None] + t[..., None] * ab[None]  # (N, S, 2)
        d = np.hypot(*(p[:, None, :] - c).transpose(2, 0, 1))  # (N, S)
        kk = min(k, d.shape[1])
        if d.shape[1] > kk:
            part = np.argpartition(d, kk - 1, axis=1)[:, :kk]
            idx = np.take_along_axis(part, np.argsort(np.take_along_axis(d, part, axis=1), axis=1), axis=1)
        else:
            idx = np.argsort(d, axis=1)
        rows = np.arange(len(p))[:, None]
        cp, dist = c[rows, idx], d[rows, idx]
        if kk < k:
            pad = k - kk
            cp = np.concatenate([cp, np.zeros((len(p), pad, 2))], axis=1)
            dist = np.concatenate([dist, np.full((len(p), pad), np.inf)], axis=1)
            idx = np.concatenate([idx, np.zeros((len(p), pad), dtype=np.intp)], axis=1)
        return cp, dist, idx

    def clearance_rings(self) -> list[FloatArray]:
        """The clearance line: the rings (K, 2) of the shrunk water's boundary, for the views."""
        polys = list(self.nav.geoms) if isinstance(self.nav, MultiPolygon) else [self.nav]
        out = []
        for poly in polys:
            if poly.is_empty:
                continue
            for ring in (poly.exterior, *poly.interiors):
                out.append(np.asarray(ring.coords)[:, :2])
        return out
