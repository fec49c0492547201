"""Review of a long, large run log through the service: peak server RSS and seek latency.

    .venv/bin/python benchmarks/review_bench.py [--hours 1] [--boats 200] [--seeks 60] [--keep DIR]

The log (1 h, 200 boats by default) is written in the recorder's format (same topics, schemas and /fleet record
layout, /fleet at 20 Hz and /coverage at 10 Hz, zstd chunks) from synthetic states: simulating 200 boats for an
hour here would take hours of CPU. A finished run pointing at it is put in a fresh registry, a real `rsv serve`
is started on it, and the review routes are timed: the first /series (the index is built, one streaming pass),
a second /series (cached), and random /frame seeks. Peak RSS is the server process's VmHWM.
"""

from __future__ import annotations

import argparse
import math
import os
import random
import statistics
import sys
import tempfile
import time
import uuid
from pathlib import Path

import httpx
import numpy as np
from mcap.writer import CompressionType, Writer

# The repo root first, tests/ (for rsv_testing) last: its rsv_engine test folder must not shadow the package.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.append(str(Path(__file__).resolve().parents[1] / "tests"))

from rsv_engine.log.logfile import DEFAULT_CHUNK_SIZE_BYTES, FLEET_SCALARS, t_ns  # noqa: E402
from rsv_engine.log.recorder import encode_json, topic_schemas  # noqa: E402
from rsv_engine.mission.presets import get_preset  # noqa: E402

FLEET_HZ = 20.0
COVERAGE_HZ = 10.0
SIDE_M = 1000.0


def synthetic_scenario(n: int) -> dict:
    base = get_preset("paper").model_dump(mode="json")
    cols = int(math.ceil(math.sqrt(n)))
    step = SIDE_M / cols
    base["name"] = f"review-bench-{n}"
    base["region"] = [[0.0, 0.0], [SIDE_M, 0.0], [SIDE_M, SIDE_M], [0.0, SIDE_M]]
    base["stations"] = [{"id": f"dock{k}", "position": [5.0 + 10.0 * k, 2.0], "radius_m": 1.0} for k in range(8)]
    base["vehicles"] = [
        {"id": f"rsv{i}", "position": [step * (i % cols + 0.5), step * (i // cols + 0.5)], "energy_mv": 4200.0,
         "station": f"dock{i % 8}"}
        for i in range(n)
    ]  # fmt: skip
    return base


def write_log(path: Path, hours: float, n: int) -> dict:
    """Write the synthetic log; returns its scenario."""
    scenario = synthetic_scenario(n)
    rng = np.random.default_rng(0)
    centre = np.array([v["position"] for v in scenario["vehicles"]])
    radius = rng.uniform(5, 30, n)
    omega = rng.uniform(0.01, 0.05, n)
    phase = rng.uniform(0, 2 * np.pi, n)
    cols = int(math.ceil(math.sqrt(n)))
    step = SIDE_M / cols
    ids = [v["id"] for v in scenario["vehicles"]]
    with path.open("wb") as f:
        w = Writer(f, chunk_size=DEFAULT_CHUNK_SIZE_BYTES, compression=CompressionType.ZSTD)
        w.start(profile="", library="rsv review_bench")
        channels = {}
        for topic, (name, schema) in topic_schemas().items():
            sid = w.register_schema(name=name, encoding="jsonschema", data=encode_json(schema))
            channels[topic] = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        w.add_metadata("rsv", {"fleet_rate_hz": repr(FLEET_HZ), "generator": "benchmarks/review_bench.py"})
        w.add_message(channels["/scenario"], 0, encode_json(scenario), 0)
        k_end = int(hours * 3600 * FLEET_HZ)
        modes = np.array(["COVER"] * n, dtype=object)
        for k in range(k_end + 1):
            t = k / FLEET_HZ
            a = omega * t + phase
            x = centre[:, 0] + radius * np.cos(a)
            y = centre[:, 1] + radius * np.sin(a)
            energy = 3000.0 + 1200.0 * (0.5 + 0.5 * np.cos(2 * np.pi * t / 1800.0 + phase))
            h_en = energy - 3000.0 - 524.0 - 0.4 * np.hypot(x - 5.0, y - 2.0) * 0.01
            values = np.zeros((len(FLEET_SCALARS), n))
            cols_ = {name: i for i, name in enumerate(FLEET_SCALARS)}
            values[cols_["x"]], values[cols_["y"]] = x, y
            values[cols_["psi_b"]] = values[cols_["psi"]] = a + np.pi / 2
            values[cols_["U"]] = values[cols_["u"]] = radius * omega
            values[cols_["E"]], values[cols_["h_en"]], values[cols_["h"]] = energy, h_en, h_en
            values[cols_["r"]] = omega
            modes[:] = np.where(h_en < 0, "RETURN", "COVER")
            # Columnar, as the recorder writes /fleet: one array per field.
            fleet = {"t_s": t, "id": ids, "mode": modes.tolist(),
                     **dict(zip(FLEET_SCALARS, values.tolist(), strict=True)), "target": centre.tolist()}
            stamp = t_ns(t)
            w.add_message(channels["/fleet"], stamp, encode_json(fleet), stamp)
            if k % int(FLEET_HZ / COVERAGE_HZ) == 0:
                cells = []
                for i in range(n):
                    cx, cy = (i % cols) * step, (i // cols) * step
                    ring = [[cx, cy], [cx + step, cy], [cx + step, cy + step], [cx, cy + step]]
                    mid = [cx + step / 2, cy + step / 2]
                    cells.append({"id": ids[i], "rings": [ring], "centroid": mid, "target": mid, "mass": step * step,
                                  "cost": 1.0})  # fmt: skip
                H = 1.0e9 * (0.3 + 0.7 * math.exp(-t / 600.0))
                w.add_message(channels["/coverage"], stamp, encode_json({"t_s": t, "H": H, "cells": cells}), stamp)
            if k % int(FLEET_HZ * 60) == 0 and k:
                log = {"timestamp": {"sec": int(t), "nsec": 0}, "level": 2, "message": f"rsv{k % n}: COVER -> RETURN",
                       "name": f"rsv{k % n}", "file": "", "line": 0}  # fmt: skip
                w.add_message(channels["/events"], stamp, encode_json(log), stamp)
        w.finish()
    return scenario


def register(data_dir: Path, run_id: str, scenario: dict, t_end: float) -> None:
    from server.runs.registry import Registry, RunRecord, utcnow

    now = utcnow()
    reg = Registry(data_dir / "runs.sqlite3")  # (no logs_dir: the log exists before its registry here)
    reg.put(RunRecord(id=run_id, mode="batch", status="finished", name=scenario["name"], created=now, updated=now,
                      speed=0.0, duration_s=t_end, sim_time_s=t_end, scenario=scenario))  # fmt: skip
    reg.close()


def peak_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--boats", type=int, default=200)
    ap.add_argument("--seeks", type=int, default=60)
    ap.add_argument("--keep", type=Path, default=None, help="reuse / keep the generated data dir here")
    args = ap.parse_args()
    from rsv_testing import ServerProcess

    root = args.keep or Path(tempfile.mkdtemp(prefix="rsv-review-bench-"))
    data_dir = root / "data"
    (data_dir / "logs").mkdir(parents=True, exist_ok=True)
    marker = root / "run_id"
    if marker.exists():
        run_id = marker.read_text().strip()
        print(f"reusing {data_dir / 'logs' / (run_id + '.mcap')}")
    else:
        run_id = uuid.uuid4().hex
        path = data_dir / "logs" / f"{run_id}.mcap"
        t0 = time.perf_counter()
        scenario = write_log(path, args.hours, args.boats)
        register(data_dir, run_id, scenario, args.hours * 3600)
        marker.write_text(run_id)
        print(f"wrote {path.stat().st_size / 2**20:.0f} MiB in {time.perf_counter() - t0:.0f} s")
    log = data_dir / "logs" / f"{run_id}.mcap"
    for side in log.parent.glob("*.review.npz"):
        side.unlink()  # time the index build
    srv = ServerProcess(data_dir, env={"RSV_BATCH_EXECUTOR": "thread"}).start()
    try:
        assert srv.proc is not None
        pid = srv.proc.pid
        base_rss = peak_rss_mb(pid)
        with httpx.Client(base_url=srv.base_url, timeout=600.0) as c:
            t0 = time.perf_counter()
            r = c.get(f"/api/runs/{run_id}/series", params={"max_points": 1000})
            first = time.perf_counter() - t0
            assert r.status_code == 200, r.text
            s = r.json()
            t0 = time.perf_counter()
            assert c.get(f"/api/runs/{run_id}/series", params={"max_points": 1000}).status_code == 200
            second = time.perf_counter() - t0
            rng = random.Random(1)
            lat = []
            for _ in range(args.seeks):
                t = rng.uniform(0, s["t_end_s"])
                t0 = time.perf_counter()
                f = c.get(f"/api/runs/{run_id}/frame", params={"t": t})
                lat.append((time.perf_counter() - t0) * 1000)
                assert f.status_code == 200 and len(f.json()["vehicles"]) == args.boats
        peak = peak_rss_mb(pid)
    finally:
        srv.stop()
    # The same seeks in this process, CPU time too: on a loaded machine the wall time above includes waiting.
    from server.runs.review import ReviewCache, frame_at

    idx = ReviewCache().get(log)  # from the sidecar the server wrote
    wall, cpu = [], []
    rng = random.Random(1)
    for _ in range(args.seeks):
        t = rng.uniform(0, s["t_end_s"])
        w0, c0 = time.perf_counter(), time.process_time()
        frame_at(idx, t)
        wall.append((time.perf_counter() - w0) * 1000)
        cpu.append((time.process_time() - c0) * 1000)
    q = statistics.quantiles(lat, n=20)
    print(f"log: {args.hours} h, {args.boats} boats, {log.stat().st_size / 2**20:.0f} MiB, "
          f"{s['n_fleet_messages']} /fleet messages; index: {s['n_samples']} samples")  # fmt: skip
    print("| measure | value |")
    print("|---|---|")
    print(f"| first /series (builds the index: one pass over the log) | {first:.1f} s |")
    print(f"| second /series (cached index) | {second * 1000:.0f} ms |")
    med = statistics.median(lat)
    print(f"| /frame seek, median / p95 / max of {len(lat)} | {med:.0f} / {q[-1]:.0f} / {max(lat):.0f} ms |")
    qw, qc = statistics.quantiles(wall, n=20), statistics.quantiles(cpu, n=20)
    print(f"| frame_at in process, wall median / p95 | {statistics.median(wall):.0f} / {qw[-1]:.0f} ms |")
    print(f"| frame_at in process, CPU median / p95 | {statistics.median(cpu):.0f} / {qc[-1]:.0f} ms |")
    print(f"| server peak RSS (VmHWM) after start / at the end | {base_rss:.0f} / {peak:.0f} MB |")
    print(f"(load average during the run: {Path('/proc/loadavg').read_text().split()[0]} on {os.cpu_count()} CPUs)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
