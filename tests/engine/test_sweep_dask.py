"""`rsv sweep` on real Dask: a `dask scheduler` + two `dask worker` processes on 127.0.0.1, a sweep killed half-way
and resumed on the embedded LocalCluster without redoing the finished runs; exit 2 naming the axis."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.rsv_testing import free_port, wait_for

BIN = Path(sys.executable).parent
RSV = [sys.executable, "-m", "rsv_engine.cli"]
ENV = {**os.environ, "PYTHONWARNINGS": "ignore", "RSV_DASK_SCHEDULER": ""}


def _spawn(args: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen(args, stdout=log.open("wb"), stderr=subprocess.STDOUT, start_new_session=True, env=ENV)


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    logs = tmp_path_factory.mktemp("dask")
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = [_spawn([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                     "--no-dashboard", "--dashboard-address", "127.0.0.1:0"], logs / "scheduler.log")]
    try:
        for k in range(2):
            procs.append(_spawn([str(BIN / "dask"), "worker", address, "--host", "127.0.0.1", "--nthreads", "1",
                                 "--nworkers", "1", "--no-dashboard", "--dashboard-address", "127.0.0.1:0",
                                 "--name", f"w{k}"], logs / f"worker{k}.log"))
        from distributed import Client

        with Client(address, timeout="30s") as client:
            wait_for(lambda: len(client.scheduler_info()["workers"]) == 2, timeout=60, what="two dask workers")
        yield address
    finally:
        for p in reversed(procs):
            _stop(p)


def _sweep_file(tmp_path: Path, axes: list[dict]) -> Path:
    path = tmp_path / "sweep.json"
    path.write_text(json.dumps({"name": "resume", "base": {"preset": "paper"},
                                "set": {"duration_s": 6.0, "disturbance.random_phase": True},
                                "axes": axes}))
    return path


def test_a_sweep_on_a_dask_cluster_is_killed_and_resumes_without_redoing_runs(dask_cluster, tmp_path):
    sweep = _sweep_file(tmp_path, [{"path": "vehicles.count", "values": [2, 3]}, {"path": "seed", "values": [0, 1]}])
    out = tmp_path / "out"
    first = subprocess.Popen([*RSV, "sweep", str(sweep), "--out", str(out), "--scheduler", dask_cluster,
                              "--logs", "all"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=ENV)
    try:
        wait_for(lambda: len(list(out.glob("runs/*/result.json"))) >= 1 or first.poll() is not None,
                 timeout=120, what="a finished run")
    finally:
        first.kill()
        first.wait(10)
    done = {p.parent.name: p.stat().st_mtime_ns for p in out.glob("runs/*/result.json")}
    assert done, first.stderr.read().decode()[-2000:]
    workers = {json.loads((out / "runs" / k / "result.json").read_text())["worker"] for k in done}
    assert all(str(first.pid) not in w for w in workers)  # computed on the cluster's processes
    time.sleep(0.05)
    # Resume on the embedded LocalCluster (the default path) with one worker.
    second = subprocess.run([*RSV, "sweep", str(sweep), "--out", str(out), "--workers", "1"],
                            capture_output=True, text=True, timeout=300, env=ENV)
    assert second.returncode == 0, second.stderr[-3000:]
    assert "4 runs (0 failed)" in second.stdout
    for key, mtime in done.items():  # the runs finished before the kill were not redone
        assert (out / "runs" / key / "result.json").stat().st_mtime_ns == mtime
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert len(rows) == 4 and {r["status"] for r in rows} == {"ok"}
    assert sorted(int(r["n_vehicles"]) for r in rows) == [2, 2, 3, 3]
    for r in rows:
        summary = json.loads((out / "runs" / r["key"] / "summary.json").read_text())
        assert float(r["availability"]) == pytest.approx(summary["metrics"]["availability"])
    assert all((out / "runs" / k / "run.mcap").stat().st_size > 0 for k in done)  # --logs all (first pass)
    new = [r["key"] for r in rows if r["key"] not in done]
    assert new and not any((out / "runs" / k / "run.mcap").exists() for k in new)  # default: failed only
    plots = sorted(p.name for p in (out / "plots").glob("*.png"))
    assert "pareto_availability_boats.png" in plots and "heatmap_vehicles_count_seed.png" in plots
    import pyarrow.parquet as pq

    assert pq.read_table(out / "results.parquet").num_rows == 4


def test_an_invalid_axis_exits_2_naming_it(tmp_path):
    sweep = _sweep_file(tmp_path, [{"path": "battery.e_min_mv", "values": [3000.0, 5000.0]}])
    proc = subprocess.run([*RSV, "sweep", str(sweep), "--out", str(tmp_path / "o")], capture_output=True,
                          text=True, timeout=120, env=ENV)
    assert proc.returncode == 2
    line = proc.stderr.strip().splitlines()[-1]
    assert "axes.0: battery.e_min_mv = 5000.0" in line and "e_min_mv must be below e_max_mv" in line, line
    assert not (tmp_path / "o" / "runs").exists()


def test_plan_docks_on_the_cluster_beats_the_papers_left_edge_docks(dask_cluster, tmp_path):
    """Budget: 6 docks (12 coordinates), popsize 1, maxiter 1 -> 24 candidates + the paper's layout, 5 s each.

    The paper's fleet starts 21 mV above its reserve (3545 mV): with the docks on the left edge most boats must
    return at once (availability 0.32); docks nearer the boats keep them covering.
    """
    from rsv_engine.mission.presets import get_preset
    from rsv_engine.mission.scenario import Scenario

    paper = get_preset("paper")
    low = paper.model_copy(update={"vehicles": [v.model_copy(update={"energy_mv": 3545.0}) for v in paper.vehicles],
                                   "duration_s": 5.0})
    scenario = tmp_path / "low.json"
    scenario.write_text(low.model_dump_json())
    out = tmp_path / "plan"
    proc = subprocess.run([*RSV, "plan-docks", "--scenario", str(scenario), "--docks", "6", "--objective",
                           "availability", "--popsize", "1", "--maxiter", "1", "--out", str(out),
                           "--scheduler", dask_cluster], capture_output=True, text=True, timeout=300, env=ENV)
    assert proc.returncode == 0, proc.stderr[-3000:]
    plan = json.loads((out / "plan.json").read_text())
    assert plan["baseline"] == pytest.approx(0.320667, abs=0.02)  # the paper's docks, its own boat assignment
    assert plan["best"] > plan["baseline"] + 0.2, plan
    assert plan["n_evaluations"] == 25
    best = Scenario.model_validate_json((out / "best_scenario.json").read_text())
    assert len(best.stations) == 6 and best.duration_s == 5.0  # valid: every dock in the water, clearance kept
    assert (out / "convergence.png").read_bytes()[:4] == b"\x89PNG"


def test_plan_docks_bad_options_exit_2(tmp_path):
    proc = subprocess.run([*RSV, "plan-docks", "--preset", "paper", "--docks", "6", "--fleet", "9:3",
                           "--out", str(tmp_path)], capture_output=True, text=True, timeout=120, env=ENV)
    assert proc.returncode == 2 and "--fleet 9:3" in proc.stderr
