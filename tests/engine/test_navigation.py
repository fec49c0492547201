"""Navigation at chart scale: the triangulation search against the exact visibility graph, paths inside the
shrunk water, unreachable goals, the caches, determinism; the 5 000-vertex coast in the slow tier."""

import math

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Polygon

from rsv_engine.world.navigation import NavMesh
from rsv_engine.world.synthetic import coast_water, reference_lengths
from rsv_engine.world.water import PATH_MARGIN_M, REUSE_TOL, Water


def _star(rng, cx, cy, r_min, r_max, n):
    ang = (np.arange(n) + rng.uniform(-0.3, 0.3, n)) * (2 * math.pi / n)
    r = rng.uniform(r_min, r_max, n)
    return np.column_stack([cx + r * np.cos(ang), cy + r * np.sin(ang)])


def random_water(seed: int) -> tuple[Polygon, float]:
    """A star-shaped basin 60-100 m across with 2-6 star islands (a few hundred shrunk vertices at most)."""
    rng = np.random.default_rng(seed)
    size = rng.uniform(60.0, 100.0)
    outer = _star(rng, 0.0, 0.0, 0.6 * size, size, int(rng.integers(6, 14)))
    holes: list[np.ndarray] = []
    room = Polygon(outer).buffer(-12.0)
    for _ in range(int(rng.integers(2, 7))):
        if room.is_empty:
            break
        lo, hi = np.array(room.bounds[:2]), np.array(room.bounds[2:])
        for _ in range(100):
            c = rng.uniform(lo, hi)
            if shapely.contains_xy(room, c[0], c[1]):
                h = _star(rng, c[0], c[1], 2.0, rng.uniform(4.0, 12.0), int(rng.integers(3, 9)))
                holes.append(h)
                room = room.difference(Polygon(h).buffer(8.0))
                break
    return Polygon(outer, [h.tolist() for h in holes]), float(rng.choice([1.0, 2.0]))


def _points(rng, area, k):
    lo, hi = np.array(area.bounds[:2]), np.array(area.bounds[2:])
    out = np.zeros((0, 2))
    while len(out) < k:
        q = rng.uniform(lo, hi, (4 * k, 2))
        out = np.vstack([out, q[shapely.contains_xy(area, q[:, 0], q[:, 1])]])
    return out[:k]


@pytest.mark.parametrize("seed", range(12))
def test_mesh_paths_are_the_exact_shortest_and_routes_stay_within_the_margins_bound(seed):
    region, clearance = random_water(seed)
    w = Water(region, clearance_m=clearance)
    assert not w.convex and w.mesh is not None
    rng = np.random.default_rng(100 + seed)
    inner = w.nav.buffer(-0.5)
    p, g = _points(rng, inner, 16), _points(rng, inner, 16)
    exact = reference_lengths(w.nav, p, g)
    # The search on the mesh alone: the same lengths as the O(n^3) visibility graph (both exact).
    tp, pn = w.mesh.locate(p)
    tg, gn = w.mesh.locate(g)
    seen = w.mesh.segments_free(tp, pn, tg, gn)
    mesh_len, chains = w.mesh.shortest(tp, pn, tg, gn)
    mesh_len = np.where(seen, np.hypot(*(p - g).T), mesh_len)
    assert np.array_equal(np.isfinite(mesh_len), np.isfinite(exact))
    fin = np.isfinite(exact)
    assert np.allclose(mesh_len[fin], exact[fin], rtol=1e-6, atol=1e-6)
    # Routes bend PATH_MARGIN_M off each corner: longer by at most 2 margins per bend, never shorter.
    r = w.route(p, g, with_paths=True)
    bends = np.array([len(q) - 2 for q in r.paths])
    assert (r.length_m[fin] >= exact[fin] - 1e-6).all()
    assert (r.length_m[fin] <= exact[fin] + 2 * PATH_MARGIN_M * bends[fin] + 1e-6).all()
    for q, ln in zip(r.paths, r.length_m, strict=True):
        assert np.hypot(*np.diff(q, axis=0).T).sum() == pytest.approx(ln, rel=1e-9)


@pytest.mark.parametrize("seed", range(6))
def test_every_leg_of_every_path_stays_in_the_shrunk_water(seed):
    region, clearance = random_water(seed)
    w = Water(region, clearance_m=clearance)
    rng = np.random.default_rng(200 + seed)
    p, g = _points(rng, w.nav, 30), _points(rng, w.nav, 30)
    r = w.route(p, g, with_paths=True)
    test = w.nav.buffer(1e-6)
    legs = [LineString(q[k:k + 2]) for q in r.paths for k in range(len(q) - 1)]
    inside = shapely.covers(test, legs)
    assert inside.all(), [leg.wkt for leg, ok in zip(legs, inside, strict=True) if not ok][:3]
    # the bends sit at least the clearance from land (the margin where the water is wide enough)
    bends = np.vstack([q[1:-1] for q in r.paths if len(q) > 2])
    assert (w.land_distance(bends) >= clearance - 1e-9).all()


def test_the_distance_field_and_the_cache_give_the_point_to_point_answer():
    region, clearance = random_water(3)
    rng = np.random.default_rng(7)
    fresh = Water(region, clearance_m=clearance)
    p = _points(rng, fresh.nav.buffer(-0.5), 40)
    goal = np.repeat(_points(rng, fresh.nav.buffer(-0.5), 1), 40, axis=0)
    first = fresh.route(p, goal)  # point to point (the goal's first time)
    cached = Water(region, clearance_m=clearance)
    cached.route(p, goal)
    again = cached.route(p, goal)  # the goal's field, then the per-triangle cache
    assert cached._fields and np.allclose(again.length_m, first.length_m, rtol=1e-9)
    # Boats that moved a few cm: a reused corner keeps the route within REUSE_TOL of the shortest.
    for step in range(1, 6):
        q = p + 0.03 * step
        keep = cached.in_nav(q)
        got = cached.route(q[keep], goal[keep]).length_m
        best = Water(region, clearance_m=clearance).route(q[keep], goal[keep]).length_m
        assert (got >= best - 1e-9).all() and (got <= best * (1 + REUSE_TOL) + 1e-9).all()


def test_a_goal_in_another_piece_of_water_is_reported_unreachable():
    # Two basins joined by a 3 m channel: with a 2 m clearance the shrunk water is two pieces.
    a = Polygon([(0, 0), (40, 0), (40, 40), (0, 40)])
    b = Polygon([(60, 0), (100, 0), (100, 40), (60, 40)])
    channel = Polygon([(39, 18.5), (61, 18.5), (61, 21.5), (39, 21.5)])
    island = Polygon([(80, 10), (90, 10), (90, 30), (80, 30)])
    region = shapely.union_all([a, b, channel]).difference(island)
    w = Water(region, clearance_m=2.0)
    assert w.nav.geom_type == "MultiPolygon"
    p = np.array([[10.0, 20.0], [70.0, 20.0]])
    g = np.array([[95.0, 20.0], [95.0, 20.0]])
    r = w.route(p, g, with_paths=True)
    assert r.reachable.tolist() == [False, True]
    assert r.direct[0] and r.length_m[0] == pytest.approx(85.0) and np.array_equal(r.next_xy[0], g[0])
    assert not r.direct[1] and r.length_m[1] > 25.0  # round the island
    again = w.route(p, g)  # the goal's field says the same
    assert again.reachable.tolist() == [False, True] and again.length_m[1] == pytest.approx(r.length_m[1])


def test_routes_are_deterministic():
    region, clearance = random_water(5)
    rng = np.random.default_rng(9)
    w1, w2 = Water(region, clearance_m=clearance), Water(region, clearance_m=clearance)
    p, g = _points(rng, w1.nav, 25), _points(rng, w1.nav, 25)
    r1, r2 = w1.route(p, g, with_paths=True), w2.route(p, g, with_paths=True)
    assert np.array_equal(w1.mesh.T, w2.mesh.T) and np.array_equal(w1.nodes, w2.nodes)
    for a, b in zip([r1.next_xy, r1.anchor, r1.offset_m, r1.length_m, r1.direct],
                    [r2.next_xy, r2.anchor, r2.offset_m, r2.length_m, r2.direct], strict=True):
        assert np.array_equal(a, b)
    assert all(np.array_equal(a, b) for a, b in zip(r1.paths, r2.paths, strict=True))


def test_the_mesh_covers_the_shrunk_water_exactly():
    region, clearance = random_water(1)
    nav = region.buffer(-clearance, quad_segs=4)
    m = NavMesh(nav)
    t = m.V[m.T]
    u, v = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    area = 0.5 * (u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0])
    assert (area > 0).all() and area.sum() == pytest.approx(nav.area, rel=1e-12)
    rings = [r for poly in getattr(nav, "geoms", [nav]) for r in (poly.exterior, *poly.interiors)]
    assert (m.NB < 0).sum() == sum(len(r.coords) - 1 for r in rings)  # every ring edge, once


@pytest.mark.slow
def test_a_charted_coast_of_5000_vertices_and_200_islands():
    region = coast_water(0)
    assert len(region.interiors) == 200 and 4800 <= shapely.get_num_coordinates(region) <= 5400
    w = Water(region, clearance_m=2.0)
    rng = np.random.default_rng(0)
    p = _points(rng, w.nav, 50)
    dock = np.repeat(_points(rng, w.nav, 1), 50, axis=0)
    r = w.route(p, dock, with_paths=True)
    assert r.reachable.all() and (r.length_m >= np.hypot(*(p - dock).T) - 1e-9).all()
    test = w.nav.buffer(1e-6)
    legs = [LineString(q[k:k + 2]) for q in r.paths for k in range(len(q) - 1)]
    assert shapely.covers(test, legs).all()
    again = w.route(p, dock, with_paths=True)  # the dock's distance field
    assert np.allclose(again.length_m, r.length_m, rtol=1e-9)


def _same_routes(a, b) -> None:
    for name in ("next_xy", "anchor", "offset_m", "length_m", "direct", "reachable"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert len(a.paths) == len(b.paths) and all(np.array_equal(x, y) for x, y in zip(a.paths, b.paths, strict=True))


def _query_sequence(w_fast, w_ref, seed, n=30, queries=14):
    """The same queries to the fleet kernel (`route`) and to the goal-by-goal reference: boats drifting,
    goals drawn from a few docks (their fields, cached corners and kept tails) or fresh each time."""
    rng = np.random.default_rng(seed)
    p = _points(rng, w_fast.nav, n)
    docks = _points(rng, w_fast.nav, 5)
    for it in range(queries):
        goal = _points(rng, w_fast.nav, n) if it % 4 == 0 else docks[rng.integers(0, 5, n)]
        q = p + rng.normal(0.0, 0.04 * it, p.shape)  # some drift into the clearance band: routed from its edge
        _same_routes(w_fast.route(q, goal, with_paths=True), w_ref._route_reference(q, goal, with_paths=True))


@pytest.mark.parametrize("seed", range(8))
def test_the_fleet_kernel_gives_the_routes_of_the_goal_by_goal_reference(seed):
    region, clearance = random_water(seed)
    _query_sequence(Water(region, clearance_m=clearance), Water(region, clearance_m=clearance), 300 + seed)


def test_the_fleet_kernel_matches_the_reference_when_fields_tails_and_the_pool_overflow(monkeypatch):
    # Two fields kept for five docks (slots handed over within one query), three tails per field, a pool of
    # four bends (compacted and grown): the caches' bookkeeping, not only their hits.
    from rsv_engine.world import navigation, water

    monkeypatch.setattr(water, "CACHE_GOALS", 2)
    monkeypatch.setattr(water, "TAILS_PER_FIELD", 3)
    monkeypatch.setattr(navigation.FieldStore, "POOL_POINTS", 4)
    for seed in (1, 4):
        region, clearance = random_water(seed)
        _query_sequence(Water(region, clearance_m=clearance), Water(region, clearance_m=clearance), 400 + seed,
                        queries=20)


@pytest.mark.slow
def test_the_fleet_kernel_gives_the_reference_routes_on_the_charted_coast():
    region = coast_water(0)
    _query_sequence(Water(region, clearance_m=2.0), Water(region, clearance_m=2.0), 500, n=50, queries=8)
