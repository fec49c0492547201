"""Dock planning over REST: differential evolution of K dock positions (and the fleet size) on the service's pool."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path, Request, Response, status
from fastapi.responses import FileResponse

from server.models import Message
from server.runs.manager import RunConflict
from server.sweeps.docks import DockPlanCreate, DockPlanJobs

__all__ = ["router"]

router = APIRouter(prefix="/api/plan-docks", tags=["sweeps"])

JobIdDep = Annotated[str, Path(pattern=r"^[0-9a-f]{32}$", description="dock plan id (uuid4 hex)")]
NOT_FOUND: dict[int | str, dict[str, object]] = {404: {"model": Message, "description": "unknown dock plan"}}
CONFLICT: dict[int | str, dict[str, object]] = {
    409: {"model": Message, "description": "no result yet, or the plan has ended"}
}
BAD_BODY: dict[int | str, dict[str, object]] = {
    400: {"model": Message, "description": "the body could not be read (not UTF-8 JSON)"},
    413: {"model": Message, "description": "request body above RSV_MAX_BODY_BYTES"},
    429: {"model": Message, "description": "RSV_MAX_ACTIVE_DOCK_PLANS searches are running"},
    507: {"model": Message, "description": "the data dir's free space is below RSV_MIN_FREE_MB"},
}


def _jobs(request: Request) -> DockPlanJobs:
    return request.app.state.sweeps.docks


@router.post("", status_code=status.HTTP_201_CREATED, responses=BAD_BODY, summary="Start a dock search")
def create_plan(body: DockPlanCreate, request: Request, response: Response) -> dict[str, Any]:
    """422 naming the field for a bad base, limits or a budget above RSV_MAX_SWEEP_RUNS simulations."""
    state = _jobs(request).create(body)
    response.headers["Location"] = f"/api/plan-docks/{state['id']}"
    return state


@router.get("", summary="Dock searches (newest first)")
def list_plans(request: Request) -> list[dict[str, Any]]:
    return _jobs(request).list()


@router.get("/{job_id}", responses=NOT_FOUND, summary="A dock search: progress per generation, result")
def read_plan(job_id: JobIdDep, request: Request) -> dict[str, Any]:
    return _jobs(request).get(job_id)


@router.get("/{job_id}/scenario", responses={**NOT_FOUND, **CONFLICT}, summary="The best layout as a scenario")
def read_best(job_id: JobIdDep, request: Request) -> FileResponse:
    return FileResponse(_jobs(request).file(job_id, "best_scenario.json"), media_type="application/json")


@router.get("/{job_id}/convergence.png", responses={**NOT_FOUND, **CONFLICT, 200: {"content": {"image/png": {}}}},
            response_class=FileResponse, summary="Best objective per generation")
def read_convergence(job_id: JobIdDep, request: Request) -> FileResponse:
    return FileResponse(_jobs(request).file(job_id, "convergence.png"), media_type="image/png")


@router.delete("/{job_id}", responses={**NOT_FOUND, **CONFLICT, 200: {"description": "the running plan, "
               "stopping"}, 204: {"description": "the ended plan was removed"}},
               summary="Stop a running search after its current generation (200), or remove an ended one (204)")
def cancel_plan(job_id: JobIdDep, request: Request) -> Any:
    jobs = _jobs(request)
    try:
        return jobs.cancel(job_id)
    except RunConflict:  # it has ended: remove it with its files
        jobs.delete(job_id)
        return Response(status_code=status.HTTP_204_NO_CONTENT)
