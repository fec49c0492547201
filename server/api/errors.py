"""Exception handlers: manager refusals to status codes, validation errors naming their field, no tracebacks.

Every error body is valid JSON (no NaN/Infinity: pydantic's `input` and `ctx` may hold them) and echoes at most
`EXCERPT_CHARS` characters of the input, on every route, including the routes other modules add later.
"""

from __future__ import annotations

import errno
import json
import logging
import math
import re
import sqlite3
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import ValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from rsv_engine.mission.scenario import field_errors
from server.runs.manager import RunError, RunLimitError

__all__ = [
    "EXCERPT_CHARS",
    "InternalErrorMiddleware",
    "clean_errors",
    "disk_full",
    "excerpt",
    "install_error_handlers",
    "validation_response",
]

log = logging.getLogger(__name__)

EXCERPT_CHARS = 80  # the most of the offending input an error echoes (a 900 KB name is not sent back)
MAX_ERRORS = 50  # entries per 422 body (a 2000-vehicle scenario can fail 2000 times over)

# Model-level scenario checks put the field first: "Value error, stations.0.position: station ... outside".
_FIELD_MSG = re.compile(r"^(?:Value error, )?([A-Za-z_][\w]*(?:\.[\w]+)*): (.+)$", re.S)


def excerpt(value: Any, limit: int = EXCERPT_CHARS) -> str:
    """A short JSON-ish text of `value` (non-finite numbers spelled NaN/Infinity), cut to `limit` characters."""
    if isinstance(value, str):
        text = value
    else:
        try:
            text = json.dumps(value, separators=(",", ":"), allow_nan=True, default=repr)
        except (TypeError, ValueError, RecursionError):
            text = repr(value)
    return text if len(text) <= limit else text[: limit - 1] + "\u2026"


def _json_safe(value: Any, depth: int = 0) -> Any:
    """`value` with every non-finite float, unknown object or long string replaced by a short string."""
    if value is None or isinstance(value, bool | int):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else excerpt(value)
    if isinstance(value, str):
        return excerpt(value)
    if depth < 3 and isinstance(value, list | tuple):
        return [_json_safe(v, depth + 1) for v in value[:8]]
    if depth < 3 and isinstance(value, dict):
        return {str(k): _json_safe(v, depth + 1) for k, v in list(value.items())[:8]}
    return excerpt(value)


def _loc_part(p: Any) -> str | int:
    return p if isinstance(p, int) and not isinstance(p, bool) else excerpt(str(p), 64)


def clean_errors(errors: list[Any], *, prefix: tuple[str | int, ...] = ()) -> list[dict[str, Any]]:
    """FastAPI-style entries `{loc, msg, type[, input, ctx]}` safe to send as JSON.

    A field named at the start of a model-level message ("stations.0.position: ...") moves into `loc`;
    `input` becomes a short excerpt; `ctx` keeps only JSON-safe values; pydantic's `url` goes.
    """
    out: list[dict[str, Any]] = []
    for raw in errors[:MAX_ERRORS]:
        err = dict(raw) if isinstance(raw, dict) else {"msg": str(raw)}
        loc = [*prefix, *(err.get("loc") or ())]
        msg = str(err.get("msg", ""))
        m = _FIELD_MSG.match(msg)
        if m and err.get("type", "value_error") == "value_error":
            loc += [int(p) if p.isdigit() else p for p in m.group(1).split(".")]
            msg = m.group(2)
        clean: dict[str, Any] = {
            "loc": [_loc_part(p) for p in loc],
            "msg": excerpt(msg, 500),
            "type": excerpt(str(err.get("type", "value_error")), 64),
        }
        if "input" in err:
            clean["input"] = excerpt(err["input"])
        ctx = err.get("ctx")
        ctx = {str(k): _json_safe(v) for k, v in ctx.items() if k != "error"} if isinstance(ctx, dict) else None
        if ctx:
            clean["ctx"] = ctx
        out.append(clean)
    return out


def validation_response(errors: list[Any], *, prefix: tuple[str | int, ...] = ()) -> JSONResponse:
    """The 422 answer for `errors` (pydantic's `exc.errors()` or the manager's limit entries)."""
    return JSONResponse(status_code=422, content={"detail": clean_errors(errors, prefix=prefix)})


async def _request_validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
    # field_errors drops pydantic's union-member labels: `scenario.region.exterior.0.0`, not
    # `scenario.region.RegionSpec.exterior.0.0` (the same locs as the CLI prints).
    return validation_response(field_errors(list(exc.errors())))


async def _pydantic_validation_error(request: Request, exc: Exception) -> JSONResponse:
    # A model validated inside a route (not by FastAPI's body parsing): the input came from the request body.
    assert isinstance(exc, ValidationError)
    return validation_response(field_errors(exc), prefix=("body",))


async def _run_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RunError)
    if isinstance(exc, RunLimitError):
        return validation_response(exc.errors)
    headers = {"Retry-After": "5"} if exc.status_code == 429 else None
    return JSONResponse(status_code=exc.status_code, content={"detail": exc.detail}, headers=headers)


_DISK_FULL_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG}


def disk_full(exc: BaseException) -> bool:
    """Whether `exc` (or what caused it) says the disk or a quota is full: SQLite's SQLITE_FULL or ENOSPC."""
    seen = 0
    e: BaseException | None = exc
    while e is not None and seen < 5:
        if isinstance(e, OSError) and e.errno in _DISK_FULL_ERRNOS:
            return True
        if isinstance(e, sqlite3.Error) and ("full" in str(e).lower() or getattr(e, "sqlite_errorcode", 0) == 13):
            return True
        e, seen = e.__cause__ or e.__context__, seen + 1
    return False


async def _storage_error(request: Request, exc: Exception) -> JSONResponse:
    # A full disk is the operator's to fix, not a bug: 507 with the cause; anything else is an internal error.
    if disk_full(exc):
        log.error("disk full on %s %s: %s", request.method, request.url.path, exc)
        return JSONResponse(status_code=507, content={"detail": "the data dir's disk is full: nothing was written "
                                                      "(free space or delete runs)"})
    return await _internal_error(request, exc)


async def _internal_error(request: Request, exc: Exception) -> JSONResponse:
    log.error("internal error on %s %s", request.method, request.url.path, exc_info=exc)
    return JSONResponse(status_code=500, content={"detail": "internal error"})


class InternalErrorMiddleware:
    """An unexpected exception becomes `{"detail": "internal error"}` (500) and the connection stays open.

    Starlette's own last-resort handler answers 500 and then re-raises, and uvicorn closes (resets) the
    keep-alive connection of any request whose app raised; here the exception ends with the answer.
    """

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = False

        async def tracking_send(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, receive, tracking_send)
        except StarletteHTTPException:  # an answer of an outer middleware (413 of the body-size limit)
            raise
        except Exception as exc:
            if started:  # half an answer is out: only closing the connection can tell the client
                raise
            log.error("internal error on %s %s", scope.get("method"), scope.get("path"), exc_info=exc)
            await JSONResponse(status_code=500, content={"detail": "internal error"})(scope, receive, send)


def install_error_handlers(app: FastAPI) -> None:
    """Register the handlers on `app` (and the middleware that keeps a 500's connection open)."""
    app.add_exception_handler(RequestValidationError, _request_validation_error)  # type: ignore[arg-type]
    app.add_exception_handler(ValidationError, _pydantic_validation_error)
    app.add_exception_handler(RunError, _run_error)
    app.add_exception_handler(OSError, _storage_error)
    app.add_exception_handler(sqlite3.Error, _storage_error)
    app.add_exception_handler(Exception, _internal_error)
    app.add_middleware(InternalErrorMiddleware)  # innermost of the middleware: added first
