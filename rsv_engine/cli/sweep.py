"""`rsv sweep` and `rsv plan-docks`: many runs on a Dask cluster (embedded LocalCluster or an existing one)."""

from __future__ import annotations

import argparse
import json
import sys
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

from rsv_engine.cli.common import CliError, out_dir

__all__ = ["register"]


def _plan_loader(server: str | None):  # -> Callable[[str], dict] | None
    """Fetch a saved plan from a running service (GET /api/scenarios/{id})."""
    if not server:
        return None

    def load(plan_id: str) -> dict[str, Any]:
        url = f"{server.rstrip('/')}/api/scenarios/{plan_id}"
        try:
            with urllib.request.urlopen(url, timeout=20) as resp:  # noqa: S310 - a URL the user gave
                body = json.loads(resp.read())
        except (urllib.error.URLError, ValueError) as exc:
            raise CliError(f"base.plan: cannot fetch {url} ({exc})") from None
        return body.get("scenario", body) if isinstance(body, dict) else body

    return load


def _cmd_sweep(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from rsv_engine.sweep.cluster import dask_client
    from rsv_engine.sweep.plots import plot_sweep
    from rsv_engine.sweep.run import (
        SweepError,
        engine_version,
        expand,
        load_sweep,
        resolve_base,
        result_rows,
        run_sweep,
        write_table,
    )

    try:
        spec = load_sweep(args.sweep)
        base = resolve_base(spec, base_dir=Path(args.sweep).parent, plan_loader=_plan_loader(args.server))
        points = expand(spec, base)
    except SweepError as exc:
        raise CliError(f"{args.sweep}: invalid sweep: {exc}") from None
    out = out_dir(args.out)
    (out / "sweep.json").write_text(json.dumps({
        "spec": spec.model_dump(mode="json"), "base": base.model_dump(mode="json"),
        "engine_version": engine_version(), "n_runs": len(points),
    }, indent=2) + "\n", encoding="utf-8")
    bar = tqdm(total=len(points), unit="run", desc=spec.name, file=sys.stderr, mininterval=0.5)

    def update(prog, rec) -> None:
        bar.n = prog.done
        bar.set_postfix(failed=prog.failed, refresh=False)
        bar.refresh()

    with dask_client(args.scheduler, workers=args.workers) as client:
        records = run_sweep(points, out, pool=client, logs=args.logs, on_result=update)
    bar.close()
    rows = result_rows(points, records)
    parquet, csv = write_table(rows, out)
    (out / "results.json").write_text(json.dumps(rows, indent=1) + "\n", encoding="utf-8")
    plots = plot_sweep(rows, [a.column for a in spec.axes], out / "plots")
    n_failed = sum(r["status"] != "ok" for r in rows)
    print(f"{spec.name}: {len(rows)} runs ({n_failed} failed); wrote {parquet}, {csv}, {len(plots)} plots in "
          f"{out / 'plots'}")
    return 1 if n_failed else 0


def _fleet(text: str | None) -> tuple[int, int] | None:
    if text is None:
        return None
    try:
        lo, _, hi = text.partition(":")
        fleet = (int(lo), int(hi or lo))
    except ValueError:
        raise CliError(f"--fleet {text}: expected MIN:MAX boats, e.g. 4:10") from None
    if not 1 <= fleet[0] <= fleet[1]:
        raise CliError(f"--fleet {text}: expected 1 <= MIN <= MAX")
    return fleet


def _cmd_plan_docks(args: argparse.Namespace) -> int:
    from rsv_engine.cli.common import load_scenario
    from rsv_engine.sweep.cluster import dask_client
    from rsv_engine.sweep.plan_docks import OBJECTIVES, dask_map, plan_docks, plot_convergence

    base = load_scenario(args.scenario, args.preset)
    if args.docks < 1:
        raise CliError("--docks: at least 1")
    if args.objective not in OBJECTIVES:
        raise CliError(f"--objective: one of {', '.join(OBJECTIVES)}")
    if args.duration is not None and not 0 < args.duration <= 86_400:
        raise CliError("--duration: in (0, 86400] s")
    if not 0 <= args.maxiter <= 1000:
        raise CliError(f"--maxiter {args.maxiter}: DE generations in [0, 1000]")
    if not 1 <= args.popsize <= 1000:
        raise CliError(f"--popsize {args.popsize}: DE population per parameter in [1, 1000]")
    if not 0 <= args.seed < 2**32:
        raise CliError(f"--seed {args.seed}: in [0, 2**32)")
    fleet = _fleet(args.fleet)
    out = out_dir(args.out)

    def progress(entry: dict[str, Any]) -> None:
        print(f"generation {entry['generation']}: best {args.objective} "
              f"{abs(entry['best_value']):.4g} after {entry['evaluations']} runs ({entry['wall_s']:.0f} s)",
              file=sys.stderr)

    with dask_client(args.scheduler, workers=args.workers) as client:
        try:
            plan = plan_docks(base, k=args.docks, objective=args.objective, fleet=fleet, duration_s=args.duration,
                              maxiter=args.maxiter, popsize=args.popsize, seed=args.seed,
                              workers=dask_map(client), on_generation=progress)
        except ValueError as exc:
            raise CliError(str(exc)) from None
    (out / "best_scenario.json").write_text(plan.scenario.model_dump_json(indent=2) + "\n", encoding="utf-8")
    (out / "plan.json").write_text(json.dumps(plan.to_dict(), indent=2) + "\n", encoding="utf-8")
    plot_convergence(plan, out / "convergence.png")
    base_txt = ("" if plan.baseline_value is None
                else f" (the base scenario's docks: {plan.metric(plan.baseline_value)})")
    print(f"best {args.objective}: {plan.metric(plan.value)}{base_txt} after {plan.n_evaluations} runs; wrote "
          f"{out / 'best_scenario.json'}, {out / 'convergence.png'}")
    return 0


def register(sub: Any) -> None:
    """Add `sweep` (and `plan-docks`) to the `rsv` subcommands."""
    p = sub.add_parser("sweep", help="run a sweep (base scenario x axes) on Dask; a tidy table, summaries, plots")
    p.add_argument("sweep", help="sweep JSON file (see docs/SWEEPS.md)")
    p.add_argument("--out", required=True, help="output directory (a re-run resumes from it)")
    _cluster_args(p)
    p.add_argument("--logs", choices=("none", "failed", "all"), default="failed",
                   help="keep each run's MCAP log: none, failed runs only (default), all")
    p.add_argument("--server", help="service URL to fetch a saved plan named by base.plan")
    p.set_defaults(func=_cmd_sweep)

    p = sub.add_parser("plan-docks", help="search dock positions (and fleet size) with differential evolution on Dask")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--scenario", help="base scenario JSON file")
    src.add_argument("--preset", help="a built-in base scenario")
    p.add_argument("--docks", type=int, required=True, help="number of docks K")
    p.add_argument("--objective", default="availability",
                   help="metric: availability (default), coverage_fraction, energy_margin_mv (maximised), "
                   "h_mean_rel, h_p95_rel (minimised)")
    p.add_argument("--fleet", help="also search the fleet size MIN:MAX")
    p.add_argument("--duration", type=float, help="simulated seconds per candidate (default: the scenario's)")
    p.add_argument("--maxiter", type=int, default=10, help="DE generations (default 10)")
    p.add_argument("--popsize", type=int, default=5, help="DE population per parameter (default 5)")
    p.add_argument("--seed", type=int, default=0, help="DE seed")
    p.add_argument("--out", required=True, help="output directory")
    _cluster_args(p)
    p.set_defaults(func=_cmd_plan_docks)


def _cluster_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scheduler", help="address of an existing Dask scheduler (default: $RSV_DASK_SCHEDULER, "
                   "else an embedded LocalCluster)")
    p.add_argument("--workers", type=int, help="worker processes of the embedded cluster (default: one per core)")
