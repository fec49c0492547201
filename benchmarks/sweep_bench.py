"""Sweep throughput on Dask: runs per minute with 1 and 2 worker processes, and the per-run overhead of going
through the sweep (scenario JSON, task, result transfer, storing) against the same scenario run in-process.

Run: `.venv/bin/python benchmarks/sweep_bench.py` (64 runs of the paper preset cut to 120 s, the issue's
target: >= 1.7x from 1 to 2 workers on 2 cores, overhead <= 10 %), or `--runs 16 --duration 60` on a busy
machine. Each sweep writes into a fresh temporary directory (nothing resumes) with `--logs none`. Prints a
table; asserts nothing (compare ratios measured in one run).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from rsv_engine.mission.presets import get_preset  # noqa: E402
from rsv_engine.sim.simulation import Simulation  # noqa: E402
from rsv_engine.sweep.cluster import dask_client  # noqa: E402
from rsv_engine.sweep.run import expand, parse_sweep, run_sweep  # noqa: E402


def sweep_points(n_runs: int, duration_s: float):
    spec = parse_sweep({"name": "bench", "base": {"preset": "paper"}, "set": {"duration_s": duration_s},
                        "axes": [{"path": "seed", "values": list(range(n_runs))}]})
    return expand(spec, get_preset("paper"))


def in_process(duration_s: float, reps: int) -> float:
    """Median wall seconds of one run in this process (no recorder), after a warm-up run."""
    sc = get_preset("paper").model_copy(update={"duration_s": duration_s})
    Simulation(sc.model_copy(update={"duration_s": min(duration_s, 5.0)})).run()  # imports, caches
    walls = []
    for k in range(reps):
        t0 = time.perf_counter()
        Simulation(sc.model_copy(update={"seed": k})).run()
        walls.append(time.perf_counter() - t0)
    return statistics.median(walls)


def on_dask(points, workers: int) -> tuple[float, float, float]:
    """(wall s of the sweep after the cluster is up, median in-worker wall s per run, cluster start-up s)."""
    t0 = time.perf_counter()
    with dask_client(None, workers=workers) as client:
        client.wait_for_workers(workers, timeout=120)
        client.submit(sum, [1, 2]).result()  # the first task pays the worker's imports of distributed
        client.run(lambda: __import__("rsv_engine.sweep.run") and __import__("rsv_engine.sim.simulation"))
        up = time.perf_counter() - t0
        with tempfile.TemporaryDirectory(prefix="rsv-sweep-bench-") as tmp:
            t1 = time.perf_counter()
            records = run_sweep(points, Path(tmp), pool=client, logs="none")
            wall = time.perf_counter() - t1
    bad = [r for r in records if r.get("status") != "ok"]
    if bad:
        raise SystemExit(f"{len(bad)} runs failed: {bad[0].get('error')}")
    return wall, statistics.median(r["wall_s"] for r in records), up


def _one_run(scenario_json: str) -> float:
    """Wall seconds of one run of `scenario_json` here (in this process or on a Dask worker)."""
    from rsv_engine.mission.scenario import Scenario

    sc = Scenario.model_validate_json(scenario_json)
    t0 = time.perf_counter()
    Simulation(sc).run()
    return time.perf_counter() - t0


def paired_worker_vs_in_process(duration_s: float, pairs: int) -> tuple[float, float]:
    """(median in-process s, median in-worker s) of the same run, alternating here and on a one-worker cluster.

    The machine's speed drifts (the in-process reference moved 0.67 -> 0.81 s within one run of this script on a
    quiet machine), so a before/after reference can be off by more than the effect measured; pairs taken in
    turns share the drift (while one runs, the other side idles)."""
    js = get_preset("paper").model_copy(update={"duration_s": duration_s}).model_dump_json()
    _one_run(js)
    here, there = [], []
    with dask_client(None, workers=1) as client:
        client.submit(_one_run, js, pure=False).result()  # worker imports and numba cache
        for _ in range(pairs):
            here.append(_one_run(js))
            there.append(client.submit(_one_run, js, pure=False).result())
    return statistics.median(here), statistics.median(there)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=64)
    ap.add_argument("--duration", type=float, default=120.0, help="simulated seconds per run")
    ap.add_argument("--reps", type=int, default=3, help="in-process reference runs")
    ap.add_argument("--pairs", type=int, default=8, help="in-process / in-worker pairs taken in turns")
    args = ap.parse_args()
    points = sweep_points(args.runs, args.duration)
    print(f"{args.runs} runs of the paper preset cut to {args.duration:g} s; {os.cpu_count()} cores; "
          f"load average {os.getloadavg()[0]:.1f} at start", flush=True)
    ref = in_process(args.duration, args.reps)
    print(f"in-process: {ref:.2f} s per run (median of {args.reps})", flush=True)
    rows = []
    for w in (1, 2):
        wall, per_run, up = on_dask(points, w)
        rows.append((w, wall, per_run, up))
        print(f"  {w} worker(s): {wall:.1f} s", flush=True)
    after = in_process(args.duration, args.reps)
    print(f"in-process again: {after:.2f} s per run (the load changes: the reference is their mean)", flush=True)
    ref = (ref + after) / 2
    w1 = rows[0][1]
    print()
    print(f"{'workers':>7} {'wall s':>8} {'runs/min':>9} {'scaling':>8} {'per-run s':>10} {'in-worker s':>12} "
          f"{'vs in-process':>14} {'vs in-worker':>13} {'cluster up s':>13}")
    for w, wall, per_run, up in rows:
        rpm = args.runs / wall * 60
        # Per-run cost through the sweep = wall x workers / runs (what a core spends per run), vs in-process.
        cost = wall * w / args.runs
        print(f"{w:>7} {wall:>8.1f} {rpm:>9.1f} {w1 / wall:>7.2f}x {cost:>10.2f} {per_run:>12.2f} "
              f"{cost / ref - 1:>+13.1%} {cost / per_run - 1:>+12.1%} {up:>13.1f}")
    print("\nper-run s = wall x workers / runs (core time per run through the sweep); in-worker s = the run's own "
          "wall time in its worker (median);\nvs in-process: against the same scenario run here before the sweeps; "
          "vs in-worker: the sweep machinery alone (scheduling, transfer, storing), same conditions.")
    ip, iw = paired_worker_vs_in_process(args.duration, args.pairs)
    print(f"\npaired, in turns ({args.pairs} pairs): in-process {ip:.2f} s, on a Dask worker {iw:.2f} s per run "
          f"({iw / ip - 1:+.1%}); the per-run overhead of a sweep is this plus 'vs in-worker' above")
    print(f"\nload average {os.getloadavg()[0]:.1f} at the end (other processes share these cores)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
