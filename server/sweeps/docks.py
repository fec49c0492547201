"""Dock planning jobs of the service (POST /api/plan-docks): `rsv plan-docks` on the service's pool, one thread per
job, the result in data_dir/dock_plans/<id>/ (plan.json, best_scenario.json, convergence.png)."""

from __future__ import annotations

import json
import logging
import shutil
import threading
import uuid
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from rsv_engine.mission.scenario import Scenario
from rsv_engine.sweep.plan_docks import dask_map, plan_docks, plot_convergence
from rsv_engine.sweep.run import SweepError
from server.core.limits import limit_error, scenario_limit_errors
from server.runs.manager import RunConflict, RunLimitError, RunNotFound, TooManyRuns
from server.runs.registry import utcnow
from server.sweeps.spec import ServiceBaseSpec, ServiceSweepSpec

__all__ = ["DockPlanCreate", "DockPlanJobs"]

log = logging.getLogger(__name__)


class DockPlanCreate(BaseModel):
    """A dock search: K docks (and optionally the fleet size) over a base scenario, by one metric."""

    model_config = ConfigDict(extra="forbid")

    base: ServiceBaseSpec
    docks: Annotated[int, Field(ge=1, le=50)]
    objective: Literal["availability", "coverage_fraction", "energy_margin_mv", "h_mean_rel", "h_p95_rel"] = (
        "availability")
    fleet: tuple[Annotated[int, Field(ge=1)], Annotated[int, Field(ge=1)]] | None = Field(
        None, description="also search the fleet size in [min, max]")
    duration_s: Annotated[float, Field(gt=0, le=86_400)] | None = Field(None, description="per candidate run")
    maxiter: Annotated[int, Field(ge=0, le=100)] = 10
    popsize: Annotated[int, Field(ge=1, le=50)] = 5
    seed: Annotated[int, Field(ge=0, lt=2**32)] = 0

    @model_validator(mode="after")
    def _fleet_ordered(self) -> DockPlanCreate:
        if self.fleet is not None and self.fleet[0] > self.fleet[1]:
            raise ValueError("fleet: min must be <= max")
        return self

    @property
    def budget(self) -> int:
        """Simulations DE runs at most: (maxiter + 1) * popsize * parameters, + 1 for the base's docks."""
        n = 2 * self.docks + (self.fleet is not None)
        return (self.maxiter + 1) * self.popsize * n + 1


class DockPlanJobs:
    """Dock plan jobs by id; `manager` is the SweepManager (its pool, settings and saved-plan loader)."""

    def __init__(self, manager: Any) -> None:
        self.manager = manager
        self.root: Path = manager.settings.data_dir / "dock_plans"
        self.root.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._stops: dict[str, threading.Event] = {}

    def _write(self, job_id: str, state: dict[str, Any]) -> None:
        d = self.root / job_id
        tmp = d / "job.json.tmp"
        tmp.write_text(json.dumps(state, indent=1, default=str), encoding="utf-8")
        tmp.replace(d / "job.json")

    def create(self, body: DockPlanCreate) -> dict[str, Any]:
        settings = self.manager.settings
        # The numbers of the request first (the budget of simulations, the fleet range): nothing is built.
        if body.budget > settings.max_sweep_runs:
            raise RunLimitError([limit_error(["body", "maxiter"], f"{body.budget} simulations, at most "
                                             f"{settings.max_sweep_runs} (RSV_MAX_SWEEP_RUNS)")])
        if body.fleet is not None and body.fleet[1] > settings.max_vehicles:
            raise RunLimitError([limit_error(["body", "fleet"], f"at most {settings.max_vehicles} vehicles")])
        try:
            base = self.manager.resolve(ServiceSweepSpec(base=body.base, axes=[{"path": "seed", "values": [0]}]))
        except SweepError as exc:
            loc: list[str | int] = ["body", *exc.field.split(".")]
            raise RunLimitError([limit_error(loc, exc.message, type_="value_error")]) from None
        probe = base if body.duration_s is None else base.model_copy(update={"duration_s": body.duration_s})
        errors = scenario_limit_errors(probe, settings, loc=["body", "base"])
        if errors:
            raise RunLimitError(errors)
        with self._lock:
            if len(self._stops) >= settings.max_active_dock_plans:
                raise TooManyRuns(f"{len(self._stops)} dock plans are running (RSV_MAX_ACTIVE_DOCK_PLANS): wait "
                                  "for one or cancel it")
        self.manager.runs._check_free_space()  # 507 below RSV_MIN_FREE_MB
        job_id = uuid.uuid4().hex
        (self.root / job_id).mkdir()
        state = {"id": job_id, "status": "running", "created": utcnow().isoformat(), "request": body.model_dump(),
                 "budget": body.budget, "history": [], "result": None, "error": None}
        self._write(job_id, state)
        stop = threading.Event()
        with self._lock:
            self._stops[job_id] = stop
        threading.Thread(target=self._run, args=(job_id, body, base, state, stop), daemon=True,
                         name=f"rsv-docks-{job_id[:8]}").start()
        return state

    def _run(self, job_id: str, body: DockPlanCreate, base: Scenario, state: dict[str, Any],
             stop: threading.Event) -> None:
        pool = self.manager.pool
        workers = dask_map(pool) if hasattr(pool, "gather") else (lambda f, xs: list(pool.map(f, xs)))

        def progress(entry: dict[str, float]) -> None:
            state["history"].append(entry)
            self._write(job_id, state)

        try:
            plan = plan_docks(base, k=body.docks, objective=body.objective, fleet=body.fleet,
                              duration_s=body.duration_s, maxiter=body.maxiter, popsize=body.popsize,
                              seed=body.seed, workers=workers, on_generation=progress, should_stop=stop.is_set)
            d = self.root / job_id
            (d / "best_scenario.json").write_text(plan.scenario.model_dump_json(indent=2), encoding="utf-8")
            plot_convergence(plan, d / "convergence.png")
            state["result"] = plan.to_dict()
            state["status"] = "cancelled" if stop.is_set() else "finished"
        except Exception as exc:
            log.exception("dock plan %s failed", job_id)
            state["status"], state["error"] = "failed", f"{type(exc).__name__}: {exc}"
        finally:
            self._write(job_id, state)
            with self._lock:
                self._stops.pop(job_id, None)

    def get(self, job_id: str) -> dict[str, Any]:
        path = self.root / job_id / "job.json"
        if len(job_id) != 32 or any(c not in "0123456789abcdef" for c in job_id) or not path.exists():
            raise RunNotFound("unknown dock plan")
        try:
            state = json.loads(path.read_text(encoding="utf-8"))
            if not isinstance(state, dict) or not isinstance(state.get("status"), str):
                raise ValueError("not a job state")
        except (OSError, ValueError) as exc:
            log.warning("dock plan %s skipped: job.json unreadable (%s)", job_id, exc)
            raise RunNotFound("unknown dock plan") from None
        with self._lock:
            if state["status"] == "running" and job_id not in self._stops:
                state["status"] = "interrupted"  # the server stopped during the search
        return state

    def list(self) -> list[dict[str, Any]]:
        out = []
        for d in sorted(self.root.iterdir(), key=lambda p: p.stat().st_mtime, reverse=True):
            try:
                out.append(self.get(d.name))
            except (RunNotFound, ValueError, OSError):
                continue
        return out

    def file(self, job_id: str, name: str) -> Path:
        self.get(job_id)
        path = self.root / job_id / name
        if not path.exists():
            raise RunConflict("no result yet")
        return path

    def cancel(self, job_id: str) -> dict[str, Any]:
        """Stop the search after the current generation (the best so far is kept)."""
        state = self.get(job_id)
        with self._lock:
            stop = self._stops.get(job_id)
        if stop is None:
            raise RunConflict(f"the dock plan has ended ({state['status']})")
        stop.set()
        return state

    def delete(self, job_id: str) -> None:
        """Remove an ended dock plan and its files."""
        state = self.get(job_id)
        with self._lock:
            if job_id in self._stops:
                raise RunConflict(f"the dock plan is {state['status']}: cancel it first")
        shutil.rmtree(self.root / job_id, ignore_errors=True)

    def shutdown(self) -> None:
        with self._lock:
            for stop in self._stops.values():
                stop.set()
