"""Engine speed: real-time factor of the numpy and the compiled step for N = 6 ... 1000, and the CVT step.

Run: `make bench` or `.venv/bin/python benchmarks/engine_bench.py [--quick]`. Prints tables; asserts nothing
(these machines are noisy: the two engines run interleaved per case, `time_pair`; compare ratios measured in
one run).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core, as the targets are stated
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from rsv_engine.coverage.cvt import partition  # noqa: E402
from rsv_engine.mission.presets import get_preset, random_fleet  # noqa: E402
from rsv_engine.sim.simulation import Simulation  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))


def cvt_ms(sim: Simulation) -> float:
    """Median ms of the CVT partition of `sim`'s active boats where they are (5 repetitions)."""
    p = sim.positions[sim.active]
    reps = []
    for _ in range(5):
        t1 = time.perf_counter()
        partition(p, sim._region, sim.density)
        reps.append(time.perf_counter() - t1)
    return float(np.median(reps)) * 1e3


def time_pair(scenario, sim_s: float, chunks: int = 8) -> dict[str, dict]:
    """Both engines on one scenario, interleaved: after a 1 s warm-up each, `chunks` slices of sim_s / chunks
    alternately, numpy then compiled, the wall times summed per engine. On a shared machine the load drifts
    over a case's seconds; interleaving gives both engines the same conditions, so their ratio is not skewed
    by when each ran. Per engine: wall seconds per simulated second, the share of steps taken by the numpy
    step (the compiled engine's fallback: dock queues) and the boats' QP solves per step."""
    sims = {e: Simulation(scenario.model_copy(update={"duration_s": sim_s + 1.0, "engine": e}))
            for e in ("numpy", "compiled")}
    for sim in sims.values():
        sim.run(until_s=1.0)
    start = {e: (sim.step_index, sim._numpy_steps, sim.safety.qp_solves) for e, sim in sims.items()}
    wall = dict.fromkeys(sims, 0.0)
    steps = round(sim_s / scenario.dt_s)
    for k in range(1, chunks + 1):
        for e, sim in sims.items():
            target = start[e][0] + steps * k // chunks
            t0 = time.perf_counter()
            # run()'s loop without its summary() at the end of every slice (that would be timed `chunks` times)
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                while sim.step_index < target:
                    sim.advance(min(100, target - sim.step_index))
            wall[e] += time.perf_counter() - t0
    out = {}
    for e, sim in sims.items():
        steps = max(1, sim.step_index - start[e][0])
        out[e] = {"wall_per_sim_s": wall[e] / sim_s, "numpy_share": (sim._numpy_steps - start[e][1]) / steps,
                  "qp_per_step": (sim.safety.qp_solves - start[e][2]) / steps, "sim": sim}
    return out


def engine_cases(quick: bool = False) -> list[tuple[str, object, float]]:
    cases = [("paper (N=6)", get_preset("paper"), 30.0 if quick else 60.0)]
    for n, sim_s in [(50, 10.0), (200, 5.0), (1000, 2.0 if quick else 4.0)]:
        for mixture in (False, True):
            cases.append((f"N={n} {'gauss-mix' if mixture else 'uniform'}", random_fleet(n, seed=1, mixture=mixture),
                          sim_s / (2 if quick else 1)))
    return cases


def engine_table(quick: bool = False) -> list[dict]:
    """Both engines on every case, interleaved in the same run (`time_pair`; compare the ratio, not the times)."""
    from rsv_engine.sim import compiled

    compiled.warm_up()  # loads the kernel from numba's cache (filled by `make install`), else compiles it
    rows = []
    for label, sc, sim_s in engine_cases(quick):
        r = {"case": label, "sim_s": sim_s}
        pair = time_pair(sc, sim_s)
        for engine, m in pair.items():
            per_s = m["wall_per_sim_s"]
            r[engine] = {"wall_per_sim_s": per_s, "rtf": 1.0 / per_s, "step_ms": per_s * sc.dt_s * 1e3,
                         "numpy_share": m["numpy_share"], "qp_per_step": m["qp_per_step"]}
        r["cvt_ms"] = cvt_ms(pair["compiled"]["sim"])
        r["ratio"] = r["numpy"]["wall_per_sim_s"] / r["compiled"]["wall_per_sim_s"]
        rows.append(r)
    return rows


def print_engine_table(rows: list[dict]) -> None:
    # "np steps": share of the compiled run's steps that fell back to the numpy step; "QP/step": boats' QPs.
    print(f"{'case':20s} {'sim s':>6s} | {'numpy x RT':>10s} {'step ms':>8s} | {'compiled x RT':>13s} {'step ms':>8s} "
          f"| {'ratio':>6s} {'CVT ms':>7s} | {'np steps':>8s} {'QP/step':>7s}")
    for r in rows:
        a, b = r["numpy"], r["compiled"]
        print(f"{r['case']:20s} {r['sim_s']:6.1f} | {a['rtf']:10.1f} {a['step_ms']:8.3f} | {b['rtf']:13.1f} "
              f"{b['step_ms']:8.3f} | {r['ratio']:5.1f}x {r['cvt_ms']:7.2f} | {100 * b.get('numpy_share', 0.0):7.1f}% "
              f"{b.get('qp_per_step', 0.0):7.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="shorter runs")
    args = ap.parse_args()
    print(f"numpy {np.__version__}, {os.cpu_count()} cores, OMP_NUM_THREADS={os.environ['OMP_NUM_THREADS']}, "
          f"NUMBA_NUM_THREADS={os.environ['NUMBA_NUM_THREADS']}, load average {os.getloadavg()[0]:.1f}")
    print()
    print("control step: the numpy reference vs the compiled step (x RT: simulated s per wall s)")
    print_engine_table(engine_table(args.quick))
    from water_bench import print_table, water_table  # real waters: own module, own section

    print()
    print_table(water_table(args.quick))
    try:
        from coverage_bench import coverage_table
    except ImportError:
        return
    print()
    print("coverage step alone vs a bare shapely voronoi + clip + centroid on the same points:")
    rows = coverage_table()
    keys = list(rows[0].keys())
    print("  ".join(f"{k:>14s}" for k in keys))
    for r in rows:
        print("  ".join(f"{v:>14.3f}" if isinstance(v, float) else f"{v!s:>14s}" for v in r.values()))


if __name__ == "__main__":
    main()
