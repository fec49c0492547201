"""Cost of the MCAP run log: the paper preset with and without `McapRecorder`, and the log's size."""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

from rsv_engine.presets import get_preset
from rsv_engine.recorder import McapRecorder
from rsv_engine.simulation import Simulation

__all__ = ["main", "measure"]

TARGET_RATIO = 1.15  # issue #3: the recorder adds under 15% to the run time


HOOKS = ("on_start", "on_step", "on_coverage", "on_event", "on_edit", "on_finish")


class _TimedRecorder(McapRecorder):
    """The recorder with the CPU time spent in its hooks added up (the part of a run that is logging)."""

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        self.cpu_s = 0.0
        for name in HOOKS:
            hook = getattr(self, name)

            def timed(*args: Any, _hook: Any = hook) -> None:
                t0 = time.process_time()
                _hook(*args)
                self.cpu_s += time.process_time() - t0

            setattr(self, name, timed)


def _run(duration_s: float, log_path: Path | None) -> tuple[float, float, float]:
    """(wall s, CPU s, CPU s inside the recorder's hooks) of one run."""
    scenario = get_preset("paper").model_copy(update={"duration_s": duration_s})
    recorder = _TimedRecorder(log_path) if log_path is not None else None
    sim = Simulation(scenario, observers=[recorder] if recorder is not None else [])
    wall0, cpu0 = time.perf_counter(), time.process_time()
    sim.run()
    return time.perf_counter() - wall0, time.process_time() - cpu0, recorder.cpu_s if recorder else 0.0


def measure(duration_s: float = 120.0, repeat: int = 3) -> dict[str, Any]:
    """Interleaved runs (off, on, off, on, ...); the ratios compare the fastest of each, which is the least
    disturbed by other load on the machine. `ratio_in_run` is the run's CPU over its CPU less the recorder's
    hooks, within each recorded run: it does not depend on how two separate runs were disturbed."""
    runs: dict[str, list[tuple[float, float, float]]] = {"off": [], "on": []}
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "run.mcap"
        for _ in range(repeat):
            runs["off"].append(_run(duration_s, None))
            runs["on"].append(_run(duration_s, log))
        size = log.stat().st_size
    best = {k: (min(r[0] for r in v), min(r[1] for r in v)) for k, v in runs.items()}
    in_run = [cpu / (cpu - rec) for _, cpu, rec in runs["on"]]
    return {
        "preset": "paper",
        "duration_s": duration_s,
        "repeat": repeat,
        "wall_s": {k: [round(r[0], 3) for r in v] for k, v in runs.items()},
        "cpu_s": {k: [round(r[1], 3) for r in v] for k, v in runs.items()},
        "recorder_cpu_s": [round(r[2], 3) for r in runs["on"]],
        "ratio_in_run": round(min(in_run), 4),
        "ratio_wall": round(best["on"][0] / best["off"][0], 4),
        "ratio_cpu": round(best["on"][1] / best["off"][1], 4),
        "log_bytes": size,
        "mb_per_sim_minute": round(size / 1e6 / (duration_s / 60.0), 3),
        "target_ratio": TARGET_RATIO,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--duration", type=float, default=120.0, help="simulated seconds per run (default 120)")
    parser.add_argument("--repeat", type=int, default=3, help="runs with and without the recorder (default 3)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    args = parser.parse_args()
    r = measure(args.duration, args.repeat)
    if args.json:
        print(json.dumps(r, indent=2))
        return
    print(f"paper preset, {r['duration_s']:g} s simulated, best of {r['repeat']} interleaved runs")
    print(f"  without recorder: wall {min(r['wall_s']['off']):.3f} s, cpu {min(r['cpu_s']['off']):.3f} s")
    print(f"  with recorder:    wall {min(r['wall_s']['on']):.3f} s, cpu {min(r['cpu_s']['on']):.3f} s")
    ok = "OK" if r["ratio_in_run"] < TARGET_RATIO else "over target"
    print(f"  ratio between runs: wall {r['ratio_wall']:.3f}, cpu {r['ratio_cpu']:.3f}")
    print(
        f"  ratio within a run (CPU / CPU less the recorder's hooks): {r['ratio_in_run']:.3f} "
        f"(target < {TARGET_RATIO}: {ok})"
    )
    print(f"  log: {r['log_bytes'] / 1e6:.2f} MB, {r['mb_per_sim_minute']:.3f} MB per simulated minute")


if __name__ == "__main__":
    main()
