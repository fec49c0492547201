"""Navigable water: the region shrunk by the clearance, its visibility graph, shortest paths, geodesic distance.

Library choice: the visibility graph is built over shapely geometry (vectorised `covers` tests of candidate
segments against the shrunk water) and its all-pairs shortest paths come from `scipy.sparse.csgraph`
(Dijkstra), both dependencies we already keep. The all-pairs matrix turns every query into one numpy
min-plus product over the nodes visible from the boat and from its goal, which is what the 10 Hz guidance
needs for a whole fleet at once. extremitypathfinder was the alternative: its per-query visibility
computation runs in Python for one start/goal pair at a time, and it wants its own polygon conventions
(no touching rings), while a shrunk harbour can split into several pieces or merge an island with the coast.
networkx would add a dependency for what csgraph already does on the same graph.

The graph's nodes are the reflex vertices of the shrunk water (the only places a shortest path bends); it
is built once per geometry (construction or an edit of the region/clearance), never per step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import shapely
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.polygon import orient

__all__ = ["Route", "Water", "graph_size"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
BoolArray = npt.NDArray[np.bool_]

ARC_SEGMENTS = 4  # segments per quarter circle of the shrunk water's rounded corners (sagitta 2% of clearance)
VISIBILITY_TOL_M = 1e-6  # a segment along the shrunk water's edge counts as inside
CONVEX_TOL = 1e-9  # relative area difference to the convex hull under which the water counts as convex
# The graph's nodes and edges lie this much further from land than the clearance: a boat following a path
# then stays clear of its keep-in constraint (the arcs' chords cut 2 % of the radius), so it neither grinds
# along the barrier nor meets an energy-vs-land conflict at a corner.
PATH_MARGIN_M = 0.3
LOOKAHEAD_M = 1.5  # a boat this close to its next vertex steers for the one after (no slowing at vertices)


@dataclass(frozen=True)
class Route:
    """Shortest routes of N boats to their goals in the shrunk water.

    `next_xy` (N, 2) the point to steer for now (the goal itself when the straight segment stays in the
    shrunk water); `anchor` (N, 2) and `offset_m` (N,) give the geodesic length as
    |p - anchor| + offset_m (anchor = first vertex of the path, offset = the rest of it); `length_m` (N,);
    `direct` (N,) whether the straight segment is free; `paths` the vertex lists (start .. goal) per boat.
    """

    next_xy: FloatArray
    anchor: FloatArray
    offset_m: FloatArray
    length_m: FloatArray
    direct: BoolArray
    paths: tuple[FloatArray, ...]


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
    """(nodes, boundary vertices) of the visibility graph `Water(region, clearance_m)` would build, without
    building it: two buffers and a pass over their rings (milliseconds). Building costs about nodes^2 / 2
    segment tests, each against the shrunk water's boundary, so time ~ nodes^2 x boundary and memory ~ nodes^2."""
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
        margin = PATH_MARGIN_M if self.clearance_m > 0 else 0.0
        self._graph_water = self.region.buffer(-(self.clearance_m + margin), quad_segs=ARC_SEGMENTS) \
            if margin > 0 else nav
        if self._graph_water.is_empty:
            self._graph_water = nav
        shapely.prepare(self.region)
        self.nodes: FloatArray = np.zeros((0, 2))
        self.dist: FloatArray = np.zeros((0, 0))  # (M, M) geodesic distance between nodes
        self._pred: IntArray = np.zeros((0, 0), dtype=np.intp)
        if not self.convex and not nav.is_empty:
            self._build_graph()
        self._goal_cache: dict[tuple[float, float], tuple[FloatArray, IntArray]] = {}

    # ------------------------------------------------------------------------------------- the graph

    def _build_graph(self) -> None:
        v = _reflex_vertices(self._graph_water)
        self.nodes = v
        m = len(v)
        if m == 0:
            return
        i, j = np.triu_indices(m, k=1)
        free = self._visible(v[i], v[j])
        w = np.hypot(*(v[i[free]] - v[j[free]]).T)
        g = csr_matrix((np.concatenate([w, w]), (np.concatenate([i[free], j[free]]),
                                                np.concatenate([j[free], i[free]]))), shape=(m, m))
        self.dist, self._pred = shortest_path(g, method="D", directed=False, return_predecessors=True)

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

    def _to_goal(self, goal: FloatArray) -> tuple[FloatArray, IntArray]:
        """For one goal (2,) in the shrunk water: (M,) geodesic node -> goal distance and the last node."""
        key = (float(goal[0]), float(goal[1]))
        hit = self._goal_cache.get(key)
        if hit is not None:
            return hit
        m = len(self.nodes)
        vis = self._visible(self.nodes, np.broadcast_to(goal, (m, 2)))
        leg = np.where(vis, np.hypot(*(self.nodes - goal).T), np.inf)  # (M,) node -> goal straight
        tot = self.dist + leg[None, :]  # (M, M): via last node v
        last = np.argmin(tot, axis=1)
        out = (tot[np.arange(m), last], last)
        if len(self._goal_cache) > 256:
            self._goal_cache.clear()
        self._goal_cache[key] = out
        return out

    # ------------------------------------------------------------------------------------- queries

    def route(self, p: FloatArray, goal: FloatArray, *, with_paths: bool = False) -> Route:
        """Shortest routes from p (N, 2) to goal (N, 2) inside the shrunk water.

        A start outside the shrunk water (a boat in the clearance band, e.g. berthed) routes from its
        nearest point there; a goal outside it likewise. Unreachable goals (another piece of water) get the
        straight line: the keep-in barrier still keeps the boat off the land.
        """
        p = np.asarray(p, dtype=float)
        goal = np.asarray(goal, dtype=float)
        n = len(p)
        next_xy = goal.copy()
        anchor = goal.copy()
        offset = np.zeros(n)
        direct = np.ones(n, dtype=bool)
        if not self.convex and len(self.nodes) and n:
            ps, gs = self._into_nav(p), self._into_nav(goal)
            direct = self._visible(ps, gs)
            for i in np.flatnonzero(~direct):
                to_goal, _ = self._to_goal(gs[i])
                m = len(self.nodes)
                vis = self._visible(np.broadcast_to(ps[i], (m, 2)), self.nodes)
                cost = np.where(vis, np.hypot(*(self.nodes - ps[i]).T), np.inf) + to_goal
                u = int(np.argmin(cost))
                if not np.isfinite(cost[u]):
                    direct[i] = True  # unreachable in the shrunk water: straight line, the barrier guards
                    continue
                next_xy[i] = self.nodes[u]
                anchor[i] = self.nodes[u]
                offset[i] = to_goal[u] + np.hypot(*(gs[i] - goal[i]))
                if np.hypot(*(ps[i] - self.nodes[u])) < LOOKAHEAD_M:
                    path = self._path(ps[i], goal[i], False, self.nodes[u])
                    next_xy[i] = path[2]  # the vertex after the nearby one (or the goal)
        length = np.hypot(*(p - anchor).T) + offset
        paths: tuple[FloatArray, ...] = ()
        if with_paths:
            paths = tuple(self._path(p[i], goal[i], direct[i], anchor[i]) for i in range(n))
        return Route(next_xy, anchor, offset, length, direct, paths)

    def _path(self, p: FloatArray, goal: FloatArray, direct: bool, first: FloatArray) -> FloatArray:
        """(K, 2) vertices p, nodes..., goal of one route."""
        if direct:
            return np.stack([p, goal])
        u = int(np.flatnonzero((self.nodes == first).all(axis=1))[0])
        _, last = self._to_goal(self._into_nav(goal[None, :])[0])
        v = int(last[u])
        chain = [v]
        while chain[-1] != u and len(chain) <= len(self.nodes):
            chain.append(int(self._pred[u, chain[-1]]))
        return np.vstack([p, self.nodes[chain[::-1]], goal])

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
