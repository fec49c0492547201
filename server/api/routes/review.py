"""Review of any run from its log: downsampled series, events and edits; the frame at time t."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import msgspec
from fastapi import APIRouter, HTTPException, Query, Response
from starlette.concurrency import run_in_threadpool

from rsv_engine.mission.edits import ParamEdit, apply_edit
from rsv_engine.mission.scenario import Scenario
from server.api.deps import NOT_FOUND, ManagerDep, RunIdDep
from server.models import Message
from server.runs.estimates import frame_estimates
from server.runs.manager import RunConflict, RunError, RunManager
from server.runs.review import ReviewCache, ReviewIndex, build_index, frame_at, series

log = logging.getLogger(__name__)

__all__ = ["router"]

router = APIRouter(prefix="/api/runs", tags=["review"])

LIVE_REFRESH_S = 3.0  # an active run's index is rebuilt from a fresh copy of its log at most this often
LIVE_REFRESH_MB_PER_S = 20.0  # ... and at most once per (log size / this) seconds
NO_LOG: dict[int | str, dict[str, object]] = {
    409: {"model": Message, "description": "the run has no readable log (yet)"}
}
# Frames and series are large (a 200-boat frame is ~250 kB): encoded by msgspec straight to bytes, not through
# pydantic's response validation and jsonable_encoder (tens of ms each).
JSON_OBJECT: dict[int | str, dict[str, object]] = {
    200: {"description": "a JSON object", "content": {"application/json": {"schema": {"type": "object"}}}}
}


def _json(obj: dict[str, Any]) -> Response:
    return Response(content=msgspec.json.encode(obj), media_type="application/json")


class _LiveIndexes:
    """Indexes of active runs: built from a recovered copy of the log (the file being written has no summary)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._items: dict[str, tuple[float, ReviewIndex, Path]] = {}

    def get(self, manager: RunManager, run_id: str) -> ReviewIndex:
        with self._lock:
            item = self._items.get(run_id)
        if item is not None and item[2].exists():
            # A copy costs a pass over the log: refreshed less often as the log grows (1 s per 20 MB, >= 3 s).
            size_mb = item[2].stat().st_size / 2**20
            if time.monotonic() - item[0] < max(LIVE_REFRESH_S, size_mb / LIVE_REFRESH_MB_PER_S):
                return item[1]
        path, temporary = manager.log_for_download(run_id)
        if not temporary:  # it ended meanwhile: the finished log is indexed for good
            return _cache(manager).get(path)
        idx = build_index(path)
        with self._lock:
            old = self._items.get(run_id)
            self._items[run_id] = (time.monotonic(), idx, path)
        if old is not None and old[2] != path:  # kept a while: a frame request may still be reading it
            timer = threading.Timer(LIVE_REFRESH_S * 2, old[2].unlink, kwargs={"missing_ok": True})
            timer.daemon = True
            timer.start()
        return idx


_live = _LiveIndexes()


def _cache(manager: RunManager) -> ReviewCache:
    return manager.review_cache


def _index(manager: RunManager, run_id: str) -> ReviewIndex:
    pub = manager.get(run_id)
    if pub.status in ("queued", "running", "paused"):
        return _live.get(manager, run_id)
    path = manager.log_path(run_id)
    if not path.exists():
        raise RunConflict("this run has no log")
    try:
        return _cache(manager).get(path)
    except ValueError as exc:
        raise RunConflict(f"the log is not readable: {exc}") from None


def _from_log(manager: RunManager, run_id: str, work: Callable[[], dict[str, Any]]) -> dict[str, Any]:
    """`work()`, with any failure to read the run's log (empty, cut, damaged) a 409 that says why and how to
    recover it, never a 500."""
    try:
        return work()
    except (RunError, HTTPException):
        raise
    except Exception as exc:
        log.warning("run %s: its log is not readable for the review", run_id, exc_info=exc)
        path = manager.log_path(run_id)
        size = path.stat().st_size if path.exists() else 0
        why = "it is empty" if size == 0 else f"{type(exc).__name__}: {str(exc)[:200]}"
        raise RunConflict(f"the run's log is not readable ({why}); `rsv log recover {path.name} fixed.mcap` "
                          "rewrites what is readable of it") from None


def _scenario_timeline(index: ReviewIndex, submitted: dict[str, Any]) -> list[tuple[float, Scenario]]:
    """(t_s, scenario) after each applied edit, the submitted scenario at t = 0 first (cached on the index)."""
    cached = getattr(index, "_timeline", None)
    if cached is not None:
        return cached
    sc = Scenario.model_validate(index.scenario or submitted)
    out = [(0.0, sc)]
    for rec in index.edits:
        edit = ParamEdit.model_validate(rec["edit"]).model_copy(update={"speed": None})
        if not edit.is_empty():
            try:
                sc = apply_edit(sc, edit)
            except ValueError:
                continue
        out.append((float(rec.get("t_s", 0.0)), sc))
    index._timeline = out  # type: ignore[attr-defined]
    return out


@router.get(
    "/{run_id}/series",
    response_class=Response,
    responses={**JSON_OBJECT, **NOT_FOUND, **NO_LOG},
    summary="Downsampled series, events and edits of a run (from its log)",
)
async def read_series(
    run_id: RunIdDep,
    manager: ManagerDep,
    max_points: Annotated[int, Query(ge=2, le=20_000, description="samples per series at most")] = 1000,
    t0: Annotated[float | None, Query(ge=0, allow_inf_nan=False, description="from this time, s")] = None,
    t1: Annotated[float | None, Query(ge=0, allow_inf_nan=False, description="to this time, s")] = None,
) -> Response:
    """E_i(t) and h_en_i(t) (mV) per vehicle, H(t), every event and edit; works for any run with a log
    (an active one is read from a copy up to its last flush, refreshed every few seconds)."""

    def work() -> dict[str, Any]:
        idx = _index(manager, run_id)
        out = series(idx, max_points=max_points, t0=t0, t1=t1)
        out["events"] = idx.events
        out["edits"] = idx.edits
        return out

    return _json(await run_in_threadpool(_from_log, manager, run_id, work))


@router.get(
    "/{run_id}/frame",
    response_class=Response,
    responses={**JSON_OBJECT, **NOT_FOUND, **NO_LOG},
    summary="The state of a run at time t (from its log)",
)
async def read_frame(
    run_id: RunIdDep,
    manager: ManagerDep,
    t: Annotated[float, Query(ge=0, allow_inf_nan=False, description="simulated time, s")],
    trail_s: Annotated[float, Query(ge=0, le=3600, allow_inf_nan=False, description="trail length, s")] = 30.0,
) -> Response:
    """Boats (position, heading, energy, margin, mode, target), cells and centroids, trails, and the docks and
    density in force at t (edits applied up to t)."""

    def work() -> dict[str, Any]:
        idx = _index(manager, run_id)
        frame = frame_at(idx, t, trail_s=trail_s)
        rec_scenario = manager.registry.get(run_id)
        timeline = _scenario_timeline(idx, rec_scenario.scenario if rec_scenario else {})
        sc = timeline[0][1]
        for at, s in timeline:
            if at <= frame["t_requested_s"]:
                sc = s
        stations = {s.id: s for s in sc.stations}
        station_of = {v.id: v.station for v in sc.vehicles}
        for v in frame["vehicles"]:
            st = stations.get(station_of.get(v["id"], ""))
            v["station"] = list(st.position) if st is not None else None
        for v, eta in zip(frame["vehicles"], frame_estimates(frame["vehicles"], sc), strict=True):
            v["eta"] = eta
        frame["run_id"] = run_id
        frame["stations"] = [{"id": s.id, "position": list(s.position), "radius_m": s.radius_m} for s in sc.stations]
        frame["density"] = sc.density.model_dump(mode="json")
        frame["battery"] = {"e_min_mv": sc.battery.e_min_mv, "e_max_mv": sc.battery.e_max_mv}
        frame["t_end_s"] = idx.t_end_s
        return frame

    return _json(await run_in_threadpool(_from_log, manager, run_id, work))
