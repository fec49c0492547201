"""Seeded synthetic coasts for benchmarks and tests: a ragged coastline with many islands, at chart scale.

`coast_water(seed)` gives a polygon of about 5 000 vertices (a 2 x 2 km bay whose coastline carries a few
thousand vertices of fractal-like noise, and 200 islands of 8-24 vertices each, 6-60 m across, never closer
to each other or to the coast than `min_gap_m`): the size of a harbour taken from a chart or OpenStreetMap.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from shapely.geometry import Polygon

__all__ = ["coast_water"]


def _star(rng: np.random.Generator, cx: float, cy: float, r_min: float, r_max: float, n: int) -> np.ndarray:
    ang = (np.arange(n) + rng.uniform(-0.35, 0.35, n)) * (2 * math.pi / n)
    r = rng.uniform(r_min, r_max, n)
    return np.column_stack([cx + r * np.cos(ang), cy + r * np.sin(ang)])


def coast_water(seed: int = 0, *, n_islands: int = 200, n_vertices: int = 5000, size_m: float = 2000.0,
                min_gap_m: float = 12.0) -> Polygon:
    """A bay of `size_m` across with `n_islands` islands and about `n_vertices` vertices in all (seeded)."""
    rng = np.random.default_rng(seed)
    isl_n = rng.integers(8, 25, n_islands)
    n_coast = max(n_vertices - int(isl_n.sum()), 64)
    # The coastline: a radius around the centre with a few long bays and headlands and short-range noise.
    t = np.arange(n_coast) * (2 * math.pi / n_coast)
    r = np.ones(n_coast)
    for k in (3, 5, 8, 13, 21, 34):
        r += rng.uniform(0.02, 0.12) / math.sqrt(k) * np.sin(k * t + rng.uniform(0, 2 * math.pi))
    r += 0.004 * np.cumsum(rng.normal(0.0, 1.0, n_coast)) / math.sqrt(n_coast)
    r += rng.uniform(-0.004, 0.004, n_coast)
    r *= 0.5 * size_m / r.max()
    exterior = np.column_stack([r * np.cos(t), r * np.sin(t)])
    outer = Polygon(exterior)
    if not outer.is_valid:
        outer = shapely.make_valid(outer).geoms[0]
    room = outer.buffer(-3 * min_gap_m)
    edge = room.boundary
    shapely.prepare(room)
    shapely.prepare(edge)
    lo, hi = np.array(room.bounds[:2]), np.array(room.bounds[2:])
    centres: list[tuple[float, float, float]] = []
    islands: list[np.ndarray] = []
    for n in isl_n:
        for _ in range(200):
            rad = float(rng.uniform(3.0, 30.0))
            c = rng.uniform(lo, hi)
            if not shapely.contains_xy(room, c[0], c[1]) or shapely.dwithin(edge, shapely.Point(c), rad + min_gap_m):
                continue
            if any(math.hypot(c[0] - x, c[1] - y) < rad + q + min_gap_m for x, y, q in centres):
                continue
            centres.append((float(c[0]), float(c[1]), rad))
            islands.append(_star(rng, float(c[0]), float(c[1]), 0.45 * rad, rad, int(n)))
            break
    return Polygon(exterior, [i.tolist() for i in islands])


def reference_lengths(nav: Polygon, p: np.ndarray, g: np.ndarray) -> np.ndarray:
    """(N,) exact shortest p -> g lengths inside `nav` by the pairwise visibility graph (O(n^3): small waters
    only), the reference the mesh search is checked against. inf where g is unreachable."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import shortest_path
    from shapely.geometry import MultiPolygon
    from shapely.geometry.polygon import orient

    test = nav.buffer(1e-6, quad_segs=1)
    shapely.prepare(test)
    polys = list(nav.geoms) if isinstance(nav, MultiPolygon) else [nav]
    nodes = []
    for poly in polys:
        poly = orient(poly, sign=1.0)
        for ring in (poly.exterior, *poly.interiors):
            c = np.asarray(ring.coords)[:-1, :2]
            a, b = c - np.roll(c, 1, axis=0), np.roll(c, -1, axis=0) - c
            nodes.append(c[a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0] < -1e-12])
    v = np.concatenate(nodes)
    m = len(v)

    def visible(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.asarray(shapely.covers(test, shapely.linestrings(np.stack([x, y], axis=1))), dtype=bool)

    i, j = np.triu_indices(m, k=1)
    free = visible(v[i], v[j])
    w = np.hypot(*(v[i[free]] - v[j[free]]).T)
    graph = csr_matrix((np.concatenate([w, w]), (np.concatenate([i[free], j[free]]),
                                                np.concatenate([j[free], i[free]]))), shape=(m, m))
    dist = shortest_path(graph, method="D", directed=False)
    out = np.empty(len(p))
    for k in range(len(p)):
        if visible(p[k:k + 1], g[k:k + 1])[0]:
            out[k] = math.hypot(*(p[k] - g[k]))
            continue
        sp = visible(np.broadcast_to(p[k], (m, 2)), v)
        sg = visible(np.broadcast_to(g[k], (m, 2)), v)
        a = np.where(sp, np.hypot(*(v - p[k]).T), np.inf)
        b = np.where(sg, np.hypot(*(v - g[k]).T), np.inf)
        out[k] = float(np.min(a[:, None] + dist + b[None, :])) if m else np.inf
    return out
