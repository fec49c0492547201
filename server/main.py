"""The FastAPI app: `create_app(settings)` wires settings, the run manager, routers, middleware and static files."""

from __future__ import annotations

import logging
import sys
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.concurrency import run_in_threadpool
from starlette.routing import BaseRoute, Match
from starlette.types import ASGIApp, Receive, Scope, Send

from server.api.deps import AUTH_RESPONSES, ApiKeyDep
from server.api.errors import install_error_handlers
from server.api.routes import coast, geo, health, plan_docks, presets, review, runs, scenarios, stream, sweeps, viewer
from server.core.bodies import JsonBodyGuardMiddleware
from server.core.config import Settings
from server.core.limits import BodySizeLimitMiddleware
from server.core.security import RequestGuardMiddleware, redact_server_logs
from server.runs.broadcast import StreamHub
from server.runs.manager import RunManager
from server.version import __version__

__all__ = ["create_app"]

GIL_SWITCH_INTERVAL_S = 0.001

log = logging.getLogger(__name__)

DESCRIPTION = """Mission service for fleets of robotic surface vehicles doing energy-aware coverage.

Limits (configurable with `RSV_MAX_*`, served at `GET /api/config`): vehicles per scenario, simulated
duration, density components, polygon vertices, request body size (413), concurrent runs (429), stream
clients per run. When `RSV_API_KEY` is set, every route but `/api/health`, `/api/config` and the dashboard
needs `X-API-Key` (WebSockets: the header or `?api_key=`).
"""


def _start_viewer(app: FastAPI, settings: Settings, manager: RunManager) -> Any:
    """Start the viser viewer if server.viewer imports (viser installed); the service runs without it otherwise."""
    if not settings.viser_enabled:
        return None
    try:
        from server.viewer import FleetViewer
    except ImportError as exc:
        log.warning("viser viewer unavailable: %s", exc)
        return None
    try:
        # Loopback only, whatever the API's host: browsers reach it through the API's /viser/ proxy.
        viewer = FleetViewer(manager, host="127.0.0.1", port=settings.viser_port)
        viewer.start()
    except Exception as exc:
        log.error("viser viewer did not start: %s", exc)
        return None
    log.info("3D viewer at /viser/ (viser on 127.0.0.1:%s, reachable only through the API)", viewer.get_port())
    return viewer


class _StaticOutsideApi:
    """The dashboard's static files; under /api an unmatched path is a JSON 404, or the router's 405."""

    # Mounted at /, StaticFiles would otherwise answer every unmatched /api path (405 for POST, HTML 404s).

    def __init__(self, static: ASGIApp, routes: list[BaseRoute]) -> None:
        self.static = static
        self.routes = routes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and (scope["path"] + "/").startswith("/api/"):
            for route in self.routes:
                match, child_scope = route.matches(scope)
                if match == Match.PARTIAL:  # the path exists, the method does not: the route answers 405
                    await route.handle({**scope, **child_scope}, receive, send)
                    return
            await JSONResponse({"detail": "Not Found"}, status_code=404)(scope, receive, send)
            return
        await self.static(scope, receive, send)


def _start_sweeps(settings: Settings, manager: RunManager) -> Any:
    """The sweep manager (server/sweeps): its tables live in the registry's SQLite file."""
    from server.sweeps.manager import SweepManager

    sweeps_ = SweepManager(settings, manager)
    n = sweeps_.start()
    if n:
        log.warning("%d sweep(s) were active when the server last stopped: marked interrupted", n)
    return sweeps_


def create_app(settings: Settings | None = None) -> FastAPI:
    """A new app for `settings` (default: from the environment; `uvicorn --factory server.main:create_app`)."""
    settings = settings or Settings()
    redact_server_logs(settings)  # uvicorn logs request lines with their query string (?api_key=)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        # Live runs are soft real time on threads: a 1 ms GIL switch interval (default 5 ms) bounds how long
        # a simulation thread waits for the interpreter while the event loop serves a burst of requests.
        sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
        from rsv_engine.sim import compiled

        compiled.start_background_warm_up()  # runs started before it is loaded use the numpy step
        manager = RunManager(settings)
        n = await run_in_threadpool(manager.start)
        if n:
            log.warning("%d run(s) were active when the server last stopped: marked interrupted", n)
        app.state.manager = manager
        app.state.sweeps = _start_sweeps(settings, manager)
        app.state.streams = StreamHub(manager, max_clients=settings.max_ws_clients)
        app.state.viewer = await run_in_threadpool(_start_viewer, app, settings, manager)
        try:
            yield
        finally:
            viewer = app.state.viewer
            if viewer is not None:
                try:
                    await run_in_threadpool(viewer.stop)
                except Exception:
                    log.exception("viser viewer did not stop cleanly")
            # Every open log is finished here (SIGTERM / Ctrl-C run the lifespan shutdown).
            await run_in_threadpool(app.state.sweeps.shutdown)
            sig = getattr(app.state, "shutdown_signal", None)  # set by `rsv serve` (server/cli.py)
            cause = f"the server was stopped ({sig})" if sig else "the server was shut down"
            await run_in_threadpool(lambda: manager.shutdown(cause=cause))

    app = FastAPI(
        title="rsv-coverage",
        version=__version__,
        description=DESCRIPTION,
        lifespan=lifespan,
        docs_url=None,  # served below from the vendored Swagger UI (FastAPI's default loads it from a CDN)
        redoc_url=None,
        openapi_tags=[
            {"name": "health", "description": "liveness and configuration (no key needed)"},
            {"name": "presets", "description": "built-in scenarios"},
            {"name": "runs", "description": "runs: live (paced, streamed, editable) and batch"},
            {"name": "scenarios", "description": "saved plans (named scenarios) and plan-time checks"},
            {"name": "sweeps", "description": "sweeps: many batch runs over scenario axes, a table of metrics"},
        ],
    )
    app.state.settings = settings
    app.state.viewer = None
    install_error_handlers(app)
    # Inside the size limit (the body it reads whole is bounded): UTF-8 only, no lone surrogate or NUL anywhere.
    app.add_middleware(JsonBodyGuardMiddleware)
    app.add_middleware(BodySizeLimitMiddleware, max_bytes=settings.max_body_bytes)
    # Outermost: Host allow-list, Origin and JSON content type for every route, also routers added below.
    app.add_middleware(RequestGuardMiddleware, settings=settings)
    app.include_router(health.router)
    # Security is declared (OpenAPI, 401) only when a key is configured, so the schema tells the truth.
    keyed = settings.api_key is not None
    for module in (presets, runs, scenarios, review, sweeps, plan_docks, geo, coast):
        app.include_router(
            module.router, dependencies=[ApiKeyDep] if keyed else [], responses=AUTH_RESPONSES if keyed else {}
        )
    @app.get("/docs", include_in_schema=False)
    async def docs() -> HTMLResponse:
        page = get_swagger_ui_html(
            openapi_url=app.openapi_url or "/openapi.json", title=f"{app.title} API",
            swagger_js_url="/vendor/swagger-ui/swagger-ui-bundle.js",
            swagger_css_url="/vendor/swagger-ui/swagger-ui.css",
            swagger_favicon_url="/favicon.svg",
            # No deep links: Swagger puts them as links inside each operation's button (axe: nested-interactive).
            swagger_ui_parameters={"deepLinking": False},
        )
        # A language and colours with enough contrast (axe: html-has-lang, colour-contrast).
        html = bytes(page.body).decode().replace("<html>", '<html lang="en">', 1)
        html = html.replace("</head>", '<link rel="stylesheet" href="/css/docs.css">\n</head>', 1)
        return HTMLResponse(html)

    app.include_router(stream.router)  # checks the key itself (header or ?api_key=)
    app.include_router(viewer.router)  # /viser/: the 3D viewer, same key and Origin checks as the stream
    if settings.static_dir.is_dir():
        static = StaticFiles(directory=settings.static_dir, html=True)
        app.mount("/", _StaticOutsideApi(static, app.router.routes), name="static")
    else:
        log.warning("no dashboard: %s is not a directory", settings.static_dir)
    return app
