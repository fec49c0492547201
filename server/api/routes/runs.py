"""Runs: create, list, read, control (pause/resume/stop), edit live, download the log, delete."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated, Any, BinaryIO

from fastapi import APIRouter, Body, Query, Response, status
from fastapi.responses import FileResponse, StreamingResponse
from pydantic import BaseModel, ValidationError
from starlette.concurrency import run_in_threadpool

from rsv_engine.log.logfile import FINISHING_TAIL, readable_prefix
from rsv_engine.mission.edits import ParamEdit
from rsv_engine.mission.presets import get_preset
from rsv_engine.mission.scenario import Scenario
from rsv_engine.sim import feasibility
from server.api.deps import NOT_FOUND, ManagerDep, OffsetQuery, PageLimitQuery, RunIdDep
from server.core.limits import limit_error, path_graph_nodes
from server.models import (
    FindingPublic,
    Message,
    RunCreate,
    RunCreated,
    RunDetail,
    RunList,
    RunPublic,
    RunStatus,
    RunUpdate,
)
from server.runs.manager import RunConflict, RunLimitError, RunNotFound

__all__ = ["router"]

router = APIRouter(prefix="/api/runs", tags=["runs"])

# Reads are `async def`: served on the event loop, not the thread pool, so a burst of
# requests is 1 thread contending with the simulation threads for the GIL instead of 40. Routes that wait
# (create, pause, stop, delete, edit validation of large fleets, log copies) stay in the pool.

CONFLICT: dict[int | str, dict[str, object]] = {
    409: {"model": Message, "description": "not possible in the run's current state"}
}
TOO_LARGE: dict[int | str, dict[str, object]] = {
    400: {"model": Message, "description": "the body could not be read (not UTF-8 JSON)"},
    413: {"model": Message, "description": "request body above RSV_MAX_BODY_BYTES"},
}


class EditResult(BaseModel):
    """An accepted edit: applied at the next step, logged to /params, echoed in the stream."""

    run: RunPublic
    scenario: Scenario


@router.post(
    "",
    response_model=RunCreated,
    status_code=status.HTTP_201_CREATED,
    responses={
        **TOO_LARGE,
        409: {"model": Message, "description": "the server is shutting down"},
        422: {"description": "invalid, beyond the limits, or infeasible (each finding named; allow_infeasible)"},
        429: {"model": Message, "description": "RSV_MAX_CONCURRENT_RUNS runs are already active"},
        507: {"model": Message, "description": "the data dir's free space is below RSV_MIN_FREE_MB"},
    },
    summary="Start a run",
)
def create_run(body: RunCreate, manager: ManagerDep, response: Response) -> RunCreated:
    """Start a live (paced, streamed, editable) or batch (as fast as possible, on the pool) run.

    The plan-time check runs first: an infeasible plan is a 422 naming each finding unless `allow_infeasible`;
    doubtful findings come back as `warnings`. For water above RSV_SYNC_CHECK_MAX_PATH_NODES reflex corners the
    check would cost the request seconds: the run is accepted with `checking` and runs the check first, ending
    `failed` with the findings as its error if the plan is infeasible."""
    name, source = body.name, body.source
    if body.plan is not None:
        plan = manager.plans.get(body.plan)
        if plan is None:
            raise RunLimitError([limit_error(["body", "plan"], "unknown plan", type_="value_error")])
        scenario = Scenario.model_validate(plan.scenario)
        name, source = name or plan.name, f"plan:{plan.id}"
    elif body.scenario is not None:
        scenario = body.scenario
    else:
        scenario, source = get_preset(str(body.preset)), f"preset:{body.preset}"
    if body.duration_s is not None:
        try:
            scenario = Scenario.model_validate({**scenario.model_dump(), "duration_s": body.duration_s})
        except ValidationError as exc:
            errors = [limit_error(["body", "duration_s"], e["msg"], type_=e["type"]) for e in exc.errors()]
            raise RunLimitError(errors) from None
    manager.validate_scenario(scenario, loc=["body", "scenario"])  # the limits (cheap) before the check's water
    if path_graph_nodes(scenario) > manager.settings.sync_check_max_path_nodes:
        # Too costly for the request (server/runs/precheck.py): the run checks first and fails if infeasible.
        run = manager.create(scenario, mode=body.mode, speed=body.speed, name=name, source=source,
                             precheck=not body.allow_infeasible)
        response.headers["Location"] = f"/api/runs/{run.id}"
        return RunCreated(**run.model_dump(), checking=not body.allow_infeasible)
    report = feasibility.check(scenario)
    if report.infeasible and not body.allow_infeasible:
        # At the scenario's field whatever the source (a plan or preset too): the plan page marks it there.
        raise RunLimitError([
            limit_error(["body", "scenario", *f.loc], f"infeasible ({f.code}): {f.message}; allow_infeasible runs "
                        "it anyway",
                        type_="infeasible")
            for f in report.infeasible
        ])
    run = manager.create(scenario, mode=body.mode, speed=body.speed, name=name, source=source)
    response.headers["Location"] = f"/api/runs/{run.id}"
    warnings = [FindingPublic.of(f) for f in (*report.infeasible, *report.doubtful)]
    return RunCreated(**run.model_dump(), warnings=warnings)


@router.get("", response_model=RunList, summary="List runs (newest first)")
async def list_runs(
    manager: ManagerDep,
    offset: OffsetQuery = 0,
    limit: PageLimitQuery = 50,
    status: Annotated[RunStatus | None, Query(description="only runs with this status")] = None,
    search: Annotated[str | None, Query(max_length=120, description="a substring of the run's name or id")] = None,
) -> RunList:
    """A page of runs."""
    items = manager.list_runs(offset=offset, limit=limit, status=status, search=search)
    return RunList(items=items, total=manager.count(status=status, search=search), offset=offset, limit=limit)


@router.get("/{run_id}", response_model=RunDetail, responses=NOT_FOUND, summary="One run")
async def read_run(run_id: RunIdDep, manager: ManagerDep) -> RunDetail:
    """Status, simulated time, latest metrics and events."""
    return manager.detail(run_id)


@router.patch("/{run_id}", response_model=RunPublic, responses={**NOT_FOUND, **TOO_LARGE}, summary="Rename a run")
def update_run(run_id: RunIdDep, body: RunUpdate, manager: ManagerDep) -> RunPublic:
    """Change the run's name (any status)."""
    return manager.rename(run_id, body.name)


@router.get(
    "/{run_id}/scenario",
    response_model=Scenario,
    responses=NOT_FOUND,
    summary="The run's current scenario (edits applied)",
)
def read_run_scenario(run_id: RunIdDep, manager: ManagerDep) -> Scenario:
    """The scenario as submitted with every applied live edit: ready to POST as a new run or save as a plan."""
    return manager.scenario(run_id)


@router.get(
    "/{run_id}/summary",
    response_model=dict[str, Any],
    responses={**NOT_FOUND, 409: {"model": Message, "description": "the run has no summary (yet)"}},
    summary="The summary of an ended run",
)
async def read_summary(run_id: RunIdDep, manager: ManagerDep) -> dict[str, Any]:
    """The engine's summary (summary.json): events, coverage intervals, invariants, final state."""
    return manager.summary(run_id)


@router.post("/{run_id}/pause", response_model=RunPublic, responses={**NOT_FOUND, **CONFLICT}, summary="Pause")
def pause_run(run_id: RunIdDep, manager: ManagerDep) -> RunPublic:
    """Pause a live run after its current step (idempotent)."""
    return manager.pause(run_id)


@router.post("/{run_id}/resume", response_model=RunPublic, responses={**NOT_FOUND, **CONFLICT}, summary="Resume")
async def resume_run(run_id: RunIdDep, manager: ManagerDep) -> RunPublic:
    """Resume a paused live run (idempotent)."""
    return manager.resume(run_id)


@router.post("/{run_id}/stop", response_model=RunPublic, responses={**NOT_FOUND, **CONFLICT}, summary="Stop")
def stop_run(run_id: RunIdDep, manager: ManagerDep) -> RunPublic:
    """Stop an active run; its log is finished."""
    return manager.stop(run_id)


@router.delete(
    "/{run_id}",
    status_code=status.HTTP_204_NO_CONTENT,
    response_class=Response,
    responses=NOT_FOUND,
    summary="Delete a run",
)
def delete_run(run_id: RunIdDep, manager: ManagerDep) -> Response:
    """Stop the run if it is active, then remove it and its log."""
    manager.delete(run_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.patch(
    "/{run_id}/params",
    response_model=EditResult,
    responses={
        **NOT_FOUND,
        **TOO_LARGE,
        409: {"model": Message, "description": "the run is not an active live run"},
        422: {"description": "invalid edit: the detail names the field; the previous values are kept"},
    },
    summary="Edit a live run",
)
def edit_run(run_id: RunIdDep, edit: Annotated[ParamEdit, Body()], manager: ManagerDep) -> EditResult:
    """Density (replace, add/remove Gaussians), stations, gains, speed: validated now, applied next step."""
    scenario = manager.edit(run_id, edit)
    return EditResult(run=manager.get(run_id), scenario=scenario)


@router.get(
    "/{run_id}/log.mcap",
    response_class=FileResponse,
    responses={
        200: {
            "description": "the MCAP log (for an active run: streamed up to its last flush, finished on the fly)",
            "content": {"application/octet-stream": {"schema": {"type": "string", "format": "binary"}}},
        },
        **NOT_FOUND,
        409: {"model": Message, "description": "the run has not written a readable log yet"},
    },
    summary="Download the log",
)
async def download_log(run_id: RunIdDep, manager: ManagerDep) -> Response:
    """The run's MCAP log as a download. An active run's is streamed from the file being written, up to its
    last flush and finished on the fly (no summary section: readers read it front to back), so no client costs
    a copy on disk."""
    path, active = await run_in_threadpool(manager.log_to_stream, run_id)
    if not active:
        return FileResponse(path, media_type="application/octet-stream", filename=f"{run_id}.mcap")
    try:
        f = await run_in_threadpool(open, path, "rb")
    except FileNotFoundError:  # deleted since
        raise RunNotFound("this run has no log") from None
    try:
        length = await run_in_threadpool(readable_prefix, f)
    except BaseException:
        f.close()
        raise
    if length is None:
        f.close()
        raise RunConflict("the log has nothing readable yet (first flush pending)")
    return StreamingResponse(
        _prefix_then_tail(f, length),
        media_type="application/octet-stream",
        headers={"content-length": str(length + len(FINISHING_TAIL)),
                 "content-disposition": f'attachment; filename="{run_id}.mcap"'},
    )


def _prefix_then_tail(f: BinaryIO, length: int, piece: int = 1 << 20) -> Iterator[bytes]:
    """The first `length` bytes of `f` (whole records), then the records that finish an MCAP; closes `f`."""
    with f:
        f.seek(0)
        left = length
        while left > 0:
            data = f.read(min(piece, left))
            if not data:  # cannot happen (the log only grows): end the body short rather than hang
                return
            left -= len(data)
            yield data
        yield FINISHING_TAIL
