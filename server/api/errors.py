"""Exception handlers: manager refusals to status codes, validation errors naming their field, no tracebacks."""

from __future__ import annotations

import logging
import re
from typing import Any

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from server.runs.manager import RunError, RunLimitError

__all__ = ["install_error_handlers"]

log = logging.getLogger(__name__)

# Model-level scenario checks put the field first: "Value error, stations.0.position: station ... outside".
_FIELD_MSG = re.compile(r"^(?:Value error, )?([A-Za-z_][\w]*(?:\.[\w]+)*): (.+)$", re.S)


def _name_fields(errors: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Move a field named at the start of a model-level message into `loc`."""
    out = []
    for err in errors:
        err = dict(err)
        m = _FIELD_MSG.match(str(err.get("msg", "")))
        if m and err.get("type") == "value_error":
            extra = [int(p) if p.isdigit() else p for p in m.group(1).split(".")]
            err["loc"] = [*err.get("loc", ()), *extra]
            err["msg"] = m.group(2)
        err.pop("url", None)
        out.append(err)
    return out


async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
    errors = _name_fields(list(exc.errors()))
    return JSONResponse(status_code=422, content={"detail": jsonable_encoder(errors)})


async def _run_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RunError)
    if isinstance(exc, RunLimitError):
        return JSONResponse(status_code=422, content={"detail": exc.errors})
    headers = {"Retry-After": "5"} if exc.status_code == 429 else None
    return JSONResponse(status_code=exc.status_code, content={"detail": exc.detail}, headers=headers)


async def _internal_error(request: Request, exc: Exception) -> JSONResponse:
    log.error("internal error on %s %s", request.method, request.url.path, exc_info=exc)
    return JSONResponse(status_code=500, content={"detail": "internal error"})


def install_error_handlers(app: FastAPI) -> None:
    """Register the handlers on `app`."""
    app.add_exception_handler(RequestValidationError, _validation_error)  # type: ignore[arg-type]
    app.add_exception_handler(RunError, _run_error)
    app.add_exception_handler(Exception, _internal_error)
