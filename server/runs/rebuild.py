"""`rsv serve --rebuild-registry`: a new run registry from the run logs (each holds /scenario and /summary)."""

# What a log holds comes back: the run id (file name), scenario (and its name), time reached, summary, events,
# edits. What it does not hold is lost with the old file and said so in the report: the run mode and
# speed (rebuilt runs are listed as batch runs at speed 0), where the run came from (`source`), saved plans and
# the other tables of the file.

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from server.core.config import Settings
from server.runs.frames import KEPT_EVENTS
from server.runs.registry import Registry, RunRecord

__all__ = ["RebuildReport", "rebuild_registry", "record_from_log"]

log = logging.getLogger(__name__)

END_TOLERANCE_S = 0.05  # a log within this of the scenario's duration reached its end


@dataclass
class RebuildReport:
    """What `rebuild_registry` did."""

    registry: Path
    moved_to: list[Path] = field(default_factory=list)
    runs: int = 0
    skipped: list[tuple[Path, str]] = field(default_factory=list)  # (log, why)

    def line(self) -> str:
        """One line for the console."""
        text = f"rebuilt {self.registry}: {self.runs} run(s) from the logs"
        if self.skipped:
            text += f", {len(self.skipped)} log(s) skipped (unreadable)"
        if self.moved_to:
            text += f"; the old file is kept as {self.moved_to[0]}"
        return text


def record_from_log(path: Path) -> RunRecord:
    """The registry record a run log implies (a cut log is recovered in place first). Raises on a bad log."""
    from rsv_engine.log.logfile import load_log, log_info, recover
    from server.runs.manager import RUN_ID_RE, _metrics_from_summary

    run_id = path.stem
    if not RUN_ID_RE.fullmatch(run_id):
        raise ValueError("the file name is not a run id")
    if not log_info(path)["finished"]:
        recover(path, path)
    data = load_log(path)
    if data.scenario is None:
        raise ValueError("no /scenario message")
    scenario: dict[str, Any] = data.scenario
    duration = float(scenario.get("duration_s", data.t_end_s))
    summary = data.summary
    mtime = path.stat().st_mtime
    status, error = "finished", None
    if summary is None:
        status, error = "interrupted", f"rebuilt from its log, cut at t = {data.t_end_s:.1f} s (no summary)"
    elif str(summary.get("status", "")) == "failed":
        status, error = "failed", str(summary.get("reason") or summary.get("error") or "failed (rebuilt from its log)")
    elif data.t_end_s < duration - END_TOLERANCE_S:
        status, error = "interrupted", f"rebuilt from its log, which ends at t = {data.t_end_s:.1f} s"
    events = [
        {"t_s": float(e.get("t_s", 0.0)), "kind": str(e.get("name", "")), "message": e.get("message")}
        for e in data.events
    ]
    return RunRecord(
        id=run_id,
        mode="batch",
        status=status,
        name=str(scenario.get("name", run_id)),
        created=datetime.fromtimestamp(mtime - data.wall_span_s, UTC),
        updated=datetime.fromtimestamp(mtime, UTC),
        speed=0.0,
        duration_s=duration,
        scenario=scenario,
        sim_time_s=float(summary.get("sim_time_s", data.t_end_s)) if summary else float(data.t_end_s),
        error=error,
        summary=summary,
        metrics=_metrics_from_summary(summary),
        events=events[-KEPT_EVENTS:],
        n_events=len(events),
        n_edits=len(data.edits),
        edits=list(data.edits) or None,
    )


def _move_aside(path: Path) -> list[Path]:
    """Rename the registry and its WAL/SHM files to `<name>.broken-<UTC time>`; returns the new paths."""
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    moved = []
    for p in (path, path.with_name(path.name + "-wal"), path.with_name(path.name + "-shm")):
        if p.exists():
            dst = p.with_name(f"{p.name}.broken-{stamp}")
            p.rename(dst)
            moved.append(dst)
    return moved


def rebuild_registry(settings: Settings) -> RebuildReport:
    """Move the registry aside and write a new one from `<data_dir>/logs/*.mcap`; a bad log is skipped."""
    path = settings.registry_path
    report = RebuildReport(registry=path, moved_to=_move_aside(path))
    registry = Registry(path)
    try:
        for log_path in sorted(settings.logs_dir.glob("*.mcap")):
            try:
                registry.put(record_from_log(log_path))
                report.runs += 1
            except Exception as exc:  # any unreadable log: skipped, named in the report
                reason = f"{type(exc).__name__}: {exc}"
                log.warning("rebuild: %s skipped (%s)", log_path, reason)
                report.skipped.append((log_path, reason))
    finally:
        registry.close()
    return report
