"""The `rsv log ...` and `rsv replay` subcommands: inspect, recover, export and replay MCAP run logs."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

try:
    from rsv_engine.cli.common import CliError
except ImportError:  # pragma: no cover - cli.py absent: same contract, a one-line message and exit code 2

    class CliError(Exception):  # type: ignore[no-redef]
        """Bad input: the CLI prints the message on one line and exits with code 2."""


__all__ = ["CliError", "format_info", "register"]

_PARTIAL_HELP = "read a log cut by a crash up to its cut instead of refusing it (see `rsv log recover`)"


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `log` (info / recover / export) and `replay` to the `rsv` parser."""
    p = subparsers.add_parser("log", help="inspect, recover or export an MCAP run log")
    sub = p.add_subparsers(dest="log_command", metavar="ACTION", required=True)

    q = sub.add_parser("info", help="scenario, duration, topics with counts, events, finished yes/no")
    q.add_argument("file", help="an MCAP run log (DIR/run.mcap)")
    q.add_argument("--json", action="store_true", help="print the information as JSON")
    q.add_argument("--partial", action="store_true", help=_PARTIAL_HELP)
    q.set_defaults(func=_cmd_info)

    q = sub.add_parser("recover", help="rewrite a log cut by a crash as a finished MCAP (keeps everything readable)")
    q.add_argument("input", help="the cut (or finished) log")
    q.add_argument("output", help="the finished log to write (may be the input)")
    q.set_defaults(func=_cmd_recover)

    q = sub.add_parser(
        "export",
        help="export to CSV",
        description="Write DIR/<vehicle id>.csv (one row per /fleet sample: t_s, mode, x, y, psi_b, psi, beta, "
        "u, v, r, U, E, h_en, h, tau_u, tau_r, U_c, r_c, U_c_hat, r_c_hat, U_hat, g_u_hat, r_hat, g_r_hat, "
        "target_x, target_y), DIR/coverage.csv (t_s, H, n_cells), DIR/events.csv (t_s, level, name, "
        "message) and DIR/params.csv (t_s, step, edit as JSON).",
    )
    q.add_argument("file", help="an MCAP run log")
    q.add_argument("--csv", required=True, metavar="DIR", help="output directory for the CSV files")
    q.add_argument("--partial", action="store_true", help=_PARTIAL_HELP)
    q.set_defaults(func=_cmd_export)

    p = subparsers.add_parser(
        "replay",
        help="re-simulate a run log from /scenario and /params; report the largest position difference",
        description="Re-simulate FILE from its /scenario and /params timeline and compare the positions at "
        "the recorded /fleet times with the recorded ones (0.0 for the engine version that wrote the log). "
        "Writes DIR/replay.json.",
    )
    p.add_argument("file", help="an MCAP run log")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (replay.json)")
    p.add_argument("--partial", action="store_true", help=_PARTIAL_HELP + "; replays up to the cut")
    p.add_argument("--tolerance", type=float, metavar="M", help="exit with code 1 if the deviation exceeds M metres")
    p.set_defaults(func=_cmd_replay)


def _log_error(exc: Exception) -> CliError:
    return CliError(str(exc).replace("\n", " "))


def _size(n: int) -> str:
    return f"{n / 1e6:.2f} MB" if n >= 100_000 else f"{n / 1e3:.1f} kB"


def format_info(info: dict[str, Any], *, max_events: int = 40) -> str:
    """The human-readable `rsv log info` text of a `log_info` dict."""
    lines = [f"file:      {info['path']} ({_size(info['size_bytes'])})"]
    if info["scenario"] is not None:
        lines.append(
            f"scenario:  {info['scenario']} ({info['n_vehicles']} vehicles, {info['scenario_duration_s']:g} s planned)"
        )
    else:
        lines.append("scenario:  (no /scenario message)")
    fingerprint = f", code {info['engine_fingerprint']}" if info.get("engine_fingerprint") else ""
    lines.append(f"engine:    rsv-coverage {info['engine_version'] or '?'}{fingerprint} ({info['library']})")
    dur = info["duration_s"]
    wall = info["wall_span_s"]
    rtf = f", {dur / wall:.0f}x real time" if wall > 0 else ""
    lines.append(
        f"log time:  {info['t_start_s']:.3f} .. {info['t_end_s']:.3f} s ({dur:.1f} s simulated, "
        f"written over {wall:.1f} s of wall time{rtf})"
    )
    if info["finished"]:
        lines.append("finished:  yes")
    else:
        lines.append(f"finished:  no ({info['stop_reason']}; `rsv log recover` rewrites it finished)")
    lines.append(f"messages:  {info['n_messages']}")
    lines.append("topics:")
    width = max((len(t) for t in info["topics"]), default=0)
    for topic, t in info["topics"].items():
        lines.append(f"  {topic:<{width}}  {t['schema']:<22} {t['messages']:>8}")
    events = info["events"]
    lines.append(f"events:    {len(events)}" + (f" (first {max_events} shown)" if len(events) > max_events else ""))
    for e in events[:max_events]:
        lines.append(f"  {e['t_s']:9.2f} s  {e['level']:<8} {e['message']}")
    lines.append(f"edits:     {info['n_edits']}")
    return "\n".join(lines)


def _cmd_info(args: argparse.Namespace) -> int:
    from rsv_engine.log.logfile import LogError, log_info

    try:
        info = log_info(args.file)
    except LogError as exc:
        raise _log_error(exc) from None
    if not info["finished"] and not args.partial:
        raise CliError(
            f"{args.file}: truncated MCAP log (not finished; {info['n_messages']} messages up to "
            f"t = {info['t_end_s']:.2f} s; {info['stop_reason']}); use --partial to inspect it, or repair it "
            f"with `rsv log recover {args.file} OUT`"
        )
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        print(format_info(info))
    return 0


def _cmd_recover(args: argparse.Namespace) -> int:
    from rsv_engine.log.logfile import LogError, log_info, recover

    try:
        was_finished = log_info(args.input)["finished"]
        n = recover(args.input, args.output)
        info = log_info(args.output)
    except LogError as exc:
        raise _log_error(exc) from None
    if n == 0:
        # Nothing before the cut (a stub, a file cut inside its first chunk): an empty "recovered" log helps nobody.
        if Path(args.output).resolve() != Path(args.input).resolve():
            Path(args.output).unlink(missing_ok=True)
        raise CliError(f"{args.input}: nothing to recover (no message readable before the cut); no output written")
    note = " (the input was already finished)" if was_finished else ""
    print(
        f"kept {n} messages on {len(info['topics'])} channels, up to t = {info['t_end_s']:.3f} s{note}; "
        f"wrote {args.output}"
    )
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from rsv_engine.log.logfile import LogError, export_csv, load_log

    try:
        log = load_log(args.file, require_finished=not args.partial)
        paths = export_csv(log, args.csv)
    except LogError as exc:
        raise _log_error(exc) from None
    print(f"wrote {len(paths)} CSV files to {args.csv} ({len(log.vehicles)} vehicles, {len(log.t)} samples each)")
    return 0


def _progress(total_s: float) -> Callable[[float], None]:
    from tqdm import tqdm

    fmt = "{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} sim s [{elapsed}<{remaining}]"
    bar = tqdm(total=round(total_s, 3), desc="replay", file=sys.stderr, mininterval=0.5, bar_format=fmt,
               disable=None)  # no bar when stderr is not a terminal

    def update(t_s: float) -> None:
        bar.update(round(t_s - bar.n, 3))
        if t_s >= total_s - 1e-9:
            bar.close()

    return update


def _cmd_replay(args: argparse.Namespace) -> int:
    from rsv_engine.log.logfile import LogError, load_log, replay
    from rsv_engine.sim.simulation import SimulationError

    if args.tolerance is not None and not args.tolerance >= 0:
        raise CliError(f"--tolerance must be a non-negative number of metres, got {args.tolerance}")
    out = Path(args.out)
    try:
        log = load_log(args.file, require_finished=not args.partial)
        t_end = float(log.t[-1]) if len(log.t) else 0.0
        report = replay(log, progress=_progress(t_end) if t_end > 0 else None)
    except LogError as exc:
        raise _log_error(exc) from None
    except SimulationError as exc:  # the recorded run blew up again (or only now): one line, exit 1
        print(f"rsv replay: replay failed: {exc}", file=sys.stderr)
        return 1
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / "replay.json").write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    except OSError as exc:
        raise CliError(f"--out {args.out}: cannot write replay.json ({exc.strerror})") from None
    worst = report["worst"]
    where = f" (t = {worst['t_s']:.2f} s, {worst['vehicle']})" if worst and report["max_position_deviation_m"] else ""
    print(
        f"replayed {report['t_end_s']:.1f} s with {report['n_edits']} edits: largest position deviation "
        f"{report['max_position_deviation_m']!r} m{where} over {report['n_compared']} samples x "
        f"{report['n_vehicles']} vehicles; wrote {out / 'replay.json'}"
    )
    recorded = report["engine_fingerprint_recorded"]
    if recorded is not None and recorded != report["engine_fingerprint"]:
        print(
            f"note: the engine code differs from the one that wrote the log (fingerprint {recorded}, now "
            f"{report['engine_fingerprint']}): a deviation is expected",
            file=sys.stderr,
        )
    if args.tolerance is not None and report["max_position_deviation_m"] > args.tolerance:
        print(f"rsv replay: deviation exceeds the tolerance of {args.tolerance} m", file=sys.stderr)
        return 1
    return 0
