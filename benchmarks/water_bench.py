"""Real waters: the cost of paths + keep-in/keep-apart barriers, the archipelago's real-time factor, QP solves.

Run alone (`.venv/bin/python benchmarks/water_bench.py [--quick]`) or as the last section of engine_bench.py.
The overhead is the wall time spent in the water-specific parts of the step (guidance refresh: paths,
geodesic anchors, constraint planning; the per-step keep-in/keep-apart rows and solves; the separation and
violation monitors) relative to the rest of the step, measured in the same run: on the paper preset
(convex, no extra constraint active) it is what the feature costs a run that does not need it.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

from rsv_engine.mission.presets import get_preset  # noqa: E402
from rsv_engine.sim.simulation import Simulation  # noqa: E402


def _timed(obj: Any, name: str, acc: list[float]) -> None:
    fn: Callable[..., Any] = getattr(obj, name)

    def wrapper(*a: Any, **k: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return fn(*a, **k)
        finally:
            acc[0] += time.perf_counter() - t0

    setattr(obj, name, wrapper)


def measure(name: str, sim_s: float) -> dict[str, float | str]:
    sim = Simulation(get_preset(name).model_copy(update={"duration_s": sim_s}))
    acc = [0.0]
    for attr in ("_refresh_guidance", "_safety_alerts", "_record_violations"):
        _timed(sim, attr, acc)
    for attr in ("rows", "solve"):
        _timed(sim.safety, attr, acc)
    t0 = time.perf_counter()
    sim.run()
    wall = time.perf_counter() - t0
    steps = max(sim.step_index, 1)
    return {"case": name, "n": sim.n, "sim_s": sim_s, "rtf": sim_s / wall,
            "overhead_pct": 100.0 * acc[0] / max(wall - acc[0], 1e-9),
            "qp_per_step": sim.safety.qp_solves / steps}


def water_table(quick: bool = False) -> list[dict[str, float | str]]:
    return [measure("paper", 30.0 if quick else 100.0), measure("harbour", 20.0 if quick else 60.0),
            measure("archipelago", 10.0 if quick else 60.0)]


def print_table(rows: list[dict[str, float | str]]) -> None:
    print("real waters (paths + keep-in/keep-apart barriers):")
    print(f"{'case':14s} {'N':>4s} {'sim s':>6s} {'real-time x':>12s} {'overhead %':>11s} {'QP solves/step':>15s}")
    for r in rows:
        print(f"{r['case']!s:14s} {r['n']:4d} {r['sim_s']:6.1f} {r['rtf']:12.1f} {r['overhead_pct']:11.1f} "
              f"{r['qp_per_step']:15.3f}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true")
    print_table(water_table(ap.parse_args().quick))
