"""From simulation threads to WebSocket senders: one subscription per run, one size-1 queue per client."""

from __future__ import annotations

import asyncio
import json
import logging
from dataclasses import dataclass, field
from typing import Any

from server.core.ws_transport import SOCKET_LINGER_S
from server.runs.manager import RunManager

__all__ = ["ClientQueue", "StreamHub", "TooManyClients"]

log = logging.getLogger(__name__)

# Every client is closed within END_GRACE_S + SOCKET_LINGER_S (< 3 s) of the run's end: END_GRACE_S for the last
# frame, the end message and the close frame, then at most SOCKET_LINGER_S for the socket (server/core/ws_transport.py).
END_GRACE_S = 1.0


class TooManyClients(Exception):
    """RSV_MAX_WS_CLIENTS clients already watch this run."""


class ClientQueue:
    """A queue of size 1 that keeps only the newest frame (a slow client skips frames, never lags)."""

    def __init__(self) -> None:
        self._item: str | None = None
        self._ready = asyncio.Event()
        self.ended: str | None = None
        self.ended_event = asyncio.Event()  # set with `ended` (the stream handler's end deadline starts there)
        self.dropped = 0

    def put_latest(self, text: str) -> None:
        """Replace any unsent frame by `text`."""
        if self._item is not None:
            self.dropped += 1
        self._item = text
        self._ready.set()

    def end(self, status: str) -> None:
        """Mark the end of the run; the sender sends what is pending, then the end message."""
        self.ended = status
        self.ended_event.set()
        self._ready.set()

    async def get(self) -> str | None:
        """The next frame, or None once the run has ended and nothing is pending."""
        while True:
            if self._item is not None:
                item, self._item = self._item, None
                self._ready.clear()
                return item
            if self.ended is not None:
                return None
            self._ready.clear()
            await self._ready.wait()


@dataclass
class _RunClients:
    clients: set[ClientQueue] = field(default_factory=set)
    unsubscribe: Any = None
    ended: str | None = None  # a client attaching after the end gets it at once


class StreamHub:
    """Owned by the event loop: subscribes once per watched run and fans each frame out to its clients."""

    def __init__(self, manager: RunManager, *, max_clients: int) -> None:
        self.manager = manager
        self.max_clients = max_clients
        self._runs: dict[str, _RunClients] = {}
        self._loop: asyncio.AbstractEventLoop | None = None

    def attach(self, run_id: str) -> ClientQueue:
        """A queue for a new client of `run_id` (TooManyClients past the limit). Call on the loop."""
        self._loop = asyncio.get_running_loop()
        entry = self._runs.setdefault(run_id, _RunClients())
        if len(entry.clients) >= self.max_clients:
            raise TooManyClients(run_id)
        client = ClientQueue()
        entry.clients.add(client)
        latest = self.manager.latest_frame(run_id)
        if entry.unsubscribe is None:
            loop = self._loop

            def on_text(text: str, rid: str = run_id) -> None:
                self._threadsafe(loop, self._fanout, rid, text)

            def on_end(status: str, rid: str = run_id) -> None:
                self._threadsafe(loop, self._end, rid, status)

            entry.unsubscribe = self.manager.subscribe(run_id, on_text, text=True, on_end=on_end)
        if latest is not None:
            client.put_latest(json.dumps(latest, separators=(",", ":")))
        if entry.ended is not None:
            client.end(entry.ended)
        return client

    def detach(self, run_id: str, client: ClientQueue, *, linger_s: float = SOCKET_LINGER_S) -> None:
        """Forget a client `linger_s` from now (its socket may live that long after its handler: it still
        counts against the limit); the last one out unsubscribes from the run. Call on the loop."""
        if linger_s > 0:
            asyncio.get_running_loop().call_later(linger_s, self._forget, run_id, client)
            return
        self._forget(run_id, client)

    def _forget(self, run_id: str, client: ClientQueue) -> None:
        entry = self._runs.get(run_id)
        if entry is None:
            return
        entry.clients.discard(client)
        if not entry.clients:
            self._runs.pop(run_id, None)
            if entry.unsubscribe is not None:
                entry.unsubscribe()

    def n_clients(self, run_id: str) -> int:
        """Clients watching `run_id`."""
        entry = self._runs.get(run_id)
        return 0 if entry is None else len(entry.clients)

    @staticmethod
    def _threadsafe(loop: asyncio.AbstractEventLoop, fn: Any, *args: Any) -> None:
        try:
            loop.call_soon_threadsafe(fn, *args)
        except RuntimeError:  # the loop is closed (shutdown)
            pass

    def _fanout(self, run_id: str, text: str) -> None:
        entry = self._runs.get(run_id)
        if entry is not None:
            for client in entry.clients:
                client.put_latest(text)

    def _end(self, run_id: str, status: str) -> None:
        entry = self._runs.get(run_id)
        if entry is None:
            return
        entry.ended = status
        for client in list(entry.clients):
            client.end(status)
