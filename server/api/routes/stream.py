"""WS /api/runs/{run_id}/stream: JSON frames at ~20 Hz, latest frame only per client, then {"type": "end"}."""

from __future__ import annotations

import asyncio
import contextlib
import json

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from fastapi.responses import JSONResponse

from server.core.security import key_matches, origin_allowed
from server.core.ws_transport import STALL_S
from server.runs.broadcast import END_GRACE_S, ClientQueue, StreamHub, TooManyClients
from server.runs.manager import RunManager, RunNotFound

__all__ = ["router"]

router = APIRouter(tags=["stream"])

CLOSE_POLICY = 1008  # refused: origin or key
CLOSE_TRY_LATER = 1013
CLOSE_NOT_FOUND = 4404


async def _refuse(websocket: WebSocket, status_code: int, detail: str, close_code: int) -> None:
    """Refuse the handshake: an HTTP answer where the server supports it, else a close (HTTP 403)."""
    if "websocket.http.response" in websocket.scope.get("extensions", {}):
        await websocket.send_denial_response(JSONResponse({"detail": detail}, status_code=status_code))
    else:
        await websocket.close(code=close_code, reason=detail)


async def _send_loop(websocket: WebSocket, client: ClientQueue, run_id: str) -> None:
    # A send waits while the socket's buffers are full: a client that has not taken a frame for STALL_S is dropped
    # (TimeoutError ends the handler; the transport then aborts the socket, server/core/ws_transport.py).
    while True:
        text = await client.get()
        if text is None:
            break
        await asyncio.wait_for(websocket.send_text(text), STALL_S)
    end = json.dumps({"type": "end", "run_id": run_id, "status": client.ended})
    await asyncio.wait_for(websocket.send_text(end), STALL_S)
    await websocket.close(code=1000)


async def _end_deadline(client: ClientQueue) -> None:
    # Every client is let go END_GRACE_S after the run's end, whether or not it took the end message.
    await client.ended_event.wait()
    await asyncio.sleep(END_GRACE_S)


async def _receive_loop(websocket: WebSocket) -> None:
    # Clients send nothing we need; reading notices a disconnect at once.
    while True:
        message = await websocket.receive()
        if message["type"] == "websocket.disconnect":
            return


@router.websocket("/api/runs/{run_id}/stream")
async def stream(websocket: WebSocket, run_id: str) -> None:
    """Frames of a live run (docs/ARCHITECTURE.md format); the key goes in X-API-Key or ?api_key=."""
    app = websocket.app
    settings = app.state.settings
    manager: RunManager = app.state.manager
    hub: StreamHub = app.state.streams
    if not origin_allowed(settings, websocket.headers.get("origin"), websocket.headers.get("host")):
        await websocket.close(code=CLOSE_POLICY, reason="origin not allowed")
        return
    key = websocket.headers.get("x-api-key") or websocket.query_params.get("api_key")
    if not key_matches(settings, key):
        await _refuse(websocket, 401, "missing or wrong X-API-Key", CLOSE_POLICY)
        return
    try:
        manager.get(run_id)
    except RunNotFound:
        await _refuse(websocket, 404, "unknown run", CLOSE_NOT_FOUND)
        return
    try:
        client = hub.attach(run_id)
    except TooManyClients:
        await _refuse(websocket, 429, "too many stream clients for this run", CLOSE_TRY_LATER)
        return
    try:
        await websocket.accept()
        sender = asyncio.create_task(_send_loop(websocket, client, run_id))
        receiver = asyncio.create_task(_receive_loop(websocket))
        deadline = asyncio.create_task(_end_deadline(client))
        done, pending = await asyncio.wait({sender, receiver, deadline}, return_when=asyncio.FIRST_COMPLETED)
        for task in pending:
            task.cancel()
        for task in pending:
            with contextlib.suppress(asyncio.CancelledError, WebSocketDisconnect, RuntimeError, OSError):
                await task
        for task in done:
            if not task.cancelled():
                exc = task.exception()
                if exc is not None and not isinstance(exc, WebSocketDisconnect | RuntimeError | OSError | TimeoutError):
                    raise exc
    finally:
        hub.detach(run_id, client)
