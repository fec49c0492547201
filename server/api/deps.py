"""FastAPI dependencies as Annotated aliases: SettingsDep, ManagerDep, ApiKeyDep, RunIdDep."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, HTTPException, Path, Query, Request, Security, status
from fastapi.security import APIKeyHeader

from server.core.config import Settings
from server.core.security import key_matches
from server.models import Message
from server.runs.manager import RUN_ID_RE, RunManager

__all__ = [
    "AUTH_RESPONSES",
    "ApiKeyDep",
    "ManagerDep",
    "NOT_FOUND",
    "OffsetQuery",
    "PageLimitQuery",
    "RunIdDep",
    "SettingsDep",
    "api_key_header",
    "require_api_key",
]

api_key_header = APIKeyHeader(
    name="X-API-Key",
    auto_error=False,
    description="needed on every route but /api/health and /api/config when RSV_API_KEY is set",
)


def get_settings(request: Request) -> Settings:
    """The app's settings."""
    return request.app.state.settings


def get_manager(request: Request) -> RunManager:
    """The app's run manager."""
    return request.app.state.manager


SettingsDep = Annotated[Settings, Depends(get_settings)]
# Pagination of the list routes (runs, plans, sweeps); each route keeps its own default page size.
OffsetQuery = Annotated[int, Query(ge=0, le=1_000_000_000)]
PageLimitQuery = Annotated[int, Query(ge=1, le=500)]
ManagerDep = Annotated[RunManager, Depends(get_manager)]


def require_api_key(settings: SettingsDep, key: Annotated[str | None, Security(api_key_header)]) -> None:
    """401 unless the X-API-Key header carries RSV_API_KEY (when one is set)."""
    if not key_matches(settings, key):
        raise HTTPException(
            status_code=status.HTTP_401_UNAUTHORIZED,
            detail="missing or wrong X-API-Key",
            headers={"WWW-Authenticate": "APIKey"},
        )


ApiKeyDep = Depends(require_api_key)
AUTH_RESPONSES: dict[int | str, dict[str, object]] = {
    401: {"model": Message, "description": "RSV_API_KEY is set and X-API-Key is missing or wrong"}
}
NOT_FOUND: dict[int | str, dict[str, object]] = {404: {"model": Message, "description": "unknown run id"}}


def valid_run_id(
    run_id: Annotated[str, Path(description="run id (uuid4 hex, 32 lower-case hex digits)")],
) -> str:
    """The run id if it looks like one; anything else is an unknown run (404), never a path."""
    if not RUN_ID_RE.fullmatch(run_id):
        raise HTTPException(status_code=status.HTTP_404_NOT_FOUND, detail="unknown run")
    return run_id


RunIdDep = Annotated[str, Depends(valid_run_id)]
