"""Navigable water: shortest paths in the shrunk water, geodesic eps, keep-in / keep-apart CBFs, shared docks."""

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Polygon

from rsv_engine.control import barrier as B
from rsv_engine.control.modes import Mode
from rsv_engine.mission.presets import get_preset
from rsv_engine.mission.scenario import Scenario
from rsv_engine.sim.simulation import Simulation
from rsv_engine.world.water import Water

SQUARE = [(0.0, 0.0), (100.0, 0.0), (100.0, 100.0), (0.0, 100.0)]
ISLAND = [(40.0, 40.0), (60.0, 40.0), (60.0, 60.0), (40.0, 60.0)]
L_SHAPE = [(0.0, 0.0), (120.0, 0.0), (120.0, 40.0), (50.0, 40.0), (50.0, 100.0), (0.0, 100.0)]


def _min_land_distance(water: Water, path: np.ndarray) -> float:
    line = LineString(path)
    return float(min(line.distance(r) for r in [water.region.exterior, *water.region.interiors]))


def test_convex_water_routes_straight_and_geodesic_eps_is_the_papers():
    w = Water(Polygon(SQUARE), clearance_m=2.0)
    assert w.convex and len(w.nodes) == 0
    rng = np.random.default_rng(1)
    p, g = rng.uniform(2, 98, (50, 2)), rng.uniform(2, 98, (50, 2))
    r = w.route(p, g)
    assert r.direct.all() and np.array_equal(r.next_xy, g) and np.array_equal(r.anchor, g)
    assert np.array_equal(r.length_m, np.hypot(*(p - g).T))
    bar = B.EnergyBarrier(3000.0, 4200.0, 524.0, 0.2, 0.5)
    energy, radius = rng.uniform(3500, 4200, 50), np.full(50, 1.0)
    straight = bar.evaluate(p, energy, g, radius)
    geodesic = bar.evaluate(p, energy, r.anchor, radius, r.offset_m)
    for a, b in zip(straight, geodesic, strict=True):
        assert np.array_equal(a, b)  # bit for bit


def test_paper_run_keeps_the_straight_line_eps_and_the_single_constraint_step():
    sim = Simulation(get_preset("paper"))
    sim.run(until_s=1.0)
    assert sim.water.convex
    assert np.array_equal(sim._eps_anchor, sim._station) and not sim._eps_offset_m.any()
    assert np.array_equal(sim._goal, sim._target_now)
    assert sim._extra_constraints_near is False and sim.safety.qp_solves == 0


def test_path_around_an_island_stays_clear_of_land():
    w = Water(Polygon(SQUARE, [ISLAND]), clearance_m=2.0)
    r = w.route(np.array([[30.0, 50.0]]), np.array([[70.0, 50.0]]), with_paths=True)
    assert not r.direct[0]
    # Around the 20 m island shrunk by 2 m: longer than the 40 m straight line, at most the polyline through
    # the island's grown corners (2 * hypot(8, 12) + 24 = 52.8 m); the arcs are cut by their 2 % sagitta.
    assert 51.0 < r.length_m[0] < 2 * np.hypot(8, 12) + 24 + 1e-9
    path = r.paths[0]
    assert np.allclose(path[0], [30, 50]) and np.allclose(path[-1], [70, 50])
    assert np.hypot(*np.diff(path, axis=0).T).sum() == pytest.approx(r.length_m[0])
    # The legs between nodes keep PATH_MARGIN_M beyond the clearance; the first leg is tested against the
    # shrunk water itself, whose arcs are chords (2 % sagitta).
    assert _min_land_distance(w, path[1:-1]) >= 2.0 and _min_land_distance(w, path) >= 2.0 * (1 - 0.02)
    assert np.allclose(r.next_xy[0], path[1]) and np.allclose(r.anchor[0], path[1])


def test_path_between_the_arms_of_a_non_convex_basin():
    w = Water(Polygon(L_SHAPE), clearance_m=2.0)
    assert not w.convex
    p, g = np.array([[110.0, 20.0]]), np.array([[25.0, 90.0]])
    r = w.route(p, g, with_paths=True)
    assert not r.direct[0]
    assert _min_land_distance(w, r.paths[0]) >= 2.0
    # Round the inner corner c = (50, 40): at most the polyline p, (52, 38), (48, 38), (48, 42), g (clear
    # of the corner by 2.8 m), at least the legs through c less the two 2 m radii.
    c = np.array([50.0, 40.0])
    upper = np.hypot(*(p[0] - [52.0, 38.0])) + 8.0 + np.hypot(*(g[0] - [48.0, 42.0]))
    lower = np.hypot(*(p[0] - c)) + np.hypot(*(g[0] - c)) - 4.0
    assert lower < r.length_m[0] <= upper
    # The geodesic distance is continuous across the corner's line of sight.
    xs = np.linspace(30.0, 48.0, 50)
    d = w.geodesic_distance(np.column_stack([xs, np.full(50, 60.0)]), np.repeat([[110.0, 20.0]], 50, axis=0))
    assert np.abs(np.diff(d)).max() < 0.5


def test_land_distance_is_signed():
    w = Water(Polygon(SQUARE, [ISLAND]), clearance_m=2.0)
    d = w.land_distance(np.array([[10.0, 50.0], [50.0, 50.0], [-3.0, 50.0], [38.0, 50.0]]))
    assert np.allclose(d, [10.0, -10.0, -3.0, 2.0])


def test_keep_in_and_keep_apart_rows_and_the_infeasible_fallback():
    sf = B.SafetyFilter(2, land_alpha_per_s=2.0, collision_alpha_per_s=1.0, d_safe_m=2.0)
    seg = np.array([[[0.0, -50.0], [0.0, 50.0]]])  # the coast x = 0
    p = np.array([[3.0, 0.0], [30.0, 0.0]])
    dist = np.array([[3.0, np.inf, np.inf, np.inf], [30.0, np.inf, np.inf, np.inf]])
    idx = np.zeros((2, 4), dtype=np.intp)
    assert sf.plan(p, (dist, idx), np.full(2, 2.0), np.full(2, 1.5), np.full(2, 0.2), land_segments=seg)
    A, b = sf.rows(p, np.full(2, 2.0), np.zeros(2, dtype=bool))
    assert np.isfinite(b[0, 0]) and not np.isfinite(b[1]).any()  # only the boat near the coast
    q_c = np.array([[-3.0, 0.0], [1.0, 0.0]])  # boat 0 heads for the coast at 3 m/s
    no_energy = (np.zeros((2, 2)), np.full(2, np.inf))
    q, alerts = sf.solve(q_c.copy(), q_c, *no_energy, A, b)
    assert not alerts and np.array_equal(q[1], q_c[1])
    # -n . q <= alpha h with n = (1, 0), h = 3 - 2: the boat may close on the coast at 2 m/s at most.
    assert q[0, 0] == pytest.approx(-2.0, abs=1e-5)
    # Energy asks for 1 m/s toward the coast while the coast allows at most 2 m/s * (h = 0.1 m): infeasible.
    p2 = np.array([[2.1, 0.0], [30.0, 0.0]])
    sf.plan(p2, (dist - 0.9, idx), np.full(2, 2.0), np.full(2, 1.5), np.full(2, 0.2), land_segments=seg)
    A, b = sf.rows(p2, np.full(2, 2.0), np.zeros(2, dtype=bool))
    n_en, b_en = np.array([[1.0, 0.0], [0.0, 0.0]]), np.array([-1.0, np.inf])
    q0 = B.project_single_constraint(q_c, n_en, b_en)
    q, alerts = sf.solve(q0, q_c, n_en, b_en, A, b)
    assert [a.vehicle for a in alerts] == [0] and "energy" in alerts[0].kinds and "land" in alerts[0].kinds
    assert np.all(A[0] @ q[0] <= b[0] + 1e-6)  # the land row holds
    assert np.hypot(*q[0]) <= 0.2 + 1e-6  # the least-norm safe velocity: it (nearly) stops


def test_keep_apart_between_two_boats():
    sf = B.SafetyFilter(2, land_alpha_per_s=2.0, collision_alpha_per_s=1.0, d_safe_m=2.0)
    p = np.array([[0.0, 0.0], [4.0, 0.0]])
    far = (np.full((2, 4), np.inf), np.zeros((2, 4), dtype=np.intp))
    assert sf.plan(p, far, np.full(2, 2.0), np.full(2, 1.0), np.full(2, 0.1), land_segments=np.zeros((0, 2, 2)))
    A, b = sf.rows(p, np.full(2, 2.0), np.zeros(2, dtype=bool))
    q_c = np.array([[1.0, 0.0], [-1.0, 0.0]])  # head-on at 1 m/s each
    q, _ = sf.solve(q_c.copy(), q_c, np.zeros((2, 2)), np.full(2, np.inf), A, b)
    h = 4.0 - sf.d_safe
    closing = q[0, 0] - q[1, 0]
    assert closing <= 1.0 * h + 1e-6  # h' = -closing >= -alpha h
    assert q[0, 0] == pytest.approx(0.5 * h, abs=1e-5) and q[1, 0] == pytest.approx(-0.5 * h, abs=1e-5)


def test_open_water_far_from_land_and_boats_has_no_extra_constraints():
    sc = Scenario.model_validate({
        "region": [[0, 0], [200, 0], [200, 200], [0, 200]], "duration_s": 2.0,
        "stations": [{"id": "d", "position": [100.0, 100.0]}],
        "vehicles": [{"id": f"b{i}", "position": [60.0 + 40 * i, 60.0], "energy_mv": 4100.0, "station": "d"}
                     for i in range(3)],
    })
    sim = Simulation(sc)
    sim.run(until_s=1.0)
    assert sim._extra_constraints_near is False


def test_a_boat_returning_around_a_corner_stays_in_the_water_with_the_geodesic_reserve():
    basin = [(x / 2, y / 2) for x, y in L_SHAPE]
    home = Water(Polygon(basin), clearance_m=2.0).geodesic_distance(np.array([[55.0, 10.0]]),
                                                                    np.array([[5.0, 45.0]]))[0]
    straight = np.hypot(50.0, 35.0)
    assert home > straight + 2
    # 0.5 mV above the geodesic reserve (below the trigger): it turns home at once and must round the corner.
    energy = 3000.0 + 524.0 + 0.4 * (home - 1.5) + 0.5
    sc = Scenario.model_validate({
        "region": [list(v) for v in basin], "duration_s": 90.0,
        "stations": [{"id": "d", "position": [5.0, 45.0], "radius_m": 1.5}],
        "vehicles": [{"id": "b", "position": [55.0, 10.0], "energy_mv": energy, "station": "d"}],
    })
    sim = Simulation(sc)
    assert np.hypot(*(sim.positions[0] - sim._eps_anchor[0])) + sim._eps_offset_m[0] == pytest.approx(home)
    s = sim.run()
    inv = s["invariants"]
    assert [e["to"] for e in s["events"]][:2] == ["RETURN", "CHARGE"]
    assert inv["max_outside_m"] == 0.0 and inv["min_h_en_mv"] >= -1.0 and inv["violations"] == []


def test_shared_dock_queues_by_energy_margin_and_never_charges_two():
    # b starts with just enough to wait for a's charge as well: second in the dock's line (lower in energy than
    # c), its reserve counts that wait from the start, so it covers until its turn nears, turns home while a
    # is still leaving, queues, and goes in once a is out.
    sc = Scenario.model_validate({
        "name": "dock", "region": [[0, 0], [60, 0], [60, 60], [0, 60]], "duration_s": 60.0,
        "battery": {"charge_mv_per_s": 50.0},
        "stations": [{"id": "d", "position": [5.0, 30.0], "radius_m": 1.5}],
        "vehicles": [{"id": "a", "position": [12.0, 30.0], "energy_mv": 3528.0, "station": "d"},
                     {"id": "b", "position": [12.0, 40.0], "energy_mv": 3534.0, "station": "d"},
                     {"id": "c", "position": [40.0, 40.0], "energy_mv": 4100.0, "station": "d"}],
    })
    sim = Simulation(sc)
    max_charging, queued_dist = 0, []
    while not sim.done:
        sim.step()
        max_charging = max(max_charging, int(np.sum(sim.modes == Mode.CHARGE)))
        if sim.docks.queued.any():
            qi = np.flatnonzero(sim.docks.queued)
            queued_dist.append(float(np.hypot(*(sim.positions[qi] - [5.0, 30.0]).T).min()))
    s = sim.finish()
    assert max_charging == 1
    kinds = [(e["kind"], e["vehicle"]) for e in s["dock_events"]]
    assert kinds == [("queued", "b"), ("dequeued", "b")]
    assert min(queued_dist) > 1.5  # waited outside the charging disk
    charges = [e["vehicle"] for e in s["events"] if e["to"] == "CHARGE"]
    assert charges == ["a", "b"]
    inv = s["invariants"]
    assert inv["min_separation_m"] >= sc.d_safe_m - 0.1 and inv["min_h_en_mv"] >= -1.0 and inv["violations"] == []


def test_queue_order_is_the_lowest_energy_first():
    from rsv_engine.world.docks import Docks

    w = Water(Polygon(SQUARE), clearance_m=2.0)
    docks = Docks(np.array([[5.0, 50.0]]), np.array([1.5]), np.array([1]), np.zeros(4, dtype=np.intp), water=w,
                  d_safe_m=2.0)
    assert docks.may_charge().all()  # an empty dock: anyone in its disk charges (the paper)
    assert docks.request(0) and not docks.request(1) and not docks.request(2) and not docks.request(3)
    assert docks.may_charge().tolist() == [True, False, False, False]  # the queue waits, passers-by too
    hold = docks.goals()[1:]
    assert (np.hypot(*(hold - [5.0, 50.0]).T) > 1.5).all() and len({tuple(h) for h in hold.tolist()}) == 3
    assert (shapely.distance(shapely.points(hold), Polygon(SQUARE).exterior) >= 2.0).all()
    # the boat leaving is full; the lowest in energy of those waiting goes first
    assert docks.release(0, np.array([4195.0, 3630.0, 3610.0, 3620.0])) == ([2], [])
    assert docks.release(2, np.array([4195.0, 3630.0, 4195.0, 3620.0])) == ([3], [])


@pytest.mark.parametrize(("name", "seconds"), [("harbour", 40.0), ("archipelago", 20.0)])
def test_real_water_presets_keep_the_invariants(name, seconds):
    """The full presets run 3600 s (minutes of wall time); the suite runs their first seconds, with every
    boat in motion around the islands. (The paper preset's full run is checked by the reproduction tests.)"""
    sc = get_preset(name)
    assert sc.duration_s == 3600.0 and sc.holes()
    s = Simulation(sc.model_copy(update={"duration_s": seconds})).run()
    inv = s["invariants"]
    assert inv["max_outside_m"] <= 0.1 and inv["min_separation_m"] >= sc.d_safe_m - 0.1
    assert inv["min_h_en_mv"] >= -1.0 and inv["violations"] == []


def test_foxglove_scene_draws_land_the_clearance_line_and_paths():
    from rsv_engine.log import foxglove

    sc = get_preset("archipelago")
    land, clearance = foxglove.land_entities({"sec": 0, "nsec": 0}, sc)
    pts = np.array([[p["x"], p["y"]] for p in land["triangles"][0]["points"]]).reshape(-1, 3, 2)
    u, v = pts[:, 1] - pts[:, 0], pts[:, 2] - pts[:, 0]
    area = 0.5 * np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]).sum()
    poly = sc.polygon()
    x0, y0, x1, y1 = poly.bounds
    pad = foxglove.LAND_MARGIN * max(x1 - x0, y1 - y0)
    assert area == pytest.approx((x1 - x0 + 2 * pad) * (y1 - y0 + 2 * pad) - poly.area, rel=1e-9)
    assert len(clearance["lines"]) == 1 + len(sc.holes())  # the coast's and each island's clearance line
    ent = foxglove.path_entity({"sec": 0, "nsec": 0}, [np.array([[0, 0], [1, 1], [2, 0]]), np.array([[5, 5], [6, 6]])])
    assert ent["lines"][0]["indices"] == [0, 1, 1, 2]


def test_a_broken_invariant_is_listed_with_time_and_vehicle_and_alerted():
    sc = Scenario.model_validate({
        "region": [[0, 0], [60, 0], [60, 60], [0, 60]], "duration_s": 3.0,
        "stations": [{"id": "d", "position": [10.0, 10.0]}],
        "vehicles": [{"id": "a", "position": [30.0, 30.0], "energy_mv": 4100.0, "station": "d"},
                     {"id": "b", "position": [31.0, 30.0], "energy_mv": 4100.0, "station": "d"}],
    })  # started 1 m apart, d_safe 2 m: the keep-apart barrier separates them
    sim = Simulation(sc)
    s = sim.run()
    v = s["invariants"]["violations"]
    assert {(e["vehicle"], e["kind"]) for e in v} == {("a", "separation"), ("b", "separation")}
    assert v[0]["t_s"] == 0.0 and v[0]["value"] == pytest.approx(1.0)
    assert any("from another boat" in a["message"] for a in s["alerts"])
    assert np.hypot(*(sim.positions[0] - sim.positions[1])) > 2.0  # pushed apart
