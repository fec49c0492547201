"""Service limits: scenario checks (422 naming the field) and the request body-size ASGI middleware (413)."""

from __future__ import annotations

import functools
import json
from typing import Any

from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from rsv_engine.mission.scenario import Scenario
from server.core.config import LOG_MB_BASE, Settings

__all__ = [
    "BodySizeLimitMiddleware",
    "estimated_log_mb",
    "limit_error",
    "path_graph_nodes",
    "scenario_limit_errors",
    "scenario_size_errors",
]


def estimated_log_mb(scenario: Scenario, settings: Settings) -> float:
    """The size the run's log will reach (MB): rate x vehicles x simulated minutes + the static part."""
    minutes = scenario.duration_s / 60.0
    return settings.log_mb_per_vehicle_minute * len(scenario.vehicles) * minutes + LOG_MB_BASE


def limit_error(loc: list[str | int], msg: str, *, type_: str = "limit_exceeded") -> dict[str, Any]:
    """One FastAPI-style validation error entry."""
    return {"loc": loc, "msg": msg, "type": type_}


def scenario_size_errors(scenario: Scenario, settings: Settings, *, loc: list[str | int]) -> list[dict[str, Any]]:
    """The size limits `scenario` exceeds (vehicles, stations, density components, region vertices)."""
    errors: list[dict[str, Any]] = []
    if len(scenario.vehicles) > settings.max_vehicles:
        errors.append(limit_error([*loc, "vehicles"], f"at most {settings.max_vehicles} vehicles (RSV_MAX_VEHICLES)"))
    if len(scenario.stations) > settings.max_vehicles:
        errors.append(limit_error([*loc, "stations"], f"at most {settings.max_vehicles} stations (RSV_MAX_VEHICLES)"))
    if len(scenario.density.components) > settings.max_density_components:
        errors.append(
            limit_error(
                [*loc, "density", "components"],
                f"at most {settings.max_density_components} components (RSV_MAX_DENSITY_COMPONENTS)",
            )
        )
    if scenario.n_region_vertices() > settings.max_polygon_vertices:
        errors.append(
            limit_error(
                [*loc, "region"], f"at most {settings.max_polygon_vertices} vertices (RSV_MAX_POLYGON_VERTICES)"
            )
        )
    elif (nodes := path_graph_nodes(scenario)) > settings.max_path_nodes:
        errors.append(
            limit_error(
                [*loc, "region"],
                f"the water has {nodes} reflex corners after the clearance (where paths bend), at most "
                f"{settings.max_path_nodes} (RSV_MAX_PATH_NODES); simplify the coast and islands (fewer, "
                "straighter edges) or merge islands",
            )
        )
    return errors


def path_graph_nodes(scenario: Scenario) -> int:
    """Nodes of the visibility graph the run's set-up builds for `scenario` (cached per geometry)."""
    rings = (tuple(scenario.exterior()), *(tuple(h) for h in scenario.holes()))
    return _graph_nodes(rings, float(scenario.clearance_m))


@functools.lru_cache(maxsize=256)
def _graph_nodes(rings: tuple[tuple[tuple[float, float], ...], ...], clearance_m: float) -> int:
    from shapely.geometry import Polygon

    from rsv_engine.world.water import graph_size

    return graph_size(Polygon(rings[0], list(rings[1:])), clearance_m=clearance_m)[0]


def scenario_limit_errors(scenario: Scenario, settings: Settings, *, loc: list[str | int]) -> list[dict[str, Any]]:
    """The limits `scenario` exceeds, as validation errors located under `loc`."""
    errors = scenario_size_errors(scenario, settings, loc=loc)
    if scenario.duration_s > settings.max_duration_s:
        errors.append(limit_error([*loc, "duration_s"], f"at most {settings.max_duration_s} s (RSV_MAX_DURATION_S)"))
    elif (mb := estimated_log_mb(scenario, settings)) > settings.max_log_mb:
        errors.append(
            limit_error(
                [*loc, "duration_s"],
                f"the log would reach ~{mb:.0f} MB ({len(scenario.vehicles)} vehicles x {scenario.duration_s:g} s), "
                f"above {settings.max_log_mb:g} MB (RSV_MAX_LOG_MB): shorten duration_s or use fewer vehicles",
            )
        )
    return errors


class _BodyTooLarge(HTTPException):
    """Raised inside `receive` when the body passes the limit (an HTTPException, so FastAPI answers 413)."""

    def __init__(self, max_bytes: int) -> None:
        super().__init__(status_code=413, detail=f"request body larger than {max_bytes} bytes")


class BodySizeLimitMiddleware:
    """Refuse HTTP request bodies above `max_bytes` with 413, by Content-Length or by counting the stream."""

    def __init__(self, app: ASGIApp, *, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        for name, value in scope.get("headers", []):
            if name == b"content-length":
                try:
                    too_large = int(value) > self.max_bytes
                except ValueError:
                    too_large = False
                if too_large:
                    await self._send_413(send)
                    return
        received = 0
        started = False

        async def counting_receive() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_bytes:
                    raise _BodyTooLarge(self.max_bytes)
            return message

        async def tracking_send(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, counting_receive, tracking_send)
        except _BodyTooLarge:
            if not started:
                await self._send_413(send)

    async def _send_413(self, send: Send) -> None:
        body = json.dumps({"detail": f"request body larger than {self.max_bytes} bytes"}).encode()
        await send(
            {
                "type": "http.response.start",
                "status": 413,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())],
            }
        )
        await send({"type": "http.response.body", "body": body})
