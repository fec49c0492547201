"""Plan-time feasibility: analytic cases of each check, the presets pass, findings name what to fix."""

from __future__ import annotations

import math

import pytest

from rsv_engine.mission.presets import get_preset, preset_names
from rsv_engine.mission.scenario import Scenario
from rsv_engine.sim.feasibility import check

SQUARE = [[0.0, 0.0], [100.0, 0.0], [100.0, 100.0], [0.0, 100.0]]
BLOCK = [[20.0, 20.0], [80.0, 20.0], [80.0, 80.0], [20.0, 80.0]]  # a 60 m island in the middle


def scenario(**kw) -> Scenario:
    d = {
        "region": {"exterior": SQUARE, "holes": []},
        "stations": [{"id": "d1", "position": [5.0, 50.0], "radius_m": 1.5}],
        "vehicles": [{"id": "b1", "position": [10.0, 10.0], "energy_mv": 4000.0, "station": "d1"}],
        "duration_s": 1200.0,
    }
    d.update(kw)
    return Scenario.model_validate(d)


def codes(report, severity=None):
    return [f.code for f in report.findings if severity is None or f.severity == severity]


@pytest.mark.parametrize("name", preset_names())
def test_presets_are_feasible(name):
    report = check(get_preset(name))
    assert report.feasible, [f.message for f in report.infeasible]
    assert 0.0 < report.availability <= 1.0


def test_start_energy_is_checked_against_the_geodesic_reserve():
    """Around a 60 m island the way home is ~133 m, not the 90 m straight line: 3565 mV is enough for the
    straight line (3524 + 0.4 * 88.5 = 3559.4 mV) but not for the water path (~3576 mV)."""
    # Shortest path around the island grown by the clearance: (95, 50) -> corner (82, 82) -> (18, 82) -> (5, 50).
    leg = math.hypot(13.0, 32.0)
    geodesic = 2 * leg + 64.0
    need = 3000.0 + 524.0 + 0.4 * (geodesic - 1.5)
    vehicles = [{"id": "far", "position": [95.0, 50.0], "energy_mv": 3565.0, "station": "d1"},
                {"id": "ok", "position": [95.0, 60.0], "energy_mv": 3600.0, "station": "d1"}]
    # (two berths: neither waits for the other, see the next test for the wait)
    stations = [{"id": "d1", "position": [5.0, 50.0], "radius_m": 2.5, "capacity": 2}]
    report = check(scenario(region={"exterior": SQUARE, "holes": [BLOCK]}, vehicles=vehicles, stations=stations))
    bad = [f for f in report.findings if f.code == "start_below_reserve"]
    assert [f.subject for f in bad] == ["far"]
    f = bad[0]
    assert f.severity == "infeasible" and f.loc == ("vehicles", 0, "energy_mv") and f.location == (95.0, 50.0)
    stated = float(f.message.split("needs ")[1].split(" mV")[0])
    assert stated == pytest.approx(need, abs=2.0), f.message  # the path's rounded corners: within 5 m
    assert "start it with at least" in f.message
    # Without the island the straight line is the path: 3565 mV is plenty.
    assert "start_below_reserve" not in codes(check(scenario(vehicles=vehicles, stations=stations)))


def test_start_energy_counts_the_wait_behind_the_boats_lower_in_energy():
    """Two boats on one berth: the fuller one waits, at the start, for the other's trip and charge (to
    E_max - K_chg / alpha = 4179 mV at 2.1 mV/s), and its start energy must cover that wait too."""
    vehicles = [{"id": "low", "position": [50.0, 50.0], "energy_mv": 3560.0, "station": "d1"},
                {"id": "high", "position": [50.0, 60.0], "energy_mv": 3580.0, "station": "d1"}]
    report = check(scenario(vehicles=vehicles))
    bad = [f for f in report.findings if f.code == "start_below_reserve"]
    assert [f.subject for f in bad] == ["high"]
    travel = (math.hypot(45.0, 0.0) - 1.5) / 0.5
    charge = (4200.0 - 2.1 / 0.5 - (3560.0 - 0.2 * travel)) / 2.1
    exit_s = 2 * 1.5 + 2.0
    wait = travel + charge + exit_s - (math.hypot(45.0, 10.0) - 1.5) / 0.5 + _leg_s()
    stated = float(bad[0].message.split(" for ")[2].split(" s waiting")[0])
    assert stated == pytest.approx(wait, abs=2.0), bad[0].message
    assert "raise dock d1's capacity" in bad[0].message
    # with a second berth nobody waits
    two = [{"id": "d1", "position": [5.0, 50.0], "radius_m": 2.5, "capacity": 2}]
    assert "start_below_reserve" not in codes(check(scenario(vehicles=vehicles, stations=two)))


def _leg_s() -> float:
    """The last leg of a boat queued at a capacity-1 dock's first holding place into the disk [s]."""
    import numpy as np
    from shapely.geometry import Polygon

    from rsv_engine.world.docks import Docks
    from rsv_engine.world.water import Water

    d = Docks(np.array([[5.0, 50.0]]), np.array([1.5]), np.array([1]), np.zeros(2, dtype=np.intp),
              water=Water(Polygon(SQUARE), clearance_m=2.0), d_safe_m=2.0)
    return float((np.hypot(*(d.hold_points[0][0] - [5.0, 50.0])) - 1.5) / 0.5)


def test_a_boat_just_above_its_reserve_is_doubtful():
    need = 3524.0 + 0.4 * (45.0 - 1.5)  # 45 m straight home
    v = [{"id": "b1", "position": [50.0, 50.0], "energy_mv": round(need + 0.5, 1), "station": "d1"}]
    report = check(scenario(vehicles=v))
    assert report.feasible and codes(report, "doubtful") == ["start_near_reserve"]


def test_capacity_one_dock_with_a_slow_charge_cannot_sustain_many_boats():
    """K_chg = 0.4, K_dis = 0.2 mV/s: a berth sustains 1 + 0.4 / 0.2 = 3 boats. Six boats all arrive with
    their reserve at t = 500 s: the 2nd waits 1690 s (the 1st's charge from 3524 to 4200 mV), the 3rd 1690 +
    2535 s (the 2nd arrived 338 mV lower), more than the 2614 s a queued boat's reserve lasts: 4 stranded."""
    xs = [20.0, 30.0, 40.0, 50.0, 60.0, 70.0]
    v = [{"id": f"b{i}", "position": [x, 50.0], "energy_mv": 3624.0, "station": "d1"} for i, x in enumerate(xs)]
    report = check(scenario(vehicles=v, battery={"charge_mv_per_s": 0.4}))
    dock = report.docks[0]
    assert dock.sustainable == 3 and dock.assigned == 6 and len(dock.stranded) == 4
    assert dock.wait_budget_s == pytest.approx((524.0 - 0.2 / 0.5 * 3.0) / 0.2, abs=0.1)
    bad = [f for f in report.infeasible if f.code == "dock_overloaded"]
    assert len(bad) == 1 and bad[0].loc == ("stations", 0, "capacity") and bad[0].subject == "d1"
    assert "dock d1 sustains at most 3 boats; 6 assigned" in bad[0].message
    # Three boats at staggered energies: within what the berth sustains, nobody waits beyond the reserve.
    few = [dict(x, energy_mv=e) for x, e in zip(v[:3], [3600.0, 3900.0, 4200.0], strict=True)]
    ok = check(scenario(vehicles=few, battery={"charge_mv_per_s": 0.4}))
    assert ok.feasible and ok.docks[0].stranded == ()


def test_water_behind_a_gap_narrower_than_twice_the_clearance_is_unreachable():
    """A wall across the square with a 3 m gap (clearance 2 m: 4 m needed): the east half is cut off."""
    wall_s = [[59.0, 1.0], [61.0, 1.0], [61.0, 48.5], [59.0, 48.5]]
    wall_n = [[59.0, 51.5], [61.0, 51.5], [61.0, 99.0], [59.0, 99.0]]
    region = {"exterior": SQUARE, "holes": [wall_s, wall_n]}
    v = [{"id": "west", "position": [30.0, 30.0], "energy_mv": 4000.0, "station": "d1"},
         {"id": "east", "position": [80.0, 30.0], "energy_mv": 4000.0, "station": "d1"}]
    report = check(scenario(region=region, vehicles=v))
    lost = [f for f in report.findings if f.code == "unreachable_water"]
    assert len(lost) == 1 and lost[0].severity == "infeasible"
    x, y = lost[0].location
    assert x > 61.0 and 0 < y < 100
    area = float(lost[0].message.split(" m^2")[0])
    assert area == pytest.approx(39.0 * 100.0 - 4 * 2.0 * 2.0 * (1 - math.pi / 4), rel=0.02)
    cut = [f for f in report.infeasible if f.code == "boat_cut_off"]
    assert [f.subject for f in cut] == ["east"] and cut[0].loc == ("vehicles", 1, "station")
    # A 6 m gap connects the halves (2 m of shrunk water): reachable, but one boat at a time.
    wide = {"exterior": SQUARE, "holes": [[[59.0, 1.0], [61.0, 1.0], [61.0, 47.0], [59.0, 47.0]],
                                          [[59.0, 53.0], [61.0, 53.0], [61.0, 99.0], [59.0, 99.0]]]}
    ok = check(scenario(region=wide, vehicles=v))
    assert ok.feasible and "unreachable_water" not in codes(ok) and "one_way_channel" in codes(ok)


def test_narrow_channels_are_one_way_segments_along_the_channel():
    """Two basins joined by a 40 m channel: 6 m wide is one-way (two boats need 2 x 2 + 2 + 1 = 7 m), 10 m is
    two-way. The segment runs through the channel between its mouths."""
    def basins(w):
        h = w / 2
        return [[0.0, 0.0], [50.0, 0.0], [50.0, 25.0 - h], [90.0, 25.0 - h], [90.0, 0.0], [140.0, 0.0],
                [140.0, 50.0], [90.0, 50.0], [90.0, 25.0 + h], [50.0, 25.0 + h], [50.0, 50.0], [0.0, 50.0]]
    st = [{"id": "d1", "position": [5.0, 25.0], "radius_m": 1.5}]
    v = [{"id": "b1", "position": [120.0, 25.0], "energy_mv": 4000.0, "station": "d1"}]
    report = check(scenario(region=basins(6.0), stations=st, vehicles=v))
    assert report.feasible and len(report.one_way) == 1
    seg = report.one_way[0]
    xs = [p[0] for p in seg.path]
    assert min(xs) <= 52.0 and max(xs) >= 88.0  # from mouth to mouth
    assert all(abs(p[1] - 25.0) < 1.0 for p in seg.path)
    assert seg.width_m == pytest.approx(6.0, abs=0.3) and seg.needed_m == 7.0
    f = next(f for f in report.findings if f.code == "one_way_channel")
    assert f.severity == "doubtful" and f.path == seg.path and "one boat at a time" in f.message
    assert check(scenario(region=basins(10.0), stations=st, vehicles=v)).one_way == ()


def test_findings_serialise_for_the_service():
    report = check(scenario(vehicles=[{"id": "b1", "position": [95.0, 95.0], "energy_mv": 3540.0, "station": "d1"}]))
    d = report.to_dict()
    assert d["feasible"] is False and d["findings"][0]["code"] == "start_below_reserve"
    assert d["findings"][0]["loc"] == ["vehicles", 0, "energy_mv"] and d["docks"][0]["id"] == "d1"


def test_a_dock_too_small_for_its_berths_is_refused_with_the_radius_it_needs():
    """Five berths on a ring of radius r - 0.3 m are 2 (r - 0.3) sin(36 deg) apart: 1.76 m in a 1.8 m disk,
    under the d_safe + 0.9 m a ring needs; 2.9 / (2 sin 36 deg) + 0.3 = 2.77 m is the radius that fits them."""
    vehicles = [{"id": f"b{i}", "position": [50.0, 10.0 + 15.0 * i], "energy_mv": 4100.0, "station": "d1"}
                for i in range(5)]
    small = [{"id": "d1", "position": [5.0, 50.0], "radius_m": 1.8, "capacity": 5}]
    report = check(scenario(vehicles=vehicles, stations=small))
    (f,) = [f for f in report.findings if f.code == "berths_too_close"]
    assert f.severity == "infeasible" and f.loc == ("stations", 0, "radius_m") and not report.feasible
    assert "1.76 m apart" in f.message and "radius_m to 2.8" in f.message, f.message
    big = [{"id": "d1", "position": [5.0, 50.0], "radius_m": 2.8, "capacity": 5}]
    assert "berths_too_close" not in codes(check(scenario(vehicles=vehicles, stations=big)))
