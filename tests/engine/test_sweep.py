"""Sweep specs: expansion over paths, fleet placement in the water, sampling, validation naming the axis, keys."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import shapely

from rsv_engine.mission.presets import get_preset
from rsv_engine.mission.scenario import Scenario
from rsv_engine.sweep.plots import pareto_front
from rsv_engine.sweep.run import (
    SweepError,
    apply_path,
    expand,
    parse_sweep,
    result_rows,
    run_key,
    run_sweep,
    write_table,
)


def _spec(axes, **kw):
    return parse_sweep({"base": {"preset": "paper"}, "set": {"duration_s": 5.0}, "axes": axes, **kw})


def test_grid_is_the_product_of_the_axes_over_any_path():
    spec = _spec([
        {"path": "gains.barrier.alpha_per_s", "low": 0.25, "high": 0.75, "num": 3},
        {"path": "stations.0.position", "values": [[2.0, 85.0], [50.0, 50.0]]},
        {"path": "vehicles.*.energy_mv", "values": [3900.0]},
        {"path": "disturbance.surge_n.terms.0.amplitude", "values": [0.0, 0.6], "name": "wave"},
    ])
    points = expand(spec, get_preset("paper"))
    assert len(points) == 3 * 2 * 1 * 2
    assert [p.values["gains.barrier.alpha_per_s"] for p in points[::4]] == [0.25, 0.5, 0.75]
    last = points[-1].scenario
    assert last.gains.barrier.alpha_per_s == 0.75 and last.stations[0].position == (50.0, 50.0)
    assert {v.energy_mv for v in last.vehicles} == {3900.0}
    assert last.disturbance.surge_n.terms[0].amplitude == 0.6 and points[-1].values["wave"] == 0.6
    assert last.duration_s == 5.0
    assert len({p.key for p in points}) == len(points)


def test_fleet_size_keeps_the_first_boats_and_places_the_others_in_the_water():
    base = get_preset("harbour")  # non-convex water
    spec = parse_sweep({"base": {"preset": "harbour"}, "axes": [{"path": "vehicles.count", "values": [3, 12]}]})
    small, big = (p.scenario for p in expand(spec, base))
    assert [v.id for v in small.vehicles] == ["rsv1", "rsv2", "rsv3"]
    n0 = len(base.vehicles)
    assert n0 < 12 and big.vehicles[:n0] == base.vehicles and len(big.vehicles) == 12
    water = base.polygon().buffer(-base.clearance_m)
    pos = np.array([v.position for v in big.vehicles])
    assert shapely.contains_xy(water, pos[:, 0], pos[:, 1]).all()
    gaps = np.linalg.norm(pos[:, None] - pos[None], axis=2) + np.eye(12) * 1e9
    assert gaps.min() > 5.0  # spread out, not stacked
    docks = [st.id for st in base.stations]
    assert [v.station for v in big.vehicles[n0:]] == [docks[j % len(docks)] for j in range(n0, 12)]  # round robin
    # Deterministic: the same sweep places the same boats.
    assert expand(spec, base)[1].scenario == big


def test_latin_hypercube_hits_every_stratum_once_and_is_seeded():
    axes = [{"path": "gains.barrier.alpha_per_s", "low": 0.1, "high": 1.1},
            {"path": "seed", "low": 0, "high": 1000, "integer": True}]
    phases = {"set": {"duration_s": 5.0, "disturbance.random_phase": True}}  # else a seed axis changes nothing
    pts = expand(_spec(axes, mode="lhs", samples=10, seed=3, **phases), get_preset("paper"))
    alpha = np.array([p.values["gains.barrier.alpha_per_s"] for p in pts])
    assert sorted(np.floor((alpha - 0.1) / 0.1).astype(int)) == list(range(10))
    assert all(isinstance(p.scenario.seed, int) for p in pts)
    again = expand(_spec(axes, mode="lhs", samples=10, seed=3, **phases), get_preset("paper"))
    assert [p.key for p in again] == [p.key for p in pts]
    other = expand(_spec(axes, mode="random", samples=10, seed=4, **phases), get_preset("paper"))
    assert [p.key for p in other] != [p.key for p in pts]


@pytest.mark.parametrize(("axes", "field", "text"), [
    ([{"path": "duration_s", "values": [5.0]}, {"path": "gains.barrier.alpha_per_s", "values": [0.5, -1.0]}],
     "axes.1", "gains.barrier.alpha_per_s"),
    ([{"path": "gains.nope.k", "values": [1.0]}], "axes.0", "no such field"),
    ([{"path": "stations.9.position", "values": [[1.0, 1.0]]}], "axes.0", "no element 9"),
    ([{"path": "stations.0.position", "values": [[500.0, 50.0]]}], "axes.0", "not in the water"),
    ([{"path": "vehicles.count", "values": [0]}], "axes.0", "whole numbers"),
    ([{"path": "seed", "low": 1.0}], "axes.0", "low and high"),
])
def test_invalid_sweeps_name_the_axis(axes, field, text):
    with pytest.raises(SweepError) as err:
        expand(_spec(axes), get_preset("paper"))
    assert err.value.field.startswith(field), err.value
    assert text in str(err.value)


def test_run_key_follows_the_scenario():
    a = get_preset("paper")
    b = a.model_copy(update={"seed": 1})
    assert run_key(a) == run_key(get_preset("paper")) != run_key(b)
    d = a.model_dump(mode="json")
    apply_path(d, "seed", 1)
    assert run_key(Scenario.model_validate(d)) == run_key(b)


def test_a_sweep_runs_stores_and_resumes(tmp_path):
    spec = _spec([{"path": "vehicles.count", "values": [2, 3]}, {"path": "battery.e_min_mv", "values": [3000.0]}])
    points = expand(spec, get_preset("paper"))
    with ThreadPoolExecutor(2) as pool:
        records = run_sweep(points, tmp_path, pool=pool)
    assert [r["status"] for r in records] == ["ok", "ok"]
    stamps = {p.key: (tmp_path / "runs" / p.key / "result.json").stat().st_mtime_ns for p in points}
    rows = result_rows(points, records)
    assert [r["n_vehicles"] for r in rows] == [2, 3] and all(r["survived"] for r in rows)
    parquet, csv = write_table(rows, tmp_path)
    import pyarrow.parquet as pq

    table = pq.read_table(parquet)
    assert table.num_rows == 2 and "availability" in table.column_names
    assert csv.read_text().splitlines()[0].startswith('"index","key","status","vehicles.count"')
    calls = []
    with ThreadPoolExecutor(1) as pool:
        again = run_sweep(points, tmp_path, pool=pool, on_result=lambda prog, rec: calls.append(prog.skipped))
    assert [r["metrics"] for r in again] == [r["metrics"] for r in records]
    assert calls == [2]  # nothing re-ran
    assert stamps == {p.key: (tmp_path / "runs" / p.key / "result.json").stat().st_mtime_ns for p in points}


def test_pareto_front_of_availability_against_boats():
    boats = np.array([2, 2, 3, 4, 4, 5])
    avail = np.array([0.5, 0.7, 0.6, 0.9, np.nan, 0.85])
    assert pareto_front(boats, avail).tolist() == [1, 3]


def test_a_failed_run_keeps_its_log_and_traceback_and_the_others_run(tmp_path):
    spec = _spec([{"path": "gains.control.k1", "values": [1.0, 1e6]}])  # 1e6: the closed loop blows up at once
    points = expand(spec, get_preset("paper"))
    with ThreadPoolExecutor(2) as pool:
        records = run_sweep(points, tmp_path, pool=pool, logs="failed")
    assert [r["status"] for r in records] == ["ok", "failed"]
    ok, bad = (tmp_path / "runs" / p.key for p in points)
    assert (ok / "summary.json").exists() and not (ok / "run.mcap").exists()
    assert "non-finite state" in (bad / "error.txt").read_text()
    from rsv_engine.log.logfile import log_info

    assert log_info(bad / "run.mcap")["t_end_s"] < 1.0  # the re-run with the recorder, up to the failure
    rows = result_rows(points, records)
    assert rows[1]["status"] == "failed" and "non-finite" in rows[1]["error"]
    assert rows[1]["availability"] is not None  # the metrics over the time reached


def test_base_from_a_file_relative_to_the_sweep_and_inline(tmp_path):
    from rsv_engine.sweep.run import resolve_base

    (tmp_path / "base.json").write_text(get_preset("harbour").model_dump_json())
    spec = parse_sweep({"base": {"file": "base.json"}, "axes": [{"path": "seed", "values": [0]}]})
    assert resolve_base(spec, base_dir=tmp_path) == get_preset("harbour")
    axes = [{"path": "seed", "values": [0]}]
    inline = parse_sweep({"base": {"scenario": {"region": [[0, 0], [1, 0]]}}, "axes": axes})
    with pytest.raises(SweepError) as err:
        resolve_base(inline)
    assert err.value.field == "base.scenario"
    with pytest.raises(SweepError) as err:
        parse_sweep({"base": {"preset": "paper", "file": "x.json"}, "axes": [{"path": "seed", "values": [0]}]})
    assert "exactly one" in str(err.value)


def test_a_seed_axis_that_changes_nothing_is_refused():
    """Without random disturbance phases every seed gives the same run: refused, naming the axis (as
    `rsv run --seed` refuses it); with them, accepted."""
    axes = [{"path": "seed", "values": [0, 1]}]
    with pytest.raises(SweepError) as err:
        expand(_spec(axes), get_preset("paper"))
    assert err.value.field == "axes.0.path" and "random_phase" in err.value.message
    pts = expand(_spec(axes, set={"duration_s": 5.0, "disturbance.random_phase": True}), get_preset("paper"))
    assert len({p.key for p in pts}) == 2
