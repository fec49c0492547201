"""The sweep manager: validates and starts sweeps on the service's pool (Dask or processes), tracks progress in
the SQLite store, writes the results like `rsv sweep` (data_dir/sweeps/<id>/), cancels, resumes, deletes."""

from __future__ import annotations

import builtins
import json
import logging
import multiprocessing
import os
import re
import shutil
import threading
import uuid
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rsv_engine.mission.scenario import Scenario
from rsv_engine.sweep.run import (
    SweepError,
    SweepPoint,
    SweepSpec,
    engine_version,
    expand,
    resolve_base,
    result_rows,
    run_sweep,
    write_table,
)
from server.core.config import Settings
from server.core.limits import limit_error, scenario_limit_errors, scenario_size_errors
from server.runs.executor import worker_init
from server.runs.manager import RunConflict, RunLimitError, RunManager, RunNotFound, TooManyRuns
from server.runs.registry import utcnow
from server.sweeps.spec import sweep_size_errors
from server.sweeps.store import SweepRecord, SweepStore

__all__ = ["ACTIVE", "SweepManager"]

log = logging.getLogger(__name__)

ACTIVE = ("queued", "running")
_KEY_RE = re.compile(r"[0-9a-f]{8,64}")
FORMATS = {"csv": "text/csv", "parquet": "application/vnd.apache.parquet", "json": "application/json"}


def _loc(field: str) -> list[str | int]:
    return [int(p) if p.isdigit() else p for p in field.split(".") if p]


@dataclass
class _Job:
    sweep_id: str
    points: list[SweepPoint]
    stop: threading.Event = field(default_factory=threading.Event)
    thread: threading.Thread | None = None


class SweepManager:
    """Sweeps by id (uuid4 hex); one thread per active sweep feeds the shared pool and records results."""

    def __init__(self, settings: Settings, runs: RunManager) -> None:
        self.settings = settings
        self.runs = runs
        self.store = SweepStore(settings.registry_path)
        self.root = settings.data_dir / "sweeps"
        self.root.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._jobs: dict[str, _Job] = {}
        self._own_pool: Any = None
        self._closing = False
        from server.sweeps.docks import DockPlanJobs

        self.docks = DockPlanJobs(self)

    # --- lifecycle --------------------------------------------------------------------------------------

    def start(self) -> int:
        """Mark sweeps left active by a stopped server as interrupted (POST .../resume continues them)."""
        stale = self.store.active()
        for rec in stale:
            self.store.update(rec.id, status="interrupted", eta_s=None,
                              error="the server stopped during the sweep; POST /api/sweeps/{id}/resume continues it")
        return len(stale)

    def shutdown(self) -> None:
        with self._lock:
            self._closing = True
            jobs = list(self._jobs.values())
        for job in jobs:
            job.stop.set()
        self.docks.shutdown()
        for job in jobs:
            if job.thread is not None:
                job.thread.join(10.0)
        with self._lock:
            pool, self._own_pool = self._own_pool, None
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)
        self.store.close()

    @property
    def pool(self) -> Any:
        """The Dask client of the run manager's DaskExecutor (RSV_EXECUTOR=dask), else a pool of our own."""
        if self.settings.executor == "dask":
            return self.runs.executor.client  # type: ignore[attr-defined]
        with self._lock:
            if self._own_pool is None:
                n = self.settings.batch_workers
                if self.settings.batch_executor == "thread":
                    self._own_pool = ThreadPoolExecutor(max_workers=n, thread_name_prefix="rsv-sweep")
                else:
                    # The run workers' initializer: each watches the server and exits within seconds of its
                    # death (SIGKILL included), so no sweep worker outlives it.
                    self._own_pool = ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("spawn"),
                                                         initializer=worker_init, initargs=(os.getpid(),))
            return self._own_pool

    def dir(self, sweep_id: str) -> Path:
        return self.root / sweep_id

    # --- creating ---------------------------------------------------------------------------------------

    def _plan(self, plan_id: str) -> dict[str, Any]:
        plans = getattr(self.runs, "plans", None)
        rec = None if plans is None else plans.get(plan_id)
        if rec is None:
            raise SweepError("base.plan", f"unknown saved plan '{plan_id}'")
        sc = rec.scenario
        return sc.model_dump(mode="json") if isinstance(sc, Scenario) else dict(sc)

    def _check(self, scenario: Scenario) -> None:
        errors = scenario_limit_errors(scenario, self.settings, loc=[])
        if errors:
            e = errors[0]
            raise ValueError(f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}")

    def _expand(self, spec: SweepSpec, base: Scenario) -> list[SweepPoint]:
        try:
            points = expand(spec, base, check=self._check)
        except SweepError as exc:
            raise RunLimitError([limit_error(["body", *_loc(exc.field)], exc.message, type_="value_error")]) from None
        if len(points) > self.settings.max_sweep_runs:
            raise RunLimitError([limit_error(["body", "axes"], f"{len(points)} runs, at most "
                                             f"{self.settings.max_sweep_runs} (RSV_MAX_SWEEP_RUNS)")])
        return points

    def resolve(self, spec: SweepSpec) -> Scenario:
        """The base scenario of `spec` after the checks that cost nothing (RunLimitError naming the field):
        the sizes the sweep multiplies first, then the base's own sizes, before a single run is built."""
        errors = sweep_size_errors(spec, self.settings)
        if errors:
            raise RunLimitError(errors)
        try:
            base = resolve_base(spec, plan_loader=self._plan)
        except SweepError as exc:
            raise RunLimitError([limit_error(["body", *_loc(exc.field)], exc.message, type_="value_error")]) from None
        where = next(k for k in ("preset", "plan", "scenario") if getattr(spec.base, k, None) is not None)
        errors = scenario_size_errors(base, self.settings, loc=["body", "base", where])
        if errors:
            raise RunLimitError(errors)
        return base

    def create(self, spec: SweepSpec, *, logs: str = "failed") -> SweepRecord:
        """Validate (RunLimitError naming the field), record and start a sweep."""
        base = self.resolve(spec)
        self._check_capacity()
        points = self._expand(spec, base)
        self._check_capacity()
        sweep_id = uuid.uuid4().hex
        out = self.dir(sweep_id)
        out.mkdir(parents=True)
        (out / "sweep.json").write_text(json.dumps({
            "spec": spec.model_dump(mode="json"), "base": base.model_dump(mode="json"),
            "engine_version": engine_version(), "n_runs": len(points), "logs": logs,
        }, indent=2) + "\n", encoding="utf-8")
        now = utcnow()
        rec = SweepRecord(id=sweep_id, name=spec.name, status="queued", created=now, updated=now,
                          spec=spec.model_dump(mode="json"), logs=logs, total=len(points),
                          columns=[a.column for a in spec.axes])
        self.store.create(rec, result_rows(points, [{"status": "pending"}] * len(points)))
        self._start(sweep_id, points)
        return self.get(sweep_id)

    def _check_capacity(self) -> None:
        """RunConflict while shutting down; TooManyRuns (429) at RSV_MAX_ACTIVE_SWEEPS active sweeps; 507 below
        RSV_MIN_FREE_MB (every run of a sweep writes its summary and, per `logs`, its log)."""
        with self._lock:
            if self._closing:
                raise RunConflict("the server is shutting down")
            if len(self._jobs) >= self.settings.max_active_sweeps:
                raise TooManyRuns(f"{len(self._jobs)} sweeps are active (RSV_MAX_ACTIVE_SWEEPS): wait for one "
                                  "or cancel it")
        self.runs._check_free_space()

    def resume(self, sweep_id: str) -> SweepRecord:
        """Continue an interrupted or cancelled sweep: only the runs not finished are run."""
        rec = self.get(sweep_id)
        if rec.status in ACTIVE:
            raise RunConflict(f"the sweep is {rec.status}")
        try:
            saved = json.loads((self.dir(sweep_id) / "sweep.json").read_text(encoding="utf-8"))
            spec = SweepSpec.model_validate(saved["spec"])
            base = Scenario.model_validate(saved["base"])
        except (OSError, ValueError, KeyError, TypeError) as exc:  # ValidationError and JSON errors included
            log.warning("sweep %s cannot resume: sweep.json unreadable (%s)", sweep_id, exc)
            raise RunConflict("the sweep's sweep.json is missing or unreadable: it cannot be resumed "
                              "(start it again)") from None
        self._check_capacity()
        points = self._expand(spec, base)
        self.store.update(sweep_id, status="queued", error=None)
        self._start(sweep_id, points)
        return self.get(sweep_id)

    def _start(self, sweep_id: str, points: list[SweepPoint]) -> None:
        job = _Job(sweep_id, points)
        job.thread = threading.Thread(target=self._run, args=(job,), name=f"rsv-sweep-{sweep_id[:8]}", daemon=True)
        with self._lock:
            self._jobs[sweep_id] = job
        job.thread.start()

    # --- running (on the sweep's thread) ----------------------------------------------------------------

    def _run(self, job: _Job) -> None:
        sid, out = job.sweep_id, self.dir(job.sweep_id)
        rec = self.store.get(sid)
        assert rec is not None
        by_index = {p.index: p for p in job.points}
        status, error = "finished", None

        def on_result(prog: Any, res: dict[str, Any]) -> None:
            if res:
                p = by_index[res["index"]]
                self.store.put_row(sid, result_rows([p], [res])[0])
            else:  # runs found finished in the directory (a resumed sweep)
                for p in job.points:
                    done = _finished(out, p)
                    if done is not None:
                        self.store.put_row(sid, result_rows([p], [done])[0])
            self.store.update(sid, status="running", done=prog.done, failed=prog.failed, eta_s=prog.eta_s())

        try:
            self.store.update(sid, status="running")
            records = run_sweep(job.points, out, pool=self.pool, logs=rec.logs,  # type: ignore[arg-type]
                                on_result=on_result, should_stop=job.stop.is_set)
            if job.stop.is_set():
                status = "interrupted" if self._closing else "cancelled"
            rows = result_rows(job.points, records)
            for r in rows:
                if r["status"] == "cancelled":
                    self.store.put_row(sid, r)
            self._write_outputs(sid, rows)
        except Exception as exc:
            log.exception("sweep %s failed", sid)
            status, error = "failed", f"{type(exc).__name__}: {exc}"
        finally:
            final = self.store.get(sid)
            if final is not None:
                self.store.update(sid, status=status, error=error, eta_s=None)
            with self._lock:
                self._jobs.pop(sid, None)

    def _write_outputs(self, sweep_id: str, rows: list[dict[str, Any]]) -> None:
        from rsv_engine.sweep.plots import plot_sweep

        rec = self.store.get(sweep_id)
        assert rec is not None
        out = self.dir(sweep_id)
        write_table(rows, out)
        (out / "results.json").write_text(json.dumps(rows, indent=1) + "\n", encoding="utf-8")
        plot_sweep(rows, rec.columns, out / "plots")

    # --- reading ----------------------------------------------------------------------------------------

    def get(self, sweep_id: str) -> SweepRecord:
        rec = self.store.get(sweep_id) if _is_id(sweep_id) else None
        if rec is None:
            raise RunNotFound("unknown sweep")
        return rec

    def list(self, *, offset: int = 0, limit: int = 50) -> tuple[list[SweepRecord], int]:
        return self.store.list(offset=offset, limit=limit)

    def rows(self, sweep_id: str) -> builtins.list[dict[str, Any]]:
        self.get(sweep_id)
        return self.store.rows(sweep_id)

    def table_file(self, sweep_id: str, fmt: str) -> Path:
        """results.csv / results.parquet / results.json of the rows so far (re-written while it runs)."""
        rec = self.get(sweep_id)
        out = self.dir(sweep_id)
        path = out / f"results.{fmt}"
        if rec.status in ACTIVE or not path.exists():
            rows = self.store.rows(sweep_id)
            tmp = out / f".partial-{uuid.uuid4().hex[:8]}"
            tmp.mkdir()
            try:
                write_table(rows, tmp)
                (tmp / "results.json").write_text(json.dumps(rows, indent=1) + "\n", encoding="utf-8")
                snapshot = out / f".results-{uuid.uuid4().hex[:8]}.{fmt}"
                (tmp / f"results.{fmt}").replace(snapshot)
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
            return snapshot
        return path

    def plots(self, sweep_id: str) -> builtins.list[str]:
        self.get(sweep_id)
        d = self.dir(sweep_id) / "plots"
        return sorted(p.name for p in d.glob("*.png")) if d.is_dir() else []

    def plot_path(self, sweep_id: str, name: str) -> Path:
        if name not in self.plots(sweep_id):
            raise RunNotFound("unknown plot")
        return self.dir(sweep_id) / "plots" / name

    def run_summary(self, sweep_id: str, index: int) -> dict[str, Any]:
        row = self._row(sweep_id, index)
        path = self.dir(sweep_id) / "runs" / row["key"] / "summary.json"
        if not path.exists():
            raise RunConflict(f"the run is {row['status']}: no summary")
        try:
            return json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            log.warning("sweep %s: summary of row %d unreadable (%s)", sweep_id, index, exc)
            raise RunConflict("the run's summary.json is unreadable") from None

    def _row(self, sweep_id: str, index: int) -> dict[str, Any]:
        self.get(sweep_id)
        row = self.store.row(sweep_id, index)
        if row is None:
            raise RunNotFound("unknown run index")
        # The key names a directory: only a run key (hex) is one, whatever a damaged row holds.
        if not isinstance(row.get("key"), str) or not _KEY_RE.fullmatch(row["key"]) or "status" not in row:
            log.warning("sweep %s: row %d is invalid (no run key), skipped", sweep_id, index)
            raise RunNotFound("unknown run index")
        return row

    # --- acting -----------------------------------------------------------------------------------------

    def open_run(self, sweep_id: str, index: int) -> Any:
        """Re-run one row of the sweep as a batch run of the service (with its log), for the review."""
        row = self._row(sweep_id, index)
        path = self.dir(sweep_id) / "runs" / row["key"] / "scenario.json"
        if not path.exists():
            raise RunConflict(f"the run is {row['status']}: open it once it has finished")
        try:
            scenario = Scenario.model_validate_json(path.read_bytes())
        except (OSError, ValueError) as exc:  # ValidationError included
            log.warning("sweep %s: scenario of row %d unreadable (%s)", sweep_id, index, exc)
            raise RunConflict("the run's scenario.json is unreadable: it cannot be opened") from None
        return self.runs.create(scenario, mode="batch")

    def cancel(self, sweep_id: str, *, wait_s: float = 10.0) -> SweepRecord:
        """Cancel the outstanding runs of an active sweep (finished ones stay)."""
        rec = self.get(sweep_id)
        with self._lock:
            job = self._jobs.get(sweep_id)
        if job is None:
            raise RunConflict(f"the sweep has ended ({rec.status})")
        job.stop.set()
        if job.thread is not None:
            job.thread.join(wait_s)
        return self.get(sweep_id)

    def delete(self, sweep_id: str) -> None:
        """Remove an ended sweep and its files."""
        rec = self.get(sweep_id)
        with self._lock:
            if sweep_id in self._jobs:
                raise RunConflict(f"the sweep is {rec.status}: cancel it first")
        self.store.delete(sweep_id)
        shutil.rmtree(self.dir(sweep_id), ignore_errors=True)


def _is_id(s: str) -> bool:
    return isinstance(s, str) and len(s) == 32 and all(c in "0123456789abcdef" for c in s)


def _finished(out: Path, point: SweepPoint) -> dict[str, Any] | None:
    from rsv_engine.sweep.run import finished

    return finished(out, point)
