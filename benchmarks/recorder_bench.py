"""Cost of the MCAP run log: the paper preset with and without `McapRecorder`, and the log's size per simulated
minute for the paper preset and for 200 boats (targets: <= 0.6 MB and <= 20 MB).

The same rounds also run two partial recorders, to show what any recorder of these topics at these rates
pays before it encodes a byte: `samples only` takes the fleet samples out of the simulation on the
recorder's schedule and drops them (Simulation's sampling protocol), `capture only` runs the recorder's hooks
as they are (the queue of snapshots) but drops the queue instead of encoding it and opens no file. The zstd
line is the CPU of compressing the chunks of one recorded run again, at the recorder's level; the budget
line sets it against what the target allows (5 % of a run without recorder) and against one memory copy of
the run's uncompressed messages.

The size is the marginal rate (bytes added per simulated minute between two run lengths), so the fixed part of
a log (schemas, metadata, summary; ~60 kB) does not count against short runs.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import zstandard
from mcap.records import Chunk
from mcap.stream_reader import StreamReader

from rsv_engine.log.recorder import McapRecorder, zstd_level_for
from rsv_engine.mission.presets import get_preset, random_fleet
from rsv_engine.sim.simulation import Simulation

__all__ = ["main", "measure"]

TARGET_RATIO = 1.05  # the recorder adds under 5% to the run time
BUDGET_MS_PER_SIM_S = 0.6  # CPU of the recorder per simulated second, compiled paper preset
TARGET_WALL_RATIO = 1.10  # a run's wall time with the recorder (encoding and zstd on the writer thread)
TARGET_MB_PER_MIN = {"paper": 0.6, "200 boats": 20.0}
HOOKS = ("on_start", "on_step", "on_coverage", "on_event", "on_edit", "on_finish")


class _TimedRecorder(McapRecorder):
    """The recorder with the CPU time spent in its hooks added up (the part of a run that is logging)."""

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        self.cpu_s = 0.0
        for name in HOOKS:
            hook = getattr(self, name)

            def timed(*args: Any, _hook: Any = hook) -> None:
                t0 = time.thread_time()  # the simulation thread's (the writer thread's CPU is not in it)
                _hook(*args)
                self.cpu_s += time.thread_time() - t0

            setattr(self, name, timed)


class _NoFile:
    """Stands for the MCAP writer of the partial recorders: nothing is written."""

    def flush(self) -> None:
        pass

    def finish(self) -> None:
        pass


class _CaptureOnly(McapRecorder):
    """The recorder's hooks as they are (the snapshots queued), the queue dropped where it would be encoded,
    no file: the part of the recorder's cost that is taking the snapshots."""

    def _open(self, sim: Any) -> None:
        self._writer = _NoFile()  # type: ignore[assignment]
        self._last_fleet_t = t0 = sim.t_s
        self._next_fleet = math.floor(t0 * self.fleet_rate_hz + 1e-6) + 1
        self._next_scene = math.floor(t0 * self.scene_rate_hz + 1e-6) + 1

    def _drain(self) -> None:
        self._pending.clear()


class _SamplesOnly(_CaptureOnly):
    """The recorder's sample schedule, the samples taken out of the simulation and dropped: the cost of
    Simulation's sampling protocol alone (no hook does anything else)."""

    def on_samples(self, sim: Any, steps: list[int], cols: Any, modes: Any) -> None:
        t = steps[-1] * sim.dt_s
        self._next_fleet = math.floor(t * self.fleet_rate_hz + 1e-6) + 1
        self._next_scene = math.floor(t * self.scene_rate_hz + 1e-6) + 1

    def on_step(self, sim: Any) -> None:
        pass

    def on_coverage(self, sim: Any, partition: Any) -> None:
        pass


_KINDS = {"off": None, "samples": _SamplesOnly, "capture": _CaptureOnly, "on": McapRecorder}


def _chunk_costs(log: Path, level: int, repeats: int = 5) -> tuple[float, int, float]:
    """(CPU s of compressing again at `level`, their raw bytes, CPU s of copying them once) for the chunks of
    the MCAP file `log`, each time the best of `repeats`."""
    dctx = zstandard.ZstdDecompressor()
    with log.open("rb") as f:
        chunks = [dctx.decompress(r.data, max_output_size=r.uncompressed_size)
                  for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    zstd_s = copy_s = math.inf
    for _ in range(repeats):
        t0 = time.process_time()
        for data in chunks:
            zstandard.ZstdCompressor(level=level).compress(data)
        t1 = time.process_time()
        for data in chunks:
            bytearray(data)  # one memcpy of the chunk
        t2 = time.process_time()
        zstd_s, copy_s = min(zstd_s, t1 - t0), min(copy_s, t2 - t1)
    return zstd_s, sum(map(len, chunks)), copy_s


def _run(duration_s: float, log_path: Path | None, engine: str, *, timed: bool = False,
         kind: str = "on") -> tuple[float, float, float]:
    """(wall s, CPU s, CPU s inside the recorder's hooks: only `timed`, else 0) of one run; `kind` a key of
    _KINDS (with a log_path: "on", or a partial recorder, which writes no file)."""
    scenario = get_preset("paper").model_copy(update={"duration_s": duration_s, "engine": engine})
    recorder = (None if log_path is None else _TimedRecorder(log_path) if timed
                else _KINDS[kind](log_path))  # type: ignore[misc]
    sim = Simulation(scenario, observers=[recorder] if recorder is not None else [])
    wall0, cpu0 = time.perf_counter(), time.process_time()
    sim.run()
    return time.perf_counter() - wall0, time.process_time() - cpu0, getattr(recorder, "cpu_s", 0.0)


def measure(duration_s: float = 120.0, pairs: int = 10, seed: int = 0, engine: str = "compiled") -> dict[str, Any]:
    """`pairs` back-to-back pairs of runs, one without and one with the recorder, in random order (each pair
    with a run of each partial recorder among them, in the same random order: `ratio_samples_only`,
    `ratio_capture_only`).

    Other load on a shared machine comes in bursts, so the two runs of a pair see about the same machine:
    the median of the per-pair CPU ratios is the estimate (`ratio`), with its quartiles. The recorded runs
    of the pairs use the plain recorder; the CPU in its hooks is taken in `pairs // 2` more runs whose hooks
    are timed (the timing itself would add ~1 us a hook call to the ratio). `ratio_in_run` is, within those,
    CPU over CPU less the hooks (it misses what the recorder costs the simulation indirectly: the samples'
    plumbing, the caches).
    """
    rng = random.Random(seed)
    runs: dict[str, list[tuple[float, float, float]]] = {kind: [] for kind in _KINDS}
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "run.mcap"
        for kind in _KINDS:  # warm-up: imports, caches, the schema cache
            _run(min(duration_s, 5.0), None if kind == "off" else log, engine, kind=kind)
        for _ in range(pairs):
            order = list(_KINDS)
            rng.shuffle(order)
            for kind in order:
                runs[kind].append(_run(duration_s, None if kind == "off" else log, engine, kind=kind))
        size = log.stat().st_size
        zstd_s, raw_bytes, copy_s = _chunk_costs(log, zstd_level_for(len(get_preset("paper").vehicles)))
        timed = [_run(duration_s, log, engine, timed=True) for _ in range(max(1, pairs // 2))]
    off, on = runs["off"], runs["on"]
    ratios = sorted(b[1] / a[1] for a, b in zip(off, on, strict=True))
    wall_ratios = sorted(b[0] / a[0] for a, b in zip(off, on, strict=True))
    added_ms = sorted(1e3 * (b[1] - a[1]) / duration_s for a, b in zip(off, on, strict=True))
    floors = {kind: round(statistics.median(b[1] / a[1] for a, b in zip(off, runs[kind], strict=True)), 4)
              for kind in ("samples", "capture")}
    q = statistics.quantiles(ratios, n=4) if len(ratios) >= 2 else [ratios[0]] * 3
    return {
        "preset": "paper",
        "engine": engine,
        "duration_s": duration_s,
        "pairs": pairs,
        "cpu_s_off": [round(r[1], 3) for r in off],
        "cpu_s_on": [round(r[1], 3) for r in on],
        "recorder_cpu_s": [round(r[2], 3) for r in timed],
        "ratio": round(statistics.median(ratios), 4),
        "wall_ratio": round(statistics.median(wall_ratios), 4),
        "added_cpu_ms_per_sim_s": round(statistics.median(added_ms), 4),
        "ratio_quartiles": [round(q[0], 4), round(q[2], 4)],
        "ratio_in_run": round(statistics.median(c / (c - rec) for _, c, rec in timed), 4),
        "ratio_samples_only": floors["samples"],
        "ratio_capture_only": floors["capture"],
        "zstd_cpu_s": round(zstd_s, 4),
        "zstd_fraction": round(zstd_s / statistics.median(r[1] for r in off), 4),
        # what the target leaves: 5 % of a run without recorder, and the run's uncompressed messages
        "budget_cpu_s": round((TARGET_RATIO - 1.0) * statistics.median(r[1] for r in off), 4),
        "raw_bytes": raw_bytes,
        "copy_cpu_s": round(copy_s, 5),
        "log_bytes": size,
        "mb_per_sim_minute": round(size / 1e6 / (duration_s / 60.0), 3),
        "target_ratio": TARGET_RATIO,
    }


def log_rate(case: str, t1_s: float, t2_s: float) -> dict[str, Any]:
    """MB per simulated minute added between a t1_s and a t2_s run of `case` ("paper" or "200 boats")."""
    scenario = get_preset("paper") if case == "paper" else random_fleet(200, seed=1)
    sizes = []
    with tempfile.TemporaryDirectory() as tmp:
        for d in (t1_s, t2_s):
            path = Path(tmp) / f"{d:g}.mcap"
            Simulation(scenario.model_copy(update={"duration_s": d}), observers=[McapRecorder(path)]).run()
            sizes.append(path.stat().st_size)
    rate = (sizes[1] - sizes[0]) / 1e6 / ((t2_s - t1_s) / 60.0)
    return {"case": case, "t_s": [t1_s, t2_s], "bytes": sizes, "mb_per_sim_minute": round(rate, 3),
            "target": TARGET_MB_PER_MIN[case]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--duration", type=float, default=120.0, help="simulated seconds per run (default 120)")
    parser.add_argument("--pairs", type=int, default=10, help="pairs of runs without/with the recorder (default 10)")
    parser.add_argument("--engine", choices=("both", "compiled", "numpy"), default="both",
                        help="the control step (default: both, one after the other)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    parser.add_argument("--no-size", action="store_true", help="skip the log-size runs (paper 60/240 s, 200 boats)")
    args = parser.parse_args()
    engines = ("numpy", "compiled") if args.engine == "both" else (args.engine,)
    results = [measure(args.duration, args.pairs, engine=e) for e in engines]
    sizes = [] if args.no_size else [log_rate("paper", 60.0, 240.0), log_rate("200 boats", 5.0, 15.0)]
    if args.json:
        print(json.dumps({"runs": results, "log_rates": sizes}, indent=2))
        return
    for r in results:
        print(f"paper preset ({r['engine']} step), {r['duration_s']:g} s simulated, {r['pairs']} pairs of runs "
              f"(CPU time)")
        print(f"  without recorder: median {statistics.median(r['cpu_s_off']):.3f} s")
        print(
            f"  with recorder:    median {statistics.median(r['cpu_s_on']):.3f} s "
            f"(of which {statistics.median(r['recorder_cpu_s']):.3f} s in its hooks, timed runs)"
        )
        ok = "OK" if r["ratio"] < TARGET_RATIO else "over target"
        lo, hi = r["ratio_quartiles"]
        print(
            f"  ratio: {r['ratio']:.3f} (quartiles {lo:.3f} .. {hi:.3f}; target < {TARGET_RATIO}: {ok}); "
            f"within a run {r['ratio_in_run']:.3f}"
        )
        per_s = statistics.median(r["recorder_cpu_s"]) / r["duration_s"] * 1e3
        extra = (statistics.median(r["cpu_s_on"]) - statistics.median(r["cpu_s_off"])) / r["duration_s"] * 1e3
        print(f"  before encoding a byte: samples only x{r['ratio_samples_only']:.3f}, capture only (the hooks' "
              f"snapshots, no encoding, no file) x{r['ratio_capture_only']:.3f}; zstd of the run's chunks alone "
              f"{r['zstd_cpu_s'] * 1e3:.1f} ms = {100 * r['zstd_fraction']:.1f} % of a run without recorder")
        left = r["budget_cpu_s"] - r["zstd_cpu_s"]
        rest = (f"leaving {left * 1e3:.1f} ms to sample, encode and write" if left > 0
                else "more than all of it, leaving nothing to sample, encode and write")
        print(f"  the target's budget: {100 * (TARGET_RATIO - 1):.0f} % of a run is {r['budget_cpu_s'] * 1e3:.1f} ms; "
              f"zstd takes {r['zstd_cpu_s'] * 1e3:.1f} ms of it, {rest} {r['raw_bytes'] / 1e6:.2f} MB of messages "
              f"(copying them once: {r['copy_cpu_s'] * 1e3:.2f} ms)")
        print(f"  per simulated second: {per_s:.2f} ms of CPU in the recorder's hooks on the simulation's thread, "
              f"{extra:.2f} ms added in all threads (medians of the runs; the median of the pairs' differences "
              f"{r['added_cpu_ms_per_sim_s']:.2f} ms; budget <= {BUDGET_MS_PER_SIM_S} ms)")
        print(f"  wall time of a run, with / without recorder: x{r['wall_ratio']:.3f} (median of the pairs; "
              f"target <= {TARGET_WALL_RATIO})")
        print(f"  log of one run: {r['log_bytes'] / 1e6:.2f} MB ({r['mb_per_sim_minute']:.3f} MB per simulated "
              f"minute)")
    for z in sizes:
        ok = "OK" if z["mb_per_sim_minute"] <= z["target"] else "over target"
        print(f"  log rate, {z['case']} ({z['t_s'][0]:g} -> {z['t_s'][1]:g} s simulated): "
              f"{z['mb_per_sim_minute']:.3f} MB per simulated minute (target <= {z['target']:g}: {ok})")


if __name__ == "__main__":
    main()
