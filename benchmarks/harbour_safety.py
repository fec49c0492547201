"""Hard harbours for the run-time guarantees: separation, depth on land and the energy margin, measured by the
engine every step and independently from the run log with shapely.

Run: `.venv/bin/python benchmarks/harbour_safety.py [--duration S] [--only NAME ...] [--out DIR]`. Prints one
row per scenario; asserts nothing (tests/engine/test_harbour_safety.py holds the invariants).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rsv_engine.mission.harbours import HARBOURS  # noqa: E402


def log_invariants(path: Path) -> dict[str, float]:
    """Min separation and max depth on land over every /fleet sample of the log, by shapely (independent of
    the engine's monitors)."""
    import shapely
    from scipy.spatial import cKDTree
    from shapely.geometry import Polygon

    from rsv_engine.log.logfile import load_log

    log = load_log(path)
    sc = log.scenario or {}
    reg = sc["region"]
    poly = Polygon(reg["exterior"], reg.get("holes") or []) if isinstance(reg, dict) else Polygon(reg)
    pos = log.positions()  # (K, N, 2)
    sep = np.inf
    for frame in pos:
        if len(frame) > 1:
            sep = min(sep, float(cKDTree(frame).query(frame, k=2)[0][:, 1].min()))
    flat = pos.reshape(-1, 2)
    depth = shapely.distance(shapely.points(flat), poly)
    return {"min_separation_m": sep, "max_outside_m": float(depth.max()) if depth.size else 0.0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=900.0)
    ap.add_argument("--only", nargs="*", default=None)
    ap.add_argument("--out", default="/tmp/harbour_safety")
    ap.add_argument("--engine", default="compiled", choices=["compiled", "numpy"])
    args = ap.parse_args()
    from rsv_engine.log.recorder import McapRecorder
    from rsv_engine.sim.simulation import Simulation

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"{'scenario':<14} {'N':>3} {'min sep':>8} {'log sep':>8} {'on land':>8} {'log land':>8} "
          f"{'min h_en':>9} {'viol':>5} {'queued s':>9} {'blocked s':>9} {'wall s':>7}")
    for name, build in HARBOURS.items():
        if args.only and name not in args.only:
            continue
        sc = build().model_copy(update={"duration_s": args.duration, "engine": args.engine})
        log = out / f"{name}.mcap"
        sim = Simulation(sc, observers=[McapRecorder(log)])
        t0 = time.perf_counter()
        s = sim.run()
        wall = time.perf_counter() - t0
        inv = s["invariants"]
        chk = log_invariants(log)
        traffic = s.get("traffic", {}).get("per_vehicle", {})
        queued = sum(v.get("queued_s", 0.0) for v in traffic.values()) if traffic else float("nan")
        blocked = sum(v.get("blocked_s", 0.0) + v.get("yielding_s", 0.0) for v in traffic.values()) \
            if traffic else float("nan")
        print(f"{name:<14} {sim.n:>3} {inv['min_separation_m']:>8.2f} {chk['min_separation_m']:>8.2f} "
              f"{inv['max_outside_m']:>8.2f} {chk['max_outside_m']:>8.2f} {inv['min_h_en_mv']:>9.1f} "
              f"{len(inv['violations']):>5} {queued:>9.0f} {blocked:>9.0f} {wall:>7.0f}", flush=True)
        (out / f"{name}.json").write_text(json.dumps(s, indent=1, default=float))


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
