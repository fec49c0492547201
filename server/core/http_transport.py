"""uvicorn's HTTP protocol with a header-read timeout and a connection cap (`rsv serve` uses it).

uvicorn has neither: a connection that never finishes its request headers stays open for good (its keep-alive
timeout starts only after a response), so a thousand of them hold a thousand descriptors, and with the process's
descriptor limit reached every new client is reset. Here:

- a connection whose first request's headers are not complete within RSV_HEADER_TIMEOUT_S is closed (a slow or
  silent client, a slowloris); later requests on a kept-alive connection are uvicorn's keep-alive timeout's;
- beyond RSV_MAX_CONNECTIONS open connections, a new one gets `503` with `Retry-After` and is closed at once,
  before it costs more than its accept.

(uvicorn's `limit_concurrency` answers 503 only once a request has been read, so it does nothing against
connections that send nothing.)

The cap only holds if the process may open that many descriptors: `ensure_descriptors` raises the soft
RLIMIT_NOFILE (often 1024, or lower under a service manager) towards the hard one, with room for logs, the
registry and the worker pipes on top of the connections.
"""

from __future__ import annotations

import asyncio
import json
import logging
import resource

__all__ = ["DESCRIPTOR_RESERVE", "ensure_descriptors", "guarded_http_protocol"]

log = logging.getLogger(__name__)

# Descriptors besides the HTTP connections: logs being written, SQLite, pool and Dask pipes, the viewer, imports.
DESCRIPTOR_RESERVE = 256


def ensure_descriptors(max_connections: int) -> tuple[int, int]:
    """Raise the soft descriptor limit to what `max_connections` needs (at most the hard limit); (soft, needed).

    Below what is needed (a hard limit too low) the cap cannot hold: a warning says so, naming both numbers."""
    needed = max_connections + DESCRIPTOR_RESERVE
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft != resource.RLIM_INFINITY and soft < needed:
        target = needed if hard == resource.RLIM_INFINITY else min(needed, hard)
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (target, hard))
            soft = target
        except (ValueError, OSError) as exc:  # a sandbox may refuse even within the hard limit
            log.warning("could not raise the descriptor limit from %d to %d: %s", soft, target, exc)
    if soft != resource.RLIM_INFINITY and soft < needed:
        log.warning("descriptor limit %d < RSV_MAX_CONNECTIONS %d + %d: beyond it new clients are reset instead "
                    "of answered 503; raise the hard limit (ulimit -Hn) or lower RSV_MAX_CONNECTIONS",
                    soft, max_connections, DESCRIPTOR_RESERVE)
    return soft, needed


def _busy_response() -> bytes:
    body = json.dumps({"detail": "too many open connections (RSV_MAX_CONNECTIONS): retry shortly"}).encode()
    head = (b"HTTP/1.1 503 Service Unavailable\r\ncontent-type: application/json\r\nretry-after: 2\r\n"
            b"connection: close\r\ncontent-length: " + str(len(body)).encode() + b"\r\n\r\n")
    return head + body


def guarded_http_protocol(*, header_timeout_s: float, max_connections: int) -> type:
    """The uvicorn HTTP protocol class (httptools when installed, else h11) with both guards."""
    try:
        from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol as Base
    except ImportError:  # httptools is optional
        from uvicorn.protocols.http.h11_impl import H11Protocol as Base  # type: ignore[assignment]

    class GuardedHttpProtocol(Base):  # type: ignore[misc, valid-type]
        def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
            if len(self.connections) >= max_connections:
                transport.write(_busy_response())
                transport.close()
                return
            self._admitted = True
            super().connection_made(transport)
            self._header_timer: asyncio.TimerHandle | None = self.loop.call_later(
                header_timeout_s, self._header_timeout)

        def _header_timeout(self) -> None:
            self._header_timer = None
            # A websocket upgrade hands the transport to another protocol (and leaves no HTTP cycle): not ours.
            if self.transport.get_protocol() is not self:
                return
            # No request has started on this connection (its headers never came whole): close it.
            if self.cycle is None and not self.transport.is_closing():
                self.transport.close()

        def connection_lost(self, exc: Exception | None) -> None:
            timer = getattr(self, "_header_timer", None)
            if timer is not None:
                timer.cancel()
                self._header_timer = None
            if getattr(self, "_admitted", False):
                super().connection_lost(exc)

        def data_received(self, data: bytes) -> None:
            if not getattr(self, "_admitted", False):  # refused in connection_made
                return
            super().data_received(data)

    GuardedHttpProtocol.__name__ = f"Guarded{Base.__name__}"
    return GuardedHttpProtocol
