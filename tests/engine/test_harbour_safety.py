"""Run-time guarantees in hard harbours: berths, holding places, the queue-aware reserve, one-way narrows.

The short tests check each mechanism on its own (each would fail without it); the stress harbours of
rsv_engine/mission/harbours.py are refused by the plan check (their boats cannot wait their turn); whole
runs of feasible hard harbours are the battery's (tests/engine/test_harbour_battery.py).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from rsv_engine.control.modes import Mode, next_modes
from rsv_engine.mission.harbours import HARBOURS, channel
from rsv_engine.mission.presets import get_preset
from rsv_engine.mission.scenario import Scenario, StationSpec, VehicleSpec
from rsv_engine.sim.simulation import Simulation
from rsv_engine.world.docks import PLACE_DEADBAND_M, Docks
from rsv_engine.world.traffic import LANE_M, Traffic, clear_lanes, find_narrows
from rsv_engine.world.water import Water

SQUARE = [(0.0, 0.0), (160.0, 0.0), (160.0, 160.0), (0.0, 160.0)]


def _docks(n: int, capacity: int, *, radius: float = 1.5) -> tuple[Docks, Water]:
    w = Water(Polygon(SQUARE), clearance_m=2.0)
    return Docks(np.array([[6.0, 80.0]]), np.array([radius]), np.array([capacity]), np.zeros(n, dtype=np.intp),
                 water=w, d_safe_m=2.0), w


def test_two_boats_admitted_to_a_capacity_two_dock_get_distinct_berths_in_the_disk():
    docks, _ = _docks(4, 2)
    assert docks.request(0) and docks.request(1) and not docks.request(2)
    g = docks.goals()[:2]
    assert np.hypot(*(g[0] - g[1])) >= 2.0 + 0.3  # apart by more than the keep-apart barrier's d_safe
    assert (np.hypot(*(g - [6.0, 80.0]).T) <= 1.5 - 0.25).all()  # inside the charging disk
    # the berth freed by a leaving boat goes to the next one
    berth0 = docks.goals()[0].copy()
    assert docks.release(0, np.array([4195.0, 3600.0, 3500.0, 3550.0])) == ([2], [])  # the front of the line
    assert np.array_equal(docks.goals()[2], berth0)


def test_a_capacity_one_dock_keeps_its_centre_as_the_berth():
    docks, _ = _docks(3, 1)
    assert docks.request(0)
    assert np.array_equal(docks.goals()[0], [6.0, 80.0])  # the paper's station


def test_a_queue_beyond_fourteen_boats_gets_distinct_holding_places_off_the_approach():
    docks, w = _docks(36, 2)
    for i in range(36):
        docks.request(i)
    held = docks.goals()[np.flatnonzero(docks.queued)]
    assert len(held) == 34
    d = np.hypot(*(held[:, None] - held[None]).transpose(2, 0, 1))[np.triu_indices(34, k=1)]
    assert d.min() >= 2.0 + 1.0 - 1e-9  # every queued boat its own place, d_safe + 1 m apart
    assert (np.hypot(*(held - [6.0, 80.0]).T) > 1.5).all()
    assert (w.land_distance(held) >= 2.0).all()
    # none in the approach corridor (towards the open water, east of the dock)
    lateral = np.abs(held[:, 1] - 80.0)
    assert not ((held[:, 0] > 6.0) & (lateral < 3.0 - 1e-9)).any()


def test_a_boat_pushed_out_of_its_disk_while_charging_goes_back_to_return():
    modes = np.array([Mode.CHARGE, Mode.CHARGE], dtype=np.int8)
    new = next_modes(modes, np.zeros(2), np.array([3800.0, 3800.0]), np.array([True, False]), trigger_mv=1.0,
                     full_mv=4195.0)
    assert new.tolist() == [Mode.CHARGE, Mode.RETURN]


def _wait_of_last(queue_len: int) -> float:
    """The reserve's wait of a covering boat with `queue_len` boats queued ahead at a capacity-1 dock."""
    n = queue_len + 2
    docks, _ = _docks(n, 1)
    for i in range(queue_len + 1):
        docks.request(i)
    travel = np.full(n, 10.0)
    energy = np.full(n, 3600.0)
    wait = docks.wait_s(travel, energy, np.zeros(n, bool), np.zeros(n, bool), full_mv=4195.8,
                        charge_mv_per_s=2.1, discharge_mv_per_s=0.2, return_speed_m_per_s=1.0)
    return float(wait[-1])


def test_a_boat_holds_its_berth_or_holding_place_within_the_deadband_and_is_pulled_back_beyond():
    docks, _ = _docks(4, 2)
    assert docks.request(0) and docks.request(1) and not docks.request(2)
    places = docks.goals()
    near = places + [[0.1, 0.0], [0.0, -0.05], [0.1, 0.1], [30.0, 0.0]]
    g = docks.goals(near)
    assert np.allclose(g[:3], near[:3])  # on its place: no pull, it does not circle it
    far = places + [[1.0, 0.0], [0.0, 2.0], [-3.0, 4.0], [0.0, 0.0]]
    g = docks.goals(far)
    # pulled toward the edge of the deadband around its own place, never past it
    off = g[:3] - places[:3]
    assert np.allclose(np.hypot(*off.T), PLACE_DEADBAND_M)
    assert np.allclose(off / PLACE_DEADBAND_M, (far - places)[:3] / np.hypot(*(far - places)[:3].T)[:, None])
    # the paper's dock (one place, one boat) is not changed
    one, _ = _docks(1, 1)
    one.request(0)
    assert np.array_equal(one.goals(np.array([[6.1, 80.0]])), [[6.0, 80.0]])


def test_covering_targets_keep_out_of_a_shared_dock_and_not_of_the_papers():
    docks, w = _docks(4, 2)
    reach = 1.5 + 2.0 + 1.0  # r + d_safe + HOLD_GAP_M
    t = np.array([[6.5, 80.0], [6.0, 83.0], [40.0, 40.0], [6.0, 80.0]])
    out = docks.clear_of_docks(t, w)
    assert np.allclose(np.hypot(*(out[[0, 1, 3]] - [6.0, 80.0]).T), reach)
    assert np.allclose(out[0], [6.0 + reach, 80.0]) and np.allclose(out[1], [6.0, 80.0 + reach])  # radially
    assert np.array_equal(out[2], t[2])  # far away: unchanged
    assert w.in_nav(out).all()
    one, w1 = _docks(1, 1)
    assert np.array_equal(one.clear_of_docks(t, w1), t)


def test_joining_the_queue_does_not_step_the_reserve_down():
    """A boat that turns home to a full dock waits the same as it did the step before, while it was covering
    (its trip runs while it waits), and so do the boats behind it in the line: counting the trip twice, or
    putting a newcomer ahead of boats lower in energy, stepped h_en down at the switch."""
    n = 4
    docks, _ = _docks(n, 1)
    assert docks.request(0)
    travel = np.array([0.0, 60.0, 80.0, 20.0])
    energy = np.array([3600.0, 3500.0, 3550.0, 3700.0])
    args = (travel, energy, np.array([True, False, False, False]), np.zeros(n, bool))
    kw = {"full_mv": 4195.8, "charge_mv_per_s": 2.1, "discharge_mv_per_s": 0.2, "return_speed_m_per_s": 1.0}
    before = docks.wait_s(*args, **kw)
    assert docks.line(0, energy) == [1, 2, 3]
    assert 0.0 < before[1] < before[2] < before[3]  # each one charge further back
    assert not docks.request(3, energy)  # the highest in energy turns home first (it is nearest)
    after = docks.wait_s(*args, **kw)
    assert docks.line(0, energy) == [1, 2, 3]  # it queues, but keeps its place in the line
    assert after[:3] == pytest.approx(before[:3], abs=1e-9)
    # once the dock frees, the front of the line is called in: somebody waits behind it
    assert docks.release(0, energy) == ([], [1])
    assert docks.holds[1] and docks.queued[3]


def test_the_reserve_grows_with_the_queue():
    waits = [_wait_of_last(k) for k in range(4)]
    assert waits[0] > 0.0  # the dock is held: a newcomer waits for one charge
    assert all(b > a + 200.0 for a, b in itertools.pairwise(waits))  # each boat ahead adds about a charge


def test_the_reserve_is_the_papers_where_docks_have_room():
    sim = Simulation(get_preset("paper"))
    assert not sim._wait_mv.any() and not sim.traffic.active


def test_reserve_counts_the_wait_in_a_simulation():
    sc = channel(7.0)
    sim = Simulation(sc.model_copy(update={"duration_s": 0.1, "engine": "numpy"}))
    assert (sim._wait_mv > 0).sum() >= 5  # ten boats on one capacity-2 dock
    # h_en counts it, the energy row does not
    assert np.allclose(sim._h_en + sim._wait_mv, sim.barrier.evaluate(
        sim.positions, sim._z[6], sim._eps_anchor, sim._radius, sim._eps_offset_m)[0])


def test_narrows_are_found_where_two_boats_cannot_pass_and_nowhere_else():
    # two-way needs 2 x 2 m clearance + 2 m d_safe + 1 m margin = 7 m
    for width, expect in ((5.0, 1), (6.5, 1), (7.5, 0), (10.0, 0)):
        sc = channel(width)
        nar = find_narrows(Water(sc.polygon(), clearance_m=sc.clearance_m), sc.d_safe_m)
        assert len(nar) == expect, width
        if expect:
            assert len(nar[0].mouths) == 2 and 35.0 < nar[0].length_m < 45.0
    for preset in ("harbour", "archipelago"):
        sc = get_preset(preset)
        assert find_narrows(Water(sc.polygon(), clearance_m=sc.clearance_m), sc.d_safe_m) == []


def test_a_one_way_narrow_is_held_one_direction_at_a_time():
    sc = channel(6.0)
    w = Water(sc.polygon(), clearance_m=2.0)
    tr = Traffic(w, 2.0, 3)
    (nar,) = tr.narrows
    # a and b come from the west, c from the east; all three routes run through the channel
    p = np.array([[50.0, 30.0], [45.0, 34.0], [110.0, 30.0]])
    goals = np.array([[130.0, 30.0], [130.0, 30.0], [20.0, 30.0]])
    paths = w.route(p, goals, with_paths=True).paths
    waits, events = tr.update(0.0, p, paths, np.array([10.0, 20.0, 30.0]))
    assert nar.holders == {0, 1}  # the same way: b follows a
    assert set(waits) == {2} and tr.blocked.tolist() == [-1, -1, 0]
    assert [(e.kind, e.vehicle) for e in events] == [("blocked", 2)]
    place = waits[2]
    assert not nar.keep_out.intersects(shapely.Point(place))  # waits outside
    assert place[0] > 100.0  # at its own (east) mouth
    # lower margin does not jump a holder; once the westbound holders are through, c goes
    p2 = np.array([[140.0, 30.0], [135.0, 40.0], place])
    paths2 = w.route(p2, np.array([[130.0, 30.0], [130.0, 30.0], [20.0, 30.0]]), with_paths=True).paths
    waits, events = tr.update(30.0, p2, paths2, np.array([10.0, 20.0, 30.0]))
    assert nar.holders == {2} and not waits
    assert [(e.kind, e.vehicle) for e in events] == [("clear", 2)]
    assert tr.blocked_s[2] == pytest.approx(30.0)


def test_covering_targets_are_moved_out_of_a_narrow():
    sc = channel(6.0)
    w = Water(sc.polygon(), clearance_m=2.0)
    tr = Traffic(w, 2.0, 1)
    moved = tr.out_of_narrows(w, np.array([[80.0, 30.0], [30.0, 30.0]]))
    assert not tr.keep_out.intersects(shapely.Point(moved[0]))
    assert np.array_equal(moved[1], [30.0, 30.0])


def test_covering_targets_give_way_to_a_route_home():
    """A target on (or near) a returning boat's route moves d_safe + LANE_M from it, on its own side (the
    other side where its own is land); targets far from every route, and boats that may not move, stay."""
    w = Water(shapely.box(0, 0, 100, 40), clearance_m=2.0)
    route = np.array([[90.0, 20.0], [50.0, 20.0], [10.0, 20.0]])
    targets = np.array([[60.0, 21.0], [30.0, 20.0], [70.0, 35.0], [40.0, 19.5], [20.0, 20.5]])
    movable = np.array([True, True, True, True, False])
    out, moved = clear_lanes(w, targets, movable, [route], d_safe_m=2.0)
    assert moved.tolist() == [True, True, False, True, False]
    d = shapely.distance(shapely.points(out), shapely.LineString(route))
    assert np.allclose(d[moved], 2.0 + LANE_M)
    assert out[0, 1] > 20.0 and out[3, 1] < 20.0  # each on its own side
    assert np.array_equal(out[~moved], targets[~moved])
    assert w.in_nav(out).all()
    # next to the coast, the target goes to the side of the route that is water
    out, moved = clear_lanes(w, np.array([[50.0, 36.0]]), np.array([True]), [np.array([[90.0, 35.0], [10.0, 35.0]])],
                             d_safe_m=2.0)
    assert moved[0] and out[0, 1] == pytest.approx(35.0 - 2.0 - LANE_M)


# --------------------------------------------------------------------------------------------- long runs


@pytest.mark.parametrize("name", sorted(HARBOURS))
def test_the_stress_harbours_are_refused_by_the_check_naming_the_wait_in_line(name):
    """Their boats start a little above the trip's reserve on a crowded dock: counting the wait in the dock's
    line, some start below h_en = 0, and the check says which and why before anything runs (the engine would
    report the same h_en at t = 0). The whole runs of feasible harbours are the battery's (test_harbour_battery)."""
    from rsv_engine.sim.feasibility import check

    sc = HARBOURS[name]()
    report = check(sc)
    assert not report.feasible
    below = [f for f in report.infeasible if f.code == "start_below_reserve"]
    assert below and all("waiting for a berth" in f.message for f in below), [f.message for f in below]
    sim = Simulation(sc.model_copy(update={"duration_s": 0.1, "engine": "numpy"}))
    assert {sc.vehicles[f.loc[1]].id for f in below} == {sim.ids[i] for i in np.flatnonzero(sim._h_en < 0)}


def _crossing(engine: str) -> Scenario:
    """Two boats homed across a 6 m channel from each other, both just above their reserve: they meet at it."""
    base = channel(6.0, n_left=1, n_right=1)
    w = Water(base.polygon(), clearance_m=2.0)
    docks = [StationSpec(id="west", position=(6.0, 30.0), radius_m=1.5),
             StationSpec(id="east", position=(154.0, 30.0), radius_m=1.5)]
    starts = {"a": ((130.0, 30.0), "west"), "b": ((30.0, 31.0), "east")}
    vs = []
    for vid, (pos, home) in starts.items():
        st = next(d.position for d in docks if d.id == home)
        d = float(w.geodesic_distance(np.array([pos]), np.array([st]))[0])
        # reserve + trip + one crossing of the narrow (its length + 2 x (d_safe + 1 m), at v_ret) + 3 mV
        e = 3000.0 + 524.0 + 0.4 * (d - 1.5) + 0.2 * (40.0 + 6.0) / 0.5 + 3.0
        vs.append(VehicleSpec(id=vid, position=pos, heading_rad=0.0 if vid == "b" else 3.14, energy_mv=e,
                              station=home))
    return base.model_copy(update={"stations": docks, "vehicles": vs, "duration_s": 300.0, "engine": engine})


@pytest.mark.slow
@pytest.mark.timeout(1800)
@pytest.mark.parametrize("engine", ["compiled"])
def test_two_boats_meeting_at_a_one_way_channel_take_turns(engine):
    sc = _crossing(engine)
    sc = Scenario.model_validate(sc.model_dump())
    sim = Simulation(sc)
    assert sim.traffic.active and (sim._wait_mv > 0).all()
    s = sim.run()
    inv = s["invariants"]
    kinds = [(e["kind"], e["vehicle"]) for e in s["traffic_events"]]
    assert ("blocked", "a") in kinds or ("blocked", "b") in kinds
    charged = {e["vehicle"] for e in s["events"] if e["to"] == "CHARGE"}
    assert charged == {"a", "b"}  # both got through
    assert inv["min_separation_m"] >= sc.d_safe_m - 0.1 and inv["max_outside_m"] <= 0.1
    assert inv["min_h_en_mv"] >= -1.0
    per = s["traffic"]["per_vehicle"]
    assert max(per["a"]["blocked_s"], per["b"]["blocked_s"]) > 1.0
