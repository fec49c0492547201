"""/viser/: the 3D viewer behind the API's door (its HTTP and WebSocket proxied to viser on loopback).

The same checks as the stream: the Origin (a foreign page can neither read nor drive the viewer) and, when
RSV_API_KEY is set, the key (header or `?api_key=`). viser itself listens on 127.0.0.1 only and serves only
websockets carrying the viewer's proxy token, which this proxy adds.
"""

from __future__ import annotations

import asyncio
import contextlib
from typing import Any

import httpx
import websockets
from fastapi import APIRouter, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import JSONResponse, RedirectResponse, Response
from websockets.asyncio.client import connect

from server.core.security import key_matches, origin_allowed

__all__ = ["VIEWER_PREFIX", "router"]

router = APIRouter(tags=["viewer"], include_in_schema=False)

VIEWER_PREFIX = "/viser"
UPSTREAM_HOST = "127.0.0.1"
PROXY_TOKEN_HEADER = "x-rsv-viewer-token"  # server/viewer.py refuses websockets without it
CLOSE_POLICY = 1008
CLOSE_UNAVAILABLE = 1013
UPSTREAM_TIMEOUT_S = 10.0
MAX_MESSAGE_BYTES = 50 * 1024 * 1024  # viser's own limit
# The viewer page carries the key in its address: it is framed by our own pages only and leaks no referrer.
PAGE_HEADERS = {
    "Content-Security-Policy": "frame-ancestors 'self'",
    "X-Frame-Options": "SAMEORIGIN",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-store",
    "X-Content-Type-Options": "nosniff",
}
PASSED_HEADERS = ("content-type", "content-encoding", "content-length")


def _viewer(app: Any) -> Any:
    return getattr(app.state, "viewer", None)


def _refusal(settings: Any, headers: Any, query: Any) -> tuple[int, str] | None:
    """(status, detail) if the request may not reach the viewer, else None."""
    if not origin_allowed(settings, headers.get("origin"), headers.get("host")):
        return 403, "origin not allowed"
    # A navigation or subresource request started by another site (Origin is not sent on GET navigations).
    if headers.get("sec-fetch-site") == "cross-site":
        return 403, "cross-site request"
    if not key_matches(settings, headers.get("x-api-key") or query.get("api_key")):
        return 401, "missing or wrong X-API-Key"
    return None


@router.get(VIEWER_PREFIX)
async def viewer_root(request: Request) -> Response:
    """The viewer lives at /viser/ (its websocket URL derives from the page's)."""
    query = request.url.query
    return RedirectResponse(f"{VIEWER_PREFIX}/" + (f"?{query}" if query else ""), status_code=307)


@router.get(VIEWER_PREFIX + "/{path:path}")
async def viewer_http(request: Request, path: str) -> Response:
    """viser's client (its page and files), fetched from viser on loopback."""
    refused = _refusal(request.app.state.settings, request.headers, request.query_params)
    if refused is not None:
        return JSONResponse({"detail": refused[1]}, status_code=refused[0])
    viewer = _viewer(request.app)
    if viewer is None:
        return JSONResponse({"detail": "the 3D viewer is not running on this server"}, status_code=404)
    url = f"http://{UPSTREAM_HOST}:{viewer.get_port()}/{path}"
    headers = {"accept-encoding": request.headers.get("accept-encoding", "identity")}
    try:
        async with httpx.AsyncClient(timeout=UPSTREAM_TIMEOUT_S) as client:
            async with client.stream("GET", url, headers=headers) as upstream:
                body = b"".join([chunk async for chunk in upstream.aiter_raw()])
    except httpx.HTTPError:
        return JSONResponse({"detail": "the 3D viewer did not answer"}, status_code=502)
    out = {k: v for k, v in upstream.headers.items() if k.lower() in PASSED_HEADERS}
    out.pop("content-length", None)  # Response sets it from the body
    return Response(body, status_code=upstream.status_code, headers={**out, **PAGE_HEADERS})


async def _client_to_upstream(websocket: WebSocket, upstream: Any) -> None:
    while True:
        message = await websocket.receive()
        if message["type"] == "websocket.disconnect":
            return
        data = message.get("bytes")
        await upstream.send(data if data is not None else message.get("text", ""))


async def _upstream_to_client(websocket: WebSocket, upstream: Any) -> None:
    async for message in upstream:
        if isinstance(message, bytes):
            await websocket.send_bytes(message)
        else:
            await websocket.send_text(message)


@router.websocket(VIEWER_PREFIX)
async def viewer_ws_root(websocket: WebSocket) -> None:
    """What viser's client opens by default from /viser/ (its page address without the trailing slash)."""
    await viewer_ws(websocket, "")


@router.websocket(VIEWER_PREFIX + "/{path:path}")
async def viewer_ws(websocket: WebSocket, path: str) -> None:
    """viser's websocket (`/viser/run/<id>` opens a run), relayed both ways once the checks pass."""
    refused = _refusal(websocket.app.state.settings, websocket.headers, websocket.query_params)
    if refused is not None:
        await _deny(websocket, refused[0], refused[1], CLOSE_POLICY)
        return
    viewer = _viewer(websocket.app)
    if viewer is None:
        await websocket.close(code=CLOSE_UNAVAILABLE, reason="the 3D viewer is not running")
        return
    state = websocket.app.state
    if getattr(state, "viewer_sockets", 0) >= state.settings.max_ws_clients:
        await _deny(websocket, 429, "too many 3D viewer tabs (RSV_MAX_WS_CLIENTS)", CLOSE_UNAVAILABLE)
        return
    state.viewer_sockets = getattr(state, "viewer_sockets", 0) + 1  # one event loop: no lock needed
    try:
        await _relay(websocket, viewer, path)
    finally:
        state.viewer_sockets -= 1


async def _deny(websocket: WebSocket, status_code: int, detail: str, close_code: int) -> None:
    if "websocket.http.response" in websocket.scope.get("extensions", {}):
        await websocket.send_denial_response(JSONResponse({"detail": detail}, status_code=status_code))
    else:
        await websocket.close(code=close_code, reason=detail)


async def _relay(websocket: WebSocket, viewer: Any, path: str) -> None:
    subprotocols = [p.strip() for p in websocket.scope.get("subprotocols", []) if p.strip()]
    try:
        upstream = await connect(
            f"ws://{UPSTREAM_HOST}:{viewer.get_port()}/{path}",
            subprotocols=subprotocols or None,  # type: ignore[arg-type]
            additional_headers={PROXY_TOKEN_HEADER: viewer.proxy_token},
            compression=None,
            max_size=MAX_MESSAGE_BYTES,
            open_timeout=UPSTREAM_TIMEOUT_S,
        )
    except (OSError, websockets.exceptions.WebSocketException, TimeoutError):
        await websocket.close(code=CLOSE_UNAVAILABLE, reason="the 3D viewer did not answer")
        return
    try:
        await websocket.accept(subprotocol=upstream.subprotocol)
        tasks = {
            asyncio.create_task(_client_to_upstream(websocket, upstream)),
            asyncio.create_task(_upstream_to_client(websocket, upstream)),
        }
        done, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        for task in pending:
            task.cancel()
        for task in pending:
            with contextlib.suppress(asyncio.CancelledError, WebSocketDisconnect, RuntimeError, OSError,
                                     websockets.exceptions.ConnectionClosed):  # fmt: skip
                await task
        for task in done:
            exc = task.exception() if not task.cancelled() else None
            if exc is not None and not isinstance(
                exc, WebSocketDisconnect | RuntimeError | OSError | websockets.exceptions.ConnectionClosed
            ):
                raise exc
    finally:
        await upstream.close()
        with contextlib.suppress(RuntimeError, OSError, WebSocketDisconnect):
            code = upstream.close_code if upstream.close_code not in (None, 1005, 1006) else 1000
            await websocket.close(code=code)
