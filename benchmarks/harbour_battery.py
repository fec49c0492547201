"""The battery of hard harbours: check every plan, run the feasible ones, check their logs independently.

Each case of tests/harbours.py goes through the plan-time check (rsv_engine.sim.feasibility); the feasible
ones run on the compiled engine with the MCAP recorder (in parallel processes), and each log is checked with
shapely and numpy alone (tests/harbours.check_log): depth on land <= 0.1 m, pairwise separation >= d_safe -
0.1 m, min h_en >= -1 mV over every /fleet sample (20 Hz). Every case the generator means to be infeasible
must be caught by the check.

    python benchmarks/harbour_battery.py                  # 40 feasible cases of 1200 s + 8 infeasible
    python benchmarks/harbour_battery.py --duration 300 --per-class 1 --jobs 2
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests")]

from harbours import Harbour, battery, check_log  # noqa: E402


def plan_check(h: Harbour) -> tuple[bool, list[str]]:
    from rsv_engine.mission.scenario import Scenario
    from rsv_engine.sim.feasibility import check

    report = check(Scenario.model_validate(h.scenario))
    return report.feasible, [f"{f.severity[:3]}:{f.code}" for f in report.findings]


def run_one(h: Harbour, out_dir: str) -> dict[str, Any]:
    """Run one case (compiled engine, recorder on) and check its log; a row of the table."""
    from rsv_engine.cli.main import run_scenario
    from rsv_engine.mission.scenario import Scenario

    scenario = Scenario.model_validate({**h.scenario, "engine": "compiled"})
    out = Path(out_dir) / h.name
    out.mkdir(parents=True, exist_ok=True)
    t0, c0 = time.perf_counter(), time.process_time()
    error = None
    try:
        _, summary = run_scenario(scenario, out, log=True, label=h.name)
    except Exception as exc:  # a failed run is a row, not the end of the battery
        error, summary = f"{type(exc).__name__}: {exc}", {}
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    row: dict[str, Any] = {"name": h.name, "wall_s": round(wall, 1), "cpu_s": round(cpu, 1), "error": error}
    log = out / "run.mcap"
    if log.is_file():
        c = check_log(str(log))
        row.update(samples=c.n_samples, min_sep_m=c.min_separation_m, max_land_m=c.max_land_depth_m,
                   min_h_en_mv=c.min_h_en_mv, violations=c.violations, sep_v=c.separation_violations,
                   land_v=c.land_violations, energy_v=c.energy_violations, first=c.first[:3])
    inv = summary.get("invariants") if isinstance(summary, dict) else None
    if inv:
        row["engine_invariants"] = inv
    return row


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--per-class", type=int, default=4, help="cases of each feasible class (10 classes)")
    ap.add_argument("--infeasible", type=int, default=2, help="cases of each infeasible kind (4 kinds)")
    ap.add_argument("--duration", type=float, default=1200.0, help="simulated seconds of each case")
    ap.add_argument("--jobs", type=int, default=2, help="parallel runs")
    ap.add_argument("--only", help="run only the cases whose name contains one of these (comma-separated)")
    ap.add_argument("--out", help="directory for the logs (default: a temporary one)")
    ap.add_argument("--json", help="write the rows to this JSON file too")
    args = ap.parse_args(argv)

    cases = battery(args.seed, per_class=args.per_class, duration_s=args.duration, infeasible=args.infeasible)
    if args.only:
        keys = args.only.split(",")
        cases = [h for h in cases if any(k in h.name for k in keys)]
    rows: dict[str, dict[str, Any]] = {}
    missed: list[str] = []
    for h in cases:
        feasible, codes = plan_check(h)
        rows[h.name] = {"name": h.name, "class": h.cls, "meant": h.feasible, "feasible": feasible, "findings": codes}
        if not h.feasible and feasible:
            missed.append(h.name)
    to_run = [h for h in cases if rows[h.name]["feasible"]]
    out_dir = args.out or tempfile.mkdtemp(prefix="harbour_battery_")
    print(f"{len(cases)} cases, {len(to_run)} feasible to run ({args.duration:g} s each, {args.jobs} jobs); logs in "
          f"{out_dir}", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futures = {pool.submit(run_one, h, out_dir): h for h in to_run}
        for fut in as_completed(futures):
            h = futures[fut]
            try:
                rows[h.name].update(fut.result())
            except Exception as exc:
                rows[h.name]["error"] = f"{type(exc).__name__}: {exc}"
            r = rows[h.name]
            print(f"  done {h.name} in {r.get('wall_s', '?')} s: {r.get('violations', '?')} violations",
                  file=sys.stderr, flush=True)
    wall = time.perf_counter() - t0

    def f(x: Any, fmt: str) -> str:
        return format(x, fmt) if isinstance(x, (int, float)) and x == x and abs(x) != float("inf") else "-"

    print(f"{'scenario':22s} {'class':22s} {'feasible?':9s} {'min sep m':>9s} {'land m':>7s} {'min h_en':>9s} "
          f"{'viol':>6s} {'wall s':>7s} {'cpu s':>7s}  findings / first violations")
    n_bad = 0
    for h in cases:
        r = rows[h.name]
        feas = ("yes" if r["feasible"] else "NO") + ("" if r["feasible"] == r["meant"] else "!")
        viol = r.get("violations")
        n_bad += bool(viol)
        extra = ", ".join(r["findings"]) or "-"
        if r.get("first"):
            extra += " | " + "; ".join(r["first"])
        if r.get("error"):
            extra += " | " + r["error"]
        print(f"{h.name:22s} {h.cls:22s} {feas:9s} {f(r.get('min_sep_m'), '9.2f'):>9s} "
              f"{f(r.get('max_land_m'), '7.2f'):>7s} {f(r.get('min_h_en_mv'), '9.1f'):>9s} "
              f"{f(viol, 'd') if viol is not None else '-':>6s} {f(r.get('wall_s'), '7.1f'):>7s} "
              f"{f(r.get('cpu_s'), '7.1f'):>7s}  {extra}")
    print(f"\n{len(to_run)} runs in {wall:.0f} s wall; {n_bad} with violations; infeasible missed by the check: "
          f"{len(missed)}" + (f" ({', '.join(missed)})" if missed else ""))
    if args.json:
        Path(args.json).write_text(json.dumps(list(rows.values()), indent=1, default=str) + "\n", encoding="utf-8")
    return 1 if missed else 0


if __name__ == "__main__":
    raise SystemExit(main())
