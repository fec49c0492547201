"""The run manager: creates, paces, edits, stops and persists runs; the one API for routes and the viewer."""

from __future__ import annotations

import dataclasses
import logging
import re
import shutil
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any, get_args

from rsv_engine.control.modes import MODE_NAMES
from rsv_engine.mission.edits import EditError, ParamEdit
from rsv_engine.mission.scenario import Scenario
from server.core.config import Settings
from server.core.limits import limit_error, scenario_limit_errors
from server.models import ACTIVE_STATUSES, EventPublic, RunDetail, RunMode, RunPublic, RunStatus
from server.runs.executor import DaskExecutor, Executor, ProcessExecutor, RunFuture, ThreadExecutor
from server.runs.frames import KEPT_EVENTS, FrameHub
from server.runs.live import LiveRun
from server.runs.logcap import cap_file, write_cap_file
from server.runs.plans import PlanStore
from server.runs.precheck import precheck_file
from server.runs.registry import Registry, RunRecord, utcnow
from server.runs.review import ReviewCache

__all__ = [
    "RUN_ID_RE",
    "RunConflict",
    "RunError",
    "RunLimitError",
    "RunManager",
    "RunNotFound",
    "InsufficientStorage",
    "TooManyRuns",
]

log = logging.getLogger(__name__)

RUN_ID_RE = re.compile(r"^[0-9a-f]{32}$")
_RECORD_FIELDS = frozenset(f.name for f in dataclasses.fields(RunRecord))


BATCH_FRAME_POLL_S = 0.5  # how often the server looks for a watched batch run's new progress frame


class _BatchFrames:
    """Hubs of the batch runs someone watches, fed by one thread with the progress frames their workers write."""

    def __init__(self, latest: Callable[[str], dict[str, Any] | None]) -> None:
        self._latest = latest
        self._lock = threading.Lock()
        self._hubs: dict[str, FrameHub] = {}
        self._thread: threading.Thread | None = None

    def hub(self, run_id: str) -> FrameHub:
        """The hub of `run_id` (made, and the polling thread started, on first use)."""
        with self._lock:
            hub = self._hubs.get(run_id)
            if hub is None:
                hub = self._hubs[run_id] = FrameHub()
                hub.latest = self._latest(run_id)
            if self._thread is None:
                self._thread = threading.Thread(target=self._poll, name="rsv-batch-frames", daemon=True)
                self._thread.start()
            return hub

    def end(self, run_id: str, status: str) -> None:
        """The run ended with `status`: its watchers are told, its hub forgotten."""
        with self._lock:
            hub = self._hubs.pop(run_id, None)
        if hub is not None:
            hub.end(status)

    def _poll(self) -> None:
        while True:
            with self._lock:
                hubs = list(self._hubs.items())
                if not hubs:
                    self._thread = None
                    return
            for run_id, hub in hubs:
                try:
                    frame = self._latest(run_id)
                except Exception:  # a half-written or vanished file: the next poll reads it
                    continue
                last = hub.latest
                if frame is not None and (last is None or frame.get("t_s") != last.get("t_s")):
                    hub.publish(frame)
            time.sleep(BATCH_FRAME_POLL_S)


class RunError(Exception):
    """Base of the manager's refusals; `status_code` is the HTTP status routes answer with."""

    status_code = 400

    def __init__(self, detail: str) -> None:
        super().__init__(detail)
        self.detail = detail


class RunNotFound(RunError):
    status_code = 404


class RunConflict(RunError):
    status_code = 409


class TooManyRuns(RunError):
    status_code = 429


class InsufficientStorage(RunError):
    """The data dir has less free space than RSV_MIN_FREE_MB: no new run."""

    status_code = 507


class RunLimitError(RunError):
    """Validation errors (FastAPI style entries with `loc`, `msg`, `type`): answered with 422."""

    status_code = 422

    def __init__(self, errors: list[dict[str, Any]]) -> None:
        super().__init__("; ".join(e["msg"] for e in errors))
        self.errors = errors


def _loc(field: str) -> list[str | int]:
    return [int(p) if p.isdigit() else p for p in field.split(".") if p]


def _metrics_from_summary(summary: dict[str, Any] | None, h: float | None = None) -> dict[str, Any]:
    """Latest metrics of an ended run, from its summary's final state."""
    if not summary:
        return {}
    final = summary.get("final") or {}
    energies = final.get("energies_mv") or []
    modes = final.get("modes") or []
    metrics: dict[str, Any] = {
        "t_s": summary.get("sim_time_s"),
        "H": final.get("H", h),
        "min_energy_mv": min(energies) if energies else None,
        "mean_energy_mv": sum(energies) / len(energies) if energies else None,
        "n_vehicles": summary.get("n_vehicles", len(energies)),
        "real_time_factor": summary.get("real_time_factor"),
    }
    for mode in MODE_NAMES:
        metrics[f"n_{mode.lower()}"] = sum(1 for m in modes if m == mode)
    return {k: v for k, v in metrics.items() if v is None or isinstance(v, int | float)}


def _valid_record(rec: RunRecord) -> bool:
    """Whether a decoded registry row has a status and mode the API knows (else it is skipped, with a warning)."""
    if rec.status in get_args(RunStatus) and rec.mode in get_args(RunMode):
        return True
    log.warning("run %s skipped: its registry row has status %r, mode %r", rec.id, rec.status, rec.mode)
    return False


class RunManager:
    """Runs by id: live ones on a thread each, batch ones on the executor, all recorded in the registry."""

    def __init__(self, settings: Settings, *, executor: Executor | None = None) -> None:
        self.settings = settings
        settings.logs_dir.mkdir(parents=True, exist_ok=True)
        settings.control_dir.mkdir(parents=True, exist_ok=True)
        self.registry = Registry(settings.registry_path, logs_dir=settings.logs_dir)
        self.plans = PlanStore(settings.registry_path)
        self.review_cache = ReviewCache()  # review indexes of ended runs' logs (routes/review.py)
        self._executor = executor
        self._lock = threading.RLock()
        self._live: dict[str, LiveRun] = {}
        self._batch: dict[str, RunFuture] = {}
        self._deleting: set[str] = set()
        self._batch_frames = _BatchFrames(self._batch_frame)
        self._closing = False
        self._shutdown_cause = ""
        self._unrecorded: dict[str, dict[str, Any]] = {}  # ends the registry could not take yet (disk full)

    # --- lifecycle --------------------------------------------------------------------------------------

    @property
    def executor(self) -> Executor:
        """The batch executor (created on first use: spawning a pool costs a second)."""
        with self._lock:
            if self._executor is None and self.settings.executor == "dask":
                self._executor = DaskExecutor(self.settings.control_dir, workers=self.settings.batch_workers,
                                              scheduler=self.settings.dask_scheduler)
            if self._executor is None:
                cls = ProcessExecutor if self.settings.batch_executor == "process" else ThreadExecutor
                self._executor = cls(self.settings.control_dir, workers=self.settings.batch_workers)
            return self._executor

    def start(self) -> int:
        """Mark runs left active by a dead server as interrupted and recover their logs; returns how many."""
        for stale in [*self.settings.control_dir.glob("*"), *self.scratch_dir.glob("*.mcap")]:
            stale.unlink(missing_ok=True)
        n = 0
        for rec in self.registry.list(limit=1_000_000, statuses=ACTIVE_STATUSES):
            n += 1
            note = f"the server stopped without a clean shutdown (died or killed) while the run was {rec.status}"
            fields: dict[str, Any] = {}
            path = self.log_path(rec.id)
            try:
                if path.exists():
                    fields = self._recover_in_place(path)
            except Exception as exc:
                log.warning("run %s: log not recoverable (%s)", rec.id, exc)
                path.unlink(missing_ok=True)
                note += f"; its log could not be recovered ({type(exc).__name__})"
            self.registry.update(rec.id, status="interrupted", error=note, **fields)
            log.info("run %s: interrupted (%s)", rec.id, note)
        return n

    def _recover_in_place(self, path: Path) -> dict[str, Any]:
        """Finish a cut log where it lies; returns what the registry learns from it (time reached, edits)."""
        from rsv_engine.log.logfile import log_info, recover

        if path.stat().st_size == 0:
            raise ValueError("empty log")
        recover(path, path)
        info = log_info(path)
        fields: dict[str, Any] = {"sim_time_s": float(info["t_end_s"]), "n_edits": int(info["n_edits"])}
        if info.get("summary"):  # a batch worker that outlived the server finished its log with the summary
            fields["summary"] = info["summary"]
            fields["metrics"] = _metrics_from_summary(info["summary"])
        return fields

    def shutdown(self, timeout_s: float | None = None, *, cause: str | None = None) -> None:
        """Stop every run (their logs are finished) and mark them interrupted, with `cause` as their error
        (default: "the server was shut down"); used by the lifespan."""
        timeout = self.settings.shutdown_timeout_s if timeout_s is None else timeout_s
        with self._lock:
            self._closing = True
            self._shutdown_cause = cause or "the server was shut down"
            live = list(self._live.values())
            batch = list(self._batch)
            executor = self._executor
        for run in live:
            run.stop(reason="interrupted")
        if executor is not None:
            for run_id in batch:
                executor.request_stop(run_id)
        for run in live:
            if not run.join(timeout):
                log.error("live run %s did not stop within %.1f s", run.run_id, timeout)
        if executor is not None:
            executor.shutdown(wait=True)
        self._record_pending_ends()
        self.registry.close()
        self.plans.close()

    # --- paths ------------------------------------------------------------------------------------------

    @property
    def scratch_dir(self) -> Path:
        """Where log copies of active runs are made for download (emptied at start-up)."""
        return self.settings.data_dir / "tmp"

    @staticmethod
    def check_id(run_id: str) -> str:
        """`run_id` if it looks like a run id (uuid4 hex), else RunNotFound: nothing else reaches a path."""
        if not isinstance(run_id, str) or not RUN_ID_RE.fullmatch(run_id):
            raise RunNotFound("unknown run")
        return run_id

    def log_path(self, run_id: str) -> Path:
        """Where the log of `run_id` lives."""
        return self.settings.logs_dir / f"{self.check_id(run_id)}.mcap"

    def _record(self, run_id: str) -> RunRecord:
        rec = self.registry.get(self.check_id(run_id))
        if rec is None or not _valid_record(rec):
            raise RunNotFound("unknown run")
        return rec

    # --- creating ---------------------------------------------------------------------------------------

    def validate_scenario(self, scenario: Scenario, *, loc: list[str | int]) -> None:
        """Raise RunLimitError if `scenario` exceeds a configured limit."""
        errors = scenario_limit_errors(scenario, self.settings, loc=loc)
        if errors:
            raise RunLimitError(errors)

    def create(
        self, scenario: Scenario, *, mode: str = "live", speed: float = 1.0, name: str | None = None,
        source: str | None = None, precheck: bool = False,
    ) -> RunPublic:
        """Start a run (live: paced thread; batch: executor). Raises TooManyRuns, RunLimitError.

        `name` defaults to the scenario's; `source` says where it came from ("preset:paper", "plan:<id>", ...).
        `precheck`: the run's thread or worker runs the plan-time check before simulating and fails the run with
        the findings if the plan is infeasible (server/runs/precheck.py).
        """
        self.validate_scenario(scenario, loc=["body", "scenario"])
        if self._unrecorded:
            self._record_pending_ends()
        if speed > self.settings.max_speed:
            raise RunLimitError([limit_error(["body", "speed"], f"at most {self.settings.max_speed} (RSV_MAX_SPEED)")])
        self._check_free_space()
        with self._lock:
            if self._closing:
                raise RunConflict("the server is shutting down")
            if len(self._live) + len(self._batch) >= self.settings.max_concurrent_runs:
                raise TooManyRuns(
                    f"{self.settings.max_concurrent_runs} runs are active (RSV_MAX_CONCURRENT_RUNS): stop one or wait"
                )
            run_id = uuid.uuid4().hex
            now = utcnow()
            rec = RunRecord(
                id=run_id,
                mode=mode,
                status="running" if mode == "live" else "queued",
                name=name or scenario.name,
                created=now,
                updated=now,
                speed=speed,
                duration_s=scenario.duration_s,
                scenario=scenario.model_dump(mode="json"),
                source=source,
            )
            self.registry.put(rec)
            path = self.log_path(run_id)
            try:
                if mode == "live":
                    run = LiveRun(
                        run_id,
                        scenario,
                        path,
                        speed=speed,
                        frame_rate_hz=self.settings.frame_rate_hz,
                        on_end=self._live_ended,
                        max_log_mb=self.settings.max_log_mb,
                        precheck=precheck,
                    )
                    self._live[run_id] = run
                    run.start()
                else:
                    write_cap_file(self.settings.control_dir, run_id, self.settings.max_log_mb)
                    if precheck:
                        precheck_file(self.settings.control_dir, run_id).touch()
                    fut = self.executor.submit(run_id, scenario, path)
                    self._batch[run_id] = fut
                    fut.add_done_callback(lambda f, rid=run_id: self._batch_ended(rid, f))
            except Exception as exc:
                log.exception("run %s could not start", run_id)
                self._live.pop(run_id, None)
                self._batch.pop(run_id, None)
                failed = self.registry.update(run_id, status="failed", error=f"could not start: {type(exc).__name__}")
                assert failed is not None
        return self.get(run_id)

    def _check_free_space(self) -> None:
        """InsufficientStorage (507) when the data dir's free space is below RSV_MIN_FREE_MB."""
        free_mb = shutil.disk_usage(self.settings.data_dir).free / 2**20
        if free_mb < self.settings.min_free_mb:
            raise InsufficientStorage(
                f"the data dir has {free_mb:.0f} MB free, below {self.settings.min_free_mb:g} MB (RSV_MIN_FREE_MB): "
                "delete runs or free space"
            )

    # --- ends (on run threads / executor callbacks) -----------------------------------------------------

    def _live_ended(self, run: LiveRun, status: str, summary: dict[str, Any] | None, error: str | None) -> None:
        frames = run.frames
        metrics = dict(frames.metrics) or _metrics_from_summary(summary)
        if summary and summary.get("real_time_factor") is not None:
            metrics["real_time_factor"] = summary["real_time_factor"]
        if status == "interrupted" and error is None:
            error = self._interrupted_note()
        self._finalise(
            run.run_id,
            status=status,
            error=error,
            sim_time_s=run.sim_time_s,
            summary=summary,
            metrics=metrics,
            events=list(frames.events),
            n_events=frames.n_events,
            n_edits=frames.n_edits,
            edits=run.edits,
        )

    def _batch_ended(self, run_id: str, fut: RunFuture) -> None:
        with self._lock:
            closing = self._closing
        if getattr(fut, "cancelled", lambda: False)():
            status = "interrupted" if closing else "stopped"
            note = f"{self._interrupted_note()} before a worker started it" if closing else None
            self._finalise(run_id, status=status, error=note)
            return
        try:
            out = fut.result()
        except Exception as exc:
            log.error("batch run %s failed: %s", run_id, exc)
            self._finalise(run_id, status="failed", error=f"{type(exc).__name__}: {exc}")
            return
        events = out.get("events") or []
        status, error = "finished", None
        if out.get("error"):  # the engine, the log cap or the disk: failed at the time it reached
            status, error = "failed", str(out["error"])
            log.error("batch run %s failed at t = %.1f s: %s", run_id, float(out.get("sim_time_s", 0.0)), error)
        elif out.get("stopped"):
            status = "interrupted" if closing else "stopped"
            error = self._interrupted_note() if status == "interrupted" else None
        self._finalise(
            run_id,
            status=status,
            error=error,
            sim_time_s=float(out.get("sim_time_s", 0.0)),
            summary=out.get("summary"),
            metrics=_metrics_from_summary(out.get("summary"), out.get("H")),
            events=events[-KEPT_EVENTS:],
            n_events=len(events),
            n_edits=int(out.get("n_edits", 0)),
        )

    def _record_pending_ends(self) -> None:
        """Write the ends the registry refused before (a full disk); those that fail again stay pending."""
        with self._lock:
            pending = list(self._unrecorded.items())
        for run_id, fields in pending:
            try:
                with self._lock:
                    self.registry.update(run_id, **fields)
                    self._unrecorded.pop(run_id, None)
            except Exception as exc:
                log.warning("run %s: its end is still not recorded (%s)", run_id, exc)
                return

    def _interrupted_note(self) -> str:
        with self._lock:
            return self._shutdown_cause or "the server was shut down"

    def _finalise(self, run_id: str, **fields: Any) -> None:
        # The registry first, then the in-memory entry: a reader never sees the run gone and not yet recorded.
        with self._lock:
            deleting = run_id in self._deleting
        cap_file(self.settings.control_dir, run_id).unlink(missing_ok=True)
        precheck_file(self.settings.control_dir, run_id).unlink(missing_ok=True)
        try:
            if deleting:
                self.log_path(run_id).unlink(missing_ok=True)
                self.registry.delete(run_id)
            else:
                with self._lock:  # ordered after _public's queued -> running write (never over the end)
                    self.registry.update(run_id, **fields)
        except Exception:
            # A full disk refuses the registry's write too: the end is kept in memory (and served) and
            # written at the next chance, so the row never stays `running` for a run that has ended.
            log.exception("run %s: could not record its end (kept in memory, retried later)", run_id)
            if not deleting:
                with self._lock:
                    self._unrecorded[run_id] = fields
        finally:
            with self._lock:
                self._live.pop(run_id, None)
                self._batch.pop(run_id, None)
                self._deleting.discard(run_id)
            self._batch_frames.end(run_id, str(fields.get("status", "failed")))

    # --- reading ----------------------------------------------------------------------------------------

    def _public(self, rec: RunRecord) -> RunPublic:
        with self._lock:
            pending = self._unrecorded.get(rec.id)
        if pending is not None:
            rec = rec.with_(**{k: v for k, v in pending.items() if k in _RECORD_FIELDS})
        status, sim_time, speed = rec.status, rec.sim_time_s, rec.speed
        with self._lock:
            live = self._live.get(rec.id)
            fut = self._batch.get(rec.id)
        if live is not None:
            sim_time, speed = live.sim_time_s, live.speed
            # An ended live run shows its end once _live_ended has recorded it: status and error together (the
            # thread sets its status a moment before; a client would see "failed" with no error meanwhile).
            if live.status in ACTIVE_STATUSES:
                status = live.status
        elif fut is not None:
            # A process pool marks a future running once it is handed to the call queue, a worker or not; a
            # worker has started the run when its log exists (the recorder creates it first thing).
            if fut.running() and self.log_path(rec.id).exists():
                status = "running"
                if rec.status == "queued":  # the registry learns it too (list filters by status)
                    with self._lock:
                        if not fut.done():  # (done: its end is being recorded, which must win)
                            self.registry.update(rec.id, status="running")
                progress = self.executor.progress(rec.id)
                sim_time = progress if progress is not None else sim_time
        return RunPublic(
            id=rec.id,
            status=status,  # type: ignore[arg-type]
            mode=rec.mode,  # type: ignore[arg-type]
            name=rec.name,
            created=rec.created,
            updated=rec.updated,
            speed=speed,
            sim_time_s=sim_time,
            duration_s=rec.duration_s,
            error=rec.error,
            source=rec.source,
            source_name=self._source_name(rec.source),
        )

    def _source_name(self, source: str | None) -> str | None:
        if not source:
            return None
        kind, _, ref = source.partition(":")
        if kind == "preset":
            return ref
        if kind == "plan":
            plan = self.plans.get(ref)
            return plan.name if plan is not None else "(deleted plan)"
        if kind == "run":
            rec = self.registry.get(ref)
            return rec.name if rec is not None else "(deleted run)"
        return None

    def _public_or_skip(self, rec: RunRecord) -> RunPublic | None:
        """`_public`, or None (with a warning) for a record whose fields are out of the API's range."""
        try:
            return self._public(rec)
        except ValueError as exc:  # pydantic's ValidationError is a ValueError
            log.warning("run %s skipped from the list: its registry row is invalid (%s)", rec.id, exc)
            return None

    def list_runs(
        self, *, offset: int = 0, limit: int = 1000, status: str | None = None, search: str | None = None
    ) -> list[RunPublic]:
        """Runs, newest first (with `status`; `search`: a substring of the name or id)."""
        statuses = None if status is None else [status]
        recs = self.registry.list(offset=offset, limit=limit, statuses=statuses, search=search)
        return [pub for r in recs if (pub := self._public_or_skip(r)) is not None]

    def count(self, *, status: str | None = None, search: str | None = None) -> int:
        """How many runs (with `status`, matching `search`)."""
        return self.registry.count(statuses=None if status is None else [status], search=search)

    def rename(self, run_id: str, name: str) -> RunPublic:
        """Give a run a new name."""
        self._record(run_id)
        self.registry.update(run_id, name=name)
        return self.get(run_id)

    def get(self, run_id: str) -> RunPublic:
        """One run; RunNotFound if unknown."""
        return self._public(self._record(run_id))

    def detail(self, run_id: str) -> RunDetail:
        """One run with its latest metrics and events."""
        rec = self._record(run_id)
        pub = self._public(rec)
        with self._lock:
            live = self._live.get(rec.id)
        if live is not None:
            frames = live.frames
            metrics, events = dict(frames.metrics), list(frames.events)
            n_events, n_edits = frames.n_events, frames.n_edits
            edits = live.edits
        else:
            edits = self._ended_edits(rec)
            metrics, events, n_events, n_edits = rec.metrics or {}, rec.events, rec.n_events, rec.n_edits
            if pub.status == "running" and pub.mode == "batch":
                metrics = {"t_s": pub.sim_time_s}
        return RunDetail(
            **pub.model_dump(),
            metrics=metrics,
            n_events=n_events,
            events=[EventPublic.model_validate(e) for e in events],
            n_edits=n_edits,
            has_log=self.log_path(rec.id).exists(),
            scenario=rec.scenario,
            edits=edits,
        )

    def _ended_edits(self, rec: RunRecord) -> list[dict[str, Any]]:
        """The applied edits of a run that is not live: recorded at its end, else read from its log's /params."""
        if rec.edits is not None:
            return rec.edits
        if rec.n_edits == 0:
            return []
        try:  # an interrupted run (the server died): its log was recovered at start-up
            from server.runs.review import log_edits

            return log_edits(self.log_path(rec.id))
        except Exception as exc:
            log.warning("run %s: edits not readable from its log (%s)", rec.id, exc)
            return []

    def scenario(self, run_id: str) -> Scenario:
        """The run's current scenario (with the live edits applied so far): ready to run again."""
        rec = self._record(run_id)
        with self._lock:
            live = self._live.get(run_id)
        if live is not None:
            return live.current_scenario
        from rsv_engine.mission.edits import apply_edit

        scenario = Scenario.model_validate(rec.scenario)
        for record in self._ended_edits(rec):
            edit = ParamEdit.model_validate(record["edit"])
            if edit.model_copy(update={"speed": None}).is_empty():
                continue
            scenario = apply_edit(scenario, edit.model_copy(update={"speed": None}))
        return scenario

    def summary(self, run_id: str) -> dict[str, Any]:
        """The summary of an ended run; RunConflict while it runs or if it has none."""
        rec = self._record(run_id)
        if rec.summary is not None:
            return rec.summary
        pub = self._public(rec)
        with self._lock:
            active = run_id in self._live or run_id in self._batch
        summary = None if active else self._summary_from_log(run_id)
        if summary is None:
            raise RunConflict(f"no summary: the run is {pub.status}")
        return summary

    def _summary_from_log(self, run_id: str) -> dict[str, Any] | None:
        """The /summary message of an ended run's log (then kept in the registry), None if it has none."""
        from rsv_engine.log.logfile import log_info

        path = self.log_path(run_id)
        try:
            summary = log_info(path).get("summary") if path.exists() else None
        except Exception as exc:  # an unreadable log has no summary to serve
            log.warning("run %s: no summary from its log (%s)", run_id, exc)
            return None
        if summary:
            self.registry.update(run_id, summary=summary)
        return summary or None

    def latest_frame(self, run_id: str) -> dict[str, Any] | None:
        """The last frame of an active run (live: its stream's; batch: its worker's progress frame), else None."""
        self._record(run_id)
        with self._lock:
            live = self._live.get(run_id)
            batch = run_id in self._batch
        if live is not None:
            return live.hub.latest
        return self._batch_frame(run_id) if batch else None

    def _batch_frame(self, run_id: str) -> dict[str, Any] | None:
        with self._lock:
            if run_id not in self._batch:
                return None
            executor = self._executor
        latest = getattr(executor, "latest_frame", None)
        return None if latest is None else latest(run_id)

    def subscribe(
        self,
        run_id: str,
        callback: Callable[[Any], None],
        *,
        text: bool = False,
        on_end: Callable[[str], None] | None = None,
    ) -> Callable[[], None]:
        """Call `callback(frame)` (or its JSON text) on the sim thread at the frame rate; returns unsubscribe.

        A batch run's frames are its worker's progress frames (about one a second, FRAME_PERIOD_S), then its end.
        """
        # A run that is not active calls `on_end(status)` at once (with its final status) and nothing else.
        rec = self._record(run_id)
        with self._lock:
            live = self._live.get(run_id)
            batch_hub = self._batch_frames.hub(run_id) if run_id in self._batch else None
        if batch_hub is not None:
            return batch_hub.subscribe(callback, text=text, on_end=on_end)
        if live is None:
            rec = self._record(run_id)  # read again: a run that ended meanwhile has its final status now
            if on_end is not None:
                on_end(rec.status)
            return lambda: None
        return live.hub.subscribe(callback, text=text, on_end=on_end)

    def n_subscribers_allowed(self) -> int:
        """WebSocket clients allowed per run."""
        return self.settings.max_ws_clients

    # --- controlling ------------------------------------------------------------------------------------

    def _live_run(self, run_id: str, action: str) -> LiveRun:
        rec = self._record(run_id)
        with self._lock:
            live = self._live.get(run_id)
        if live is None or live.status not in ACTIVE_STATUSES:
            if rec.mode == "batch" and rec.status in ACTIVE_STATUSES:
                raise RunConflict(f"a batch run cannot {action}")
            raise RunConflict(f"the run has ended ({self._public(rec).status})")
        return live

    def pause(self, run_id: str) -> RunPublic:
        """Pause a live run (idempotent)."""
        self._live_run(run_id, "be paused").pause()
        self.registry.update(run_id, status="paused")
        return self.get(run_id)

    def resume(self, run_id: str) -> RunPublic:
        """Resume a paused live run (idempotent)."""
        self._live_run(run_id, "be resumed").resume()
        self.registry.update(run_id, status="running")
        return self.get(run_id)

    def stop(self, run_id: str, *, wait_s: float = 5.0) -> RunPublic:
        """Stop a run; its log is finished. Waits up to `wait_s` for the end to be recorded."""
        self._halt(run_id, wait_s)
        return self.get(run_id)

    def _halt(self, run_id: str, wait_s: float) -> None:
        rec = self._record(run_id)
        with self._lock:
            live = self._live.get(run_id)
            fut = self._batch.get(run_id)
            if live is None and fut is None:
                raise RunConflict(f"the run has ended ({rec.status})")
        if live is not None:
            live.stop()
            live.join(wait_s)
        elif fut is not None:
            if not fut.cancel():
                self.executor.request_stop(run_id)
                try:
                    fut.result(timeout=wait_s)
                except Exception:
                    pass
        self._wait_recorded(run_id, wait_s)

    def _wait_recorded(self, run_id: str, wait_s: float) -> None:
        # The end is recorded by the run's own thread/callback right after it ends.
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            with self._lock:
                if run_id not in self._live and run_id not in self._batch:
                    return
            time.sleep(0.02)

    def delete(self, run_id: str) -> None:
        """Stop the run if active, then remove it and its log."""
        self._record(run_id)
        with self._lock:
            active = run_id in self._live or run_id in self._batch
            if active:
                self._deleting.add(run_id)
        if active:
            try:
                self._halt(run_id, 5.0)
            except (RunConflict, RunNotFound):  # it ended (and was removed) meanwhile
                pass
        with self._lock:
            still_active = run_id in self._live or run_id in self._batch
        if not still_active:
            self.review_cache.forget(self.log_path(run_id))
            self.log_path(run_id).unlink(missing_ok=True)
            self.registry.delete(run_id)
            with self._lock:
                self._deleting.discard(run_id)

    def edit(self, run_id: str, edit: ParamEdit) -> Scenario:
        """Validate `edit` (RunLimitError naming the field) and queue it for the next step of a live run."""
        live = self._live_run(run_id, "be edited")
        if edit.is_empty():
            raise RunLimitError([limit_error(["body"], "the edit changes nothing", type_="value_error")])
        if edit.speed is not None and edit.speed > self.settings.max_speed:
            raise RunLimitError([limit_error(["body", "speed"], f"at most {self.settings.max_speed} (RSV_MAX_SPEED)")])
        try:
            new = live.submit_edit(edit, check=lambda preview: self.validate_scenario(preview, loc=["body"]))
        except EditError as exc:
            raise RunLimitError([limit_error(["body", *_loc(exc.field)], exc.message, type_="value_error")]) from None
        if edit.speed is not None:
            self.registry.update(run_id, speed=edit.speed)
        return new

    def log_to_stream(self, run_id: str) -> tuple[Path, bool]:
        """(path, is_active): the log and whether it is still being written (then served up to its last flush,
        finished on the fly: `rsv_engine.log.logfile.readable_prefix`); no copy, whatever the clients."""
        self._record(run_id)
        return self._log_and_state(run_id)

    def _log_and_state(self, run_id: str) -> tuple[Path, bool]:
        """The run's log path and whether the run is active; 409 while it has no log yet, 404 if it never will."""
        path = self.log_path(run_id)
        with self._lock:
            active = run_id in self._live or run_id in self._batch
        if not path.exists():
            if active:
                raise RunConflict("the run has not written its log yet")
            raise RunNotFound("this run has no log")
        return path, active

    def log_for_download(self, run_id: str) -> tuple[Path, bool]:
        """(path, is_temporary): the finished log, or a recovered copy up to the last flush of an active run (for
        the review's index, which reads it whole; downloads stream instead: `log_to_stream`)."""
        rec = self._record(run_id)
        path, active = self._log_and_state(run_id)
        if not active:
            return path, False
        from rsv_engine.log.logfile import recover

        self.scratch_dir.mkdir(parents=True, exist_ok=True)
        copy = self.scratch_dir / f"{rec.id}-{uuid.uuid4().hex[:8]}.mcap"
        try:
            recover(path, copy)
        except Exception:
            copy.unlink(missing_ok=True)
            with self._lock:
                still_active = run_id in self._live or run_id in self._batch
            if not still_active and path.exists():  # it finished meanwhile
                return path, False
            raise RunConflict("the log has nothing readable yet (first flush pending)") from None
        return copy, True
