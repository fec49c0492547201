"""Sweeps: start (a base scenario x axes), list, progress, results (JSON/CSV/Parquet), plots, cancel, open a run."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Path, Query, Request, Response, status
from fastapi.responses import FileResponse
from pydantic import BaseModel
from starlette.background import BackgroundTask
from starlette.concurrency import run_in_threadpool

from server.api.deps import OffsetQuery, PageLimitQuery
from server.models import Message, RunPublic
from server.sweeps.manager import ACTIVE, FORMATS, SweepManager
from server.sweeps.spec import ServiceSweepSpec
from server.sweeps.store import SweepRecord

__all__ = ["router"]

router = APIRouter(prefix="/api/sweeps", tags=["sweeps"])

SweepIdDep = Annotated[str, Path(pattern=r"^[0-9a-f]{32}$", description="sweep id (uuid4 hex)")]
IndexDep = Annotated[int, Path(ge=0, le=1_000_000, description="the run's row index in the table")]
NOT_FOUND: dict[int | str, dict[str, object]] = {404: {"model": Message, "description": "unknown sweep"}}
BAD_BODY: dict[int | str, dict[str, object]] = {
    400: {"model": Message, "description": "the body could not be read (not UTF-8 JSON)"},
    413: {"model": Message, "description": "request body above RSV_MAX_BODY_BYTES"},
    409: {"model": Message, "description": "the server is shutting down"},
    429: {"model": Message, "description": "RSV_MAX_ACTIVE_SWEEPS sweeps are active"},
    507: {"model": Message, "description": "the data dir's free space is below RSV_MIN_FREE_MB"},
}
CONFLICT: dict[int | str, dict[str, object]] = {
    409: {"model": Message, "description": "not possible in the sweep's current state"}
}


class SweepPublic(BaseModel):
    """A sweep and its progress."""

    id: str
    name: str
    status: Literal["queued", "running", "finished", "cancelled", "interrupted", "failed"]
    created: datetime
    updated: datetime
    total: int
    done: int
    failed: int
    eta_s: float | None
    error: str | None
    logs: str
    columns: list[str]
    spec: dict[str, Any]


class SweepList(BaseModel):
    items: list[SweepPublic]
    total: int
    offset: int
    limit: int


def _pub(rec: SweepRecord) -> SweepPublic:
    return SweepPublic(id=rec.id, name=rec.name, status=rec.status, created=rec.created,  # type: ignore[arg-type]
                       updated=rec.updated, total=rec.total, done=rec.done, failed=rec.failed, eta_s=rec.eta_s,
                       error=rec.error, logs=rec.logs, columns=rec.columns, spec=rec.spec)


def _sweeps(request: Request) -> SweepManager:
    return request.app.state.sweeps


@router.post("", response_model=SweepPublic, status_code=status.HTTP_201_CREATED, responses=BAD_BODY,
             summary="Start a sweep")
def create_sweep(
    body: ServiceSweepSpec, request: Request, response: Response,
    logs: Annotated[Literal["none", "failed", "all"], Query(description="keep MCAP logs of these runs")] = "failed",
) -> SweepPublic:
    """Validate every generated scenario (422 naming the axis), then run them on the service's pool."""
    rec = _sweeps(request).create(body, logs=logs)
    response.headers["Location"] = f"/api/sweeps/{rec.id}"
    return _pub(rec)


@router.get("", response_model=SweepList, summary="List sweeps (newest first)")
def list_sweeps(
    request: Request,
    offset: OffsetQuery = 0,
    limit: PageLimitQuery = 50,
) -> SweepList:
    items, total = _sweeps(request).list(offset=offset, limit=limit)
    return SweepList(items=[_pub(r) for r in items], total=total, offset=offset, limit=limit)


@router.get("/{sweep_id}", response_model=SweepPublic, responses=NOT_FOUND, summary="One sweep and its progress")
def read_sweep(sweep_id: SweepIdDep, request: Request) -> SweepPublic:
    return _pub(_sweeps(request).get(sweep_id))


@router.get("/{sweep_id}/results", responses={**NOT_FOUND, 200: {"content": {t: {} for t in FORMATS.values()}}},
            summary="The table: a row per run (axis values, metrics, status)")
def read_results(
    sweep_id: SweepIdDep, request: Request,
    format: Annotated[Literal["json", "csv", "parquet"], Query(description="json, csv or parquet")] = "json",
) -> Any:
    mgr = _sweeps(request)
    if format == "json":
        return mgr.rows(sweep_id)
    path = mgr.table_file(sweep_id, format)
    cleanup = BackgroundTask(path.unlink, missing_ok=True) if path.name.startswith(".results-") else None
    return FileResponse(path, media_type=FORMATS[format], filename=f"sweep-{sweep_id[:8]}.{format}",
                        background=cleanup)


@router.get("/{sweep_id}/plots", response_model=list[str], responses=NOT_FOUND, summary="Names of the PNG plots")
def list_plots(sweep_id: SweepIdDep, request: Request) -> list[str]:
    return _sweeps(request).plots(sweep_id)


@router.get("/{sweep_id}/plots/{name}", responses={**NOT_FOUND, 200: {"content": {"image/png": {}}}},
            response_class=FileResponse, summary="One PNG plot")
def read_plot(sweep_id: SweepIdDep, name: Annotated[str, Path(max_length=120)], request: Request) -> FileResponse:
    return FileResponse(_sweeps(request).plot_path(sweep_id, name), media_type="image/png")


@router.get("/{sweep_id}/runs/{index}/summary", responses={**NOT_FOUND, **CONFLICT}, summary="One run's summary")
def read_run_summary(sweep_id: SweepIdDep, index: IndexDep, request: Request) -> dict[str, Any]:
    return _sweeps(request).run_summary(sweep_id, index)


@router.post("/{sweep_id}/runs/{index}/open", response_model=RunPublic, status_code=status.HTTP_201_CREATED,
             responses={**NOT_FOUND, **CONFLICT, 429: {"model": Message, "description": "too many active runs"}},
             summary="Re-run one row as a service batch run (for the review)")
def open_run(sweep_id: SweepIdDep, index: IndexDep, request: Request) -> RunPublic:
    """The engine is deterministic: the batch run reproduces the row's run, with its MCAP log."""
    return _sweeps(request).open_run(sweep_id, index)


@router.post("/{sweep_id}/resume", response_model=SweepPublic, responses={**NOT_FOUND, **CONFLICT, 429: BAD_BODY[429],
                                                                            507: BAD_BODY[507]},
             summary="Continue a cancelled or interrupted sweep (finished runs are kept)")
def resume_sweep(sweep_id: SweepIdDep, request: Request) -> SweepPublic:
    return _pub(_sweeps(request).resume(sweep_id))


@router.delete("/{sweep_id}", responses={**NOT_FOUND, **CONFLICT, 200: {"model": SweepPublic}, 204: {}},
               summary="Cancel an active sweep (200), or remove an ended one (204)")
async def delete_sweep(sweep_id: SweepIdDep, request: Request) -> Any:
    """An active sweep's outstanding runs are cancelled (its finished runs and table stay); a sweep that has
    ended is removed with its files."""
    mgr = _sweeps(request)
    rec = mgr.get(sweep_id)
    if rec.status in ACTIVE:
        return _pub(await run_in_threadpool(mgr.cancel, sweep_id))
    await run_in_threadpool(mgr.delete, sweep_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)
