"""The `rsv` command line: simulate, reproduce the paper, list presets; other packages add subcommands."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from rsv_engine.cli.common import CliError, RunFailed, format_validation_error, load_scenario, out_dir

__all__ = ["CliError", "RunFailed", "build_parser", "load_scenario", "main"]


def _progress(total_s: float, label: str):  # -> callable
    from tqdm import tqdm

    # disable=None: no bar when stderr is not a terminal (logs and pipes get the one-line outcome only).
    bar = tqdm(total=round(total_s, 3), unit="sim s", desc=label, file=sys.stderr, mininterval=0.5, disable=None,
               bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} sim s [{elapsed}<{remaining}]")

    def update(t_s: float) -> None:
        bar.update(round(t_s - bar.n, 3))
        if t_s >= total_s - 1e-9:
            bar.close()

    def abort() -> None:  # a failed run: clear the bar, the error line stands alone
        bar.leave = False
        bar.close()

    update.close = abort  # type: ignore[attr-defined]
    return update


def run_scenario(scenario, out: Path, *, log: bool = True, extra_observers: Sequence[Any] = (),
                 label: str = "simulate") -> tuple[Any, dict[str, Any]]:
    """Run a scenario to its end with the MCAP recorder; write summary.json. Returns (sim, summary)."""
    from rsv_engine.sim.simulation import Simulation, SimulationError

    observers: list[Any] = list(extra_observers)
    if log:
        from rsv_engine.log.recorder import McapRecorder

        observers.append(McapRecorder(out / "run.mcap"))
    sim = Simulation(scenario, observers=observers)
    progress = _progress(scenario.duration_s, label)
    try:
        summary = sim.run(progress=progress)
    except SimulationError as exc:
        progress.close()
        # A numerical failure: still a finished log (finish() closes the recorder) and a summary saying why.
        summary = sim.finish()
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
        wrote = f"{out / 'summary.json'}" + (f" and {out / 'run.mcap'}" if log else "")
        raise RunFailed(f"run failed: {exc}; wrote {wrote}") from None
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return sim, summary


def _cmd_simulate(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario, args.preset)
    update: dict[str, Any] = {}
    if args.duration is not None:
        update["duration_s"] = args.duration
    if args.seed is not None:
        # The seed drives the only random element of a run, the per-vehicle disturbance phases; refuse it
        # where it would silently change nothing.
        if not scenario.disturbance.random_phase:
            raise CliError("--seed: this scenario has nothing random (set disturbance.random_phase to true "
                           "in the scenario file to draw seeded per-vehicle disturbance phases)")
        update["seed"] = args.seed
    if update:
        from rsv_engine.mission.scenario import Scenario

        try:
            scenario = Scenario.model_validate({**scenario.model_dump(), **update})
        except ValidationError as exc:
            raise CliError(f"invalid option: {format_validation_error(exc)}") from None
    _refuse_infeasible(scenario, allow=args.allow_infeasible)
    out = out_dir(args.out)
    _, summary = run_scenario(scenario, out, log=not args.no_log)
    print(f"{summary['scenario']}: {summary['sim_time_s']:.1f} s simulated in {summary['wall_time_s']:.2f} s "
          f"({summary['real_time_factor']}x real time); wrote {out / 'summary.json'}"
          + ("" if args.no_log else f" and {out / 'run.mcap'}"))
    return 0


def _finding_line(f: Any) -> str:
    loc = ".".join(str(p) for p in f.loc)
    return f"{f.severity:10s} {f.code:20s} {loc:24s} {f.message}"


def _refuse_infeasible(scenario: Any, *, allow: bool) -> None:
    """The plan-time check before a run: doubtful findings are warnings (stderr); infeasible ones refuse the
    run (exit 2) unless `allow`."""
    from rsv_engine.sim.feasibility import check

    report = check(scenario)
    for f in report.doubtful:
        print(f"rsv: warning: {f.message}", file=sys.stderr)
    bad = report.infeasible
    if bad and allow:
        for f in bad:
            print(f"rsv: warning: infeasible, run anyway (--allow-infeasible): {f.message}", file=sys.stderr)
    elif bad:
        more = f" (and {len(bad) - 1} more; `rsv check` lists them)" if len(bad) > 1 else ""
        raise CliError(f"infeasible plan: {bad[0].message}{more}; --allow-infeasible runs it anyway")


def _cmd_check(args: argparse.Namespace) -> int:
    from rsv_engine.sim.feasibility import check

    scenario = load_scenario(args.scenario, args.preset, all_errors=True)
    report = check(scenario)
    if args.json:
        print(json.dumps(report.to_dict(), indent=2))
    else:
        for f in report.infeasible:
            print(_finding_line(f))
        for d in report.docks:
            print(f"dock {d.id}: {d.assigned} boats on {d.capacity} berth(s), sustains {d.sustainable}; berths busy "
                  f"{100 * d.utilisation:.0f}% in the long run; longest wait {d.max_wait_s:.0f} s of "
                  f"{d.wait_budget_s:.0f} s" + (f"; stranded: {', '.join(d.stranded)}" if d.stranded else ""))
        for s in report.one_way:
            a, b = s.path[0], s.path[-1]
            print(f"one-way: ({a[0]:.1f}, {a[1]:.1f}) -> ({b[0]:.1f}, {b[1]:.1f}), {s.width_m:.1f} m wide "
                  f"(two-way needs {s.needed_m:g} m)")
        print(f"availability: {100 * report.availability:.0f}% of the fleet covering on average over "
              f"{scenario.duration_s:g} s")
    for f in report.doubtful:
        print(f"rsv check: warning: {_finding_line(f)}", file=sys.stderr)
    if report.infeasible:
        raise CliError(f"{len(report.infeasible)} infeasible finding(s): the plan cannot keep its guarantees "
                       "(rsv simulate refuses it without --allow-infeasible)")
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from rsv_engine.log import report
    from rsv_engine.mission.presets import get_preset

    scenario = get_preset("paper")
    if args.duration is not None:
        from rsv_engine.mission.scenario import Scenario

        try:
            scenario = Scenario.model_validate({**scenario.model_dump(), "duration_s": float(args.duration)})
        except ValidationError as exc:
            raise CliError(f"invalid option: {format_validation_error(exc)}") from None
    out = out_dir(args.out)
    history = report.History()
    sim, summary = run_scenario(scenario, out, log=not args.no_log, extra_observers=[history], label="reproduce")
    report.figure_coverage(sim, history, out / "fig1a_coverage.png")
    report.figure_energy(sim, history, out / "fig1b_energy.png")
    print(report.timeline_table(summary))
    print(f"wrote {out / 'summary.json'}, {out / 'fig1a_coverage.png'}, {out / 'fig1b_energy.png'}"
          + ("" if args.no_log else f", {out / 'run.mcap'}"))
    return 0


def _cmd_presets(args: argparse.Namespace) -> int:
    from rsv_engine.mission.presets import PRESETS

    for name in sorted(PRESETS):
        doc = (PRESETS[name].__doc__ or "").strip().splitlines()[0]
        print(f"{name:10s} {doc}")
    return 0


def _cmd_preset(args: argparse.Namespace) -> int:
    scenario = load_scenario(None, args.name)
    print(scenario.model_dump_json(indent=2))
    return 0


def _cmd_schema(args: argparse.Namespace) -> int:
    from rsv_engine.mission.scenario import scenario_json_schema

    print(json.dumps(scenario_json_schema(), indent=2))
    return 0


def _cmd_export_geojson(args: argparse.Namespace) -> int:
    import numpy as np

    from rsv_engine.log.logfile import LogError, load_log
    from rsv_engine.mission.geo import GeoFrame
    from rsv_engine.mission.geojson import export_geojson
    from rsv_engine.mission.scenario import Scenario

    src = Path(args.source)
    tracks = None
    if src.is_dir():
        src = src / "run.mcap"
    if src.suffix == ".mcap":
        if not src.is_file():
            raise CliError(f"{src}: no such run log")
        try:
            log = load_log(src)
        except LogError as exc:
            raise CliError(str(exc)) from None
        if log.scenario is None:
            raise CliError(f"{src}: the log has no scenario")
        try:
            scenario = Scenario.model_validate(log.scenario)
        except ValidationError as exc:
            raise CliError(f"{src}: invalid scenario in the log: {format_validation_error(exc)}") from None
        tracks = {vid: np.column_stack([tr.values["x"], tr.values["y"]]) for vid, tr in log.vehicles.items()}
    else:
        scenario = load_scenario(args.source, None)
    frame = None
    if args.origin is not None:
        try:
            lon, lat = (float(x) for x in args.origin.split(","))
        except ValueError:
            raise CliError(f"--origin {args.origin}: expected LON,LAT in degrees") from None
        if not (math.isfinite(lon) and math.isfinite(lat) and -180 <= lon <= 180 and -90 <= lat <= 90):
            raise CliError(f"--origin {args.origin}: LON in [-180, 180] and LAT in [-90, 90] degrees (finite)")
        frame = GeoFrame(lon, lat, args.projection)
    elif scenario.geo is None:
        raise CliError(f"{args.source}: the scenario has no geographic origin (geo); give --origin LON,LAT")
    doc = export_geojson(scenario, frame=frame, tracks=tracks)
    text = json.dumps(doc, separators=(",", ":"))
    if args.out is None or args.out == "-":
        print(text)
    else:
        try:
            Path(args.out).write_text(text + "\n", encoding="utf-8")
        except OSError as exc:
            raise CliError(f"--out {args.out}: cannot write ({exc.strerror})") from None
    return 0


def _cmd_import_coast(args: argparse.Namespace) -> int:
    from rsv_engine.mission.scenario import Scenario
    from rsv_engine.world.coast import CoastError, import_coast

    try:
        bbox = [float(v) for v in args.bbox.split(",")]
        if len(bbox) != 4:
            raise ValueError
    except ValueError:
        raise CliError(f"--bbox {args.bbox}: expected LON0,LAT0,LON1,LAT1 in degrees") from None
    try:
        res = import_coast(args.file, bbox, kind=args.kind, layer=args.layer, min_area_m2=args.min_area_m2,
                           max_vertices=args.max_vertices)
    except CoastError as exc:
        raise CliError(str(exc)) from None
    doc: dict[str, Any] = {"region": res.region, "geo": res.geo}
    if args.base is not None:
        on_disk = Path(args.base).exists() or args.base.endswith(".json")
        base = (load_scenario(args.base, None) if on_disk else load_scenario(None, args.base)).model_dump(mode="json")
        base.update(region=res.region, geo=res.geo)
        try:
            doc = Scenario.model_validate(base).model_dump(mode="json")
        except ValidationError as exc:
            raise CliError(f"--base {args.base} on the new water: {format_validation_error(exc)}") from None
    for note in res.notes:
        print(f"rsv import-coast: {note}", file=sys.stderr)
    n_holes = len(res.region["holes"])
    print(f"rsv import-coast: {res.n_vertices} vertices, {n_holes} islands, water {res.kept_m2:.0f} m2 "
          f"({res.lost_m2:.0f} m2 given up to simplify inside the real coast)", file=sys.stderr)
    text = json.dumps(doc, indent=1)
    if args.out is None or args.out == "-":
        print(text)
    else:
        try:
            Path(args.out).write_text(text + "\n", encoding="utf-8")
        except OSError as exc:
            raise CliError(f"--out {args.out}: cannot write ({exc.strerror})") from None
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rsv", description="Long-duration energy-aware coverage control of robotic surface vehicles."
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("simulate", help="run a scenario headless; writes DIR/summary.json and DIR/run.mcap")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("scenario", nargs="?", help="scenario JSON file")
    src.add_argument("--preset", help="a built-in scenario (see `rsv presets`)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--duration", type=float, help="simulated seconds (overrides the scenario)")
    p.add_argument("--seed", type=int, help="seed of the random per-vehicle disturbance phases (overrides the "
                   "scenario's; needs disturbance.random_phase, the only random element of a run)")
    p.add_argument("--no-log", action="store_true", help="do not write the MCAP log")
    p.add_argument("--allow-infeasible", action="store_true",
                   help="run even when the plan-time check finds the plan infeasible (see `rsv check`)")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("check", help="plan-time feasibility: energy, reachability, one-way channels, dock load; "
                       "exit 2 if infeasible")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("scenario", nargs="?", help="scenario JSON file")
    src.add_argument("--preset", help="a built-in scenario (see `rsv presets`)")
    p.add_argument("--json", action="store_true", help="the whole report as JSON on stdout")
    p.set_defaults(func=_cmd_check)

    p = sub.add_parser("reproduce", help="the paper's simulation (Fig. 1) with a paper-vs-this-run table")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--duration", type=float, help="simulated seconds (default 700)")
    p.add_argument("--no-log", action="store_true", help="do not write the MCAP log")
    p.set_defaults(func=_cmd_reproduce)

    p = sub.add_parser("presets", help="list the built-in scenarios")
    p.set_defaults(func=_cmd_presets)
    p = sub.add_parser("preset", help="print a built-in scenario as JSON (a starting point)")
    p.add_argument("name")
    p.set_defaults(func=_cmd_preset)
    p = sub.add_parser("schema", help="print the scenario JSON schema")
    p.set_defaults(func=_cmd_schema)
    p = sub.add_parser("export-geojson", help="the area, docks and vehicle tracks of a run or scenario in lon/lat")
    p.add_argument("source", metavar="RUN_OR_SCENARIO", help="a run directory, its run.mcap, or a scenario JSON file")
    p.add_argument("--out", help="output file (default: stdout)")
    p.add_argument("--origin", help="LON,LAT of the local frame's origin, for a scenario drawn in metres")
    p.add_argument("--projection", choices=["aeqd", "tmerc"], default="aeqd", help="with --origin (default aeqd)")
    p.set_defaults(func=_cmd_export_geojson)

    p = sub.add_parser("import-coast", help="a water region from land or water polygons in a GIS file (GeoJSON, "
                       "GeoPackage, zipped Shapefile, KML, ...)")
    p.add_argument("file", metavar="FILE")
    p.add_argument("--bbox", required=True, help="LON0,LAT0,LON1,LAT1: the area (water = the area minus the land)")
    p.add_argument("--kind", choices=["land", "water"], default="land", help="what the file's polygons are")
    p.add_argument("--layer", help="the layer to read (default: all)")
    p.add_argument("--min-area-m2", type=float, default=100.0, help="islands and water pieces below are dropped")
    p.add_argument("--max-vertices", type=int, default=500, help="vertex limit (simplified inside the real water)")
    p.add_argument("--base", help="a scenario file (or preset name) whose region and geo are replaced")
    p.add_argument("--out", help="output file (default: stdout)")
    p.set_defaults(func=_cmd_import_coast)

    from rsv_engine.cli import log as logcli

    logcli.register(sub)
    from rsv_engine.cli import sweep as sweep_cli

    sweep_cli.register(sub)
    # Subcommands of other installed packages (e.g. `rsv serve` from the server), without importing them here.
    for ep in entry_points(group="rsv.commands"):
        try:
            ep.load()(sub)
        except ImportError as exc:  # a broken plugin must not take the engine's commands down
            print(f"rsv: subcommand '{ep.name}' unavailable ({exc})", file=sys.stderr)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except CliError as exc:
        print(f"rsv {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except RunFailed as exc:
        print(f"rsv {args.command}: {exc}", file=sys.stderr)
        return 1
    except RecursionError:  # a hostile input (JSON nested 100 000 deep) reaching any subcommand's parser
        print(f"rsv {args.command}: error: input nested too deeply to be read", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"rsv {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `rsv log info FILE | head`
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    # Run the importable module's main, not this __main__ copy: subcommands raise rsv_engine.cli.main.CliError.
    from rsv_engine.cli.main import main as _main

    raise SystemExit(_main())
