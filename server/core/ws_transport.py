"""WebSocket transport for `rsv serve`: keep-alive pings that drop a client that stopped reading, bounded closes.

uvicorn's own protocol closes a socket with `transport.close()`, which waits until the peer has taken every
buffered byte: a client that never reads holds its socket (and its stream slot) forever. This subclass of the
websockets-sansio protocol aborts the transport `ABORT_AFTER_CLOSE_S` after any close and waits
`CLOSE_HANDSHAKE_S` (uvicorn: 10 s) for the peer's close frame. With pings every `PING_INTERVAL_S` answered within
`PING_TIMEOUT_S`, a client that has not read for `PING_INTERVAL_S + PING_TIMEOUT_S` (< STALL_S) is dropped, however
large the kernel buffers are. `rsv serve` uses it; with plain uvicorn pass
`--ws server.core.ws_transport:StreamWebSocketProtocol --ws-ping-interval 4 --ws-ping-timeout 5`.
"""

from __future__ import annotations

import asyncio
import contextlib
import fcntl
import socket
import struct
import termios
from typing import Any

from uvicorn.protocols.websockets.websockets_sansio_impl import WebSocketsSansIOProtocol

__all__ = [
    "ABORT_AFTER_CLOSE_S",
    "CLOSE_HANDSHAKE_S",
    "PING_INTERVAL_S",
    "PING_TIMEOUT_S",
    "SOCKET_LINGER_S",
    "STALL_S",
    "StreamWebSocketProtocol",
]

STALL_S = 10.0  # a stream client that has not taken a frame for this long is dropped (issue 9 item 4)
PING_INTERVAL_S = 4.0
PING_TIMEOUT_S = 5.0  # PING_INTERVAL_S + PING_TIMEOUT_S < STALL_S
CLOSE_HANDSHAKE_S = 1.0  # time the peer gets to answer our close frame
ABORT_AFTER_CLOSE_S = 0.5  # time buffered bytes get to leave after a close; then the socket is aborted
SOCKET_LINGER_S = CLOSE_HANDSHAKE_S + ABORT_AFTER_CLOSE_S  # the longest a socket outlives its handler


class _AbortingTransport:
    """A transport proxy whose `close()` lets buffered bytes leave for up to ABORT_AFTER_CLOSE_S, then resets."""

    # A plain close (or abort) hands unsent bytes to the kernel, which keeps an orphan socket probing a peer that
    # never reads for minutes; so the close waits until every byte is taken (then a normal FIN), or resets.

    def __init__(self, transport: Any, loop: asyncio.AbstractEventLoop) -> None:
        self._transport = transport
        self._loop = loop
        self._closing = False
        self._deadline = 0.0

    def close(self) -> None:
        if self._closing:
            return
        self._closing = True
        self._deadline = self._loop.time() + ABORT_AFTER_CLOSE_S
        self._finish()

    def is_closing(self) -> bool:
        return self._closing or bool(self._transport.is_closing())

    def _unsent(self) -> int:
        """Bytes not yet taken by the peer: ours (the transport's buffer) and the kernel's (TIOCOUTQ)."""
        n = int(self._transport.get_write_buffer_size())
        with contextlib.suppress(OSError, ValueError, AttributeError):
            sock = self._transport.get_extra_info("socket")
            if sock is not None and hasattr(termios, "TIOCOUTQ"):
                out = fcntl.ioctl(sock.fileno(), termios.TIOCOUTQ, struct.pack("i", 0))
                n += struct.unpack("i", out)[0]
        return n

    def _finish(self) -> None:
        if self._transport.is_closing():  # the connection is gone already
            return
        if self._unsent() == 0:
            self._transport.close()
        elif self._loop.time() >= self._deadline:
            with contextlib.suppress(OSError, ValueError, AttributeError):
                sock = self._transport.get_extra_info("socket")
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            self._transport.abort()
        else:
            self._loop.call_later(0.05, self._finish)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._transport, name)


class StreamWebSocketProtocol(WebSocketsSansIOProtocol):
    """uvicorn's websockets-sansio protocol with a bounded close (module doc)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.close_timeout = CLOSE_HANDSHAKE_S

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        super().connection_made(_AbortingTransport(transport, self.loop))  # type: ignore[arg-type]
