"""Stream clients that stop reading are dropped, every client is closed soon after the run's end, and the client
limit counts every socket (also on ended runs). Real `rsv serve`; the server's side of each socket is read from
/proc/net/tcp[6] (the kernel's table), so nothing about the server is assumed."""

from __future__ import annotations

import base64
import json
import os
import socket
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from rsv_server_testing import ServerProcess, start_run, wait_for, wait_status
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from rsv_engine.mission.presets import random_fleet

pytestmark = pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="reads the kernel's socket table")

# FIN_WAIT2 (everything sent and taken, our FIN acknowledged: only the peer's close is missing), TIME_WAIT, CLOSE.
# Anything else (ESTABLISHED; FIN_WAIT1: closed with bytes the peer never took) is a socket the server still holds.
CLOSED_STATES = {"05", "06", "07"}


def server_holds(port: int, client_port: int) -> bool:
    """Whether the server's end of the connection from `client_port` still exists."""
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            local, remote, state = fields[1], fields[2], fields[3]
            if int(local.rsplit(":", 1)[1], 16) == port and int(remote.rsplit(":", 1)[1], 16) == client_port:
                if state not in CLOSED_STATES:
                    return True
    return False


class SilentClient:
    """A WebSocket client that completes the handshake and then never reads (small receive buffer)."""

    def __init__(self, srv: ServerProcess, path: str) -> None:
        self.sock = socket.socket()
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        self.sock.connect(("127.0.0.1", srv.port))
        self.port = self.sock.getsockname()[1]
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            (
                f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{srv.port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
            ).encode()
        )
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(1)
            assert chunk, "closed during the handshake"
            head += chunk
        self.status = int(head.split(b" ", 2)[1])

    def close(self) -> None:
        self.sock.close()


class ReadingClient(threading.Thread):
    """A client that reads every message until the end (counts frames, notes when it ended)."""

    def __init__(self, srv: ServerProcess, path: str) -> None:
        super().__init__(daemon=True)
        self.ws = connect(f"{srv.ws_url}{path}", open_timeout=10)
        self.frames = 0
        self.end: dict[str, Any] | None = None
        self.closed_at: float | None = None
        self.start()

    def run(self) -> None:
        try:
            for text in self.ws:
                msg = json.loads(text)
                if msg["type"] == "frame":
                    self.frames += 1
                else:
                    self.end = msg
        except Exception:
            pass
        self.closed_at = time.monotonic()


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Any:
    srv = ServerProcess(
        tmp_path_factory.mktemp("drops") / "data", env={"RSV_MAX_WS_CLIENTS": "3"}, clean_env=True
    ).start()
    yield srv
    srv.stop()


def small_fleet() -> dict[str, Any]:
    return random_fleet(3, size_m=100.0).model_dump(mode="json")


def test_a_client_that_stops_reading_is_dropped(server: ServerProcess) -> None:
    with server.client() as c:
        rid = start_run(c, scenario=small_fleet(), preset=None, speed=1.0, duration_s=120.0)["id"]
        path = f"/api/runs/{rid}/stream"
        reader = ReadingClient(server, path)
        silent = SilentClient(server, path)
        assert silent.status == 101
        t0 = time.monotonic()
        assert server_holds(server.port, silent.port)
        wait_for(lambda: not server_holds(server.port, silent.port), 14.0, period=0.2, what="silent client dropped")
        dropped_after = time.monotonic() - t0
        # The reading client on the same run is untouched.
        frames = reader.frames
        time.sleep(0.5)
        assert reader.closed_at is None and reader.frames > frames
        print(f"\nsilent client dropped {dropped_after:.1f} s after it stopped reading")
        assert dropped_after <= 12.0
        c.post(f"/api/runs/{rid}/stop")
        wait_for(lambda: reader.closed_at is not None, 5.0, what="reader closed")
        assert reader.end is not None and reader.end["status"] == "stopped"
        silent.close()


def test_every_client_closed_within_3_s_of_the_end(server: ServerProcess) -> None:
    with server.client() as c:
        rid = start_run(c, scenario=small_fleet(), preset=None, speed=1.0, duration_s=4.0)["id"]
        path = f"/api/runs/{rid}/stream"
        reader = ReadingClient(server, path)
        silent = SilentClient(server, path)
        wait_status(c, rid, {"finished"}, timeout=30.0)
        ended = time.monotonic()  # (at most one poll period after the end)
        wait_for(lambda: not server_holds(server.port, silent.port), 3.0, period=0.05, what="silent closed")
        wait_for(lambda: reader.closed_at is not None, 3.0, period=0.05, what="reader closed")
        assert reader.end == {"type": "end", "run_id": rid, "status": "finished"}
        assert reader.closed_at is not None and reader.closed_at - ended < 3.0
        silent.close()


def test_client_limit_counts_every_socket_on_ended_runs(server: ServerProcess) -> None:
    with server.client() as c:
        rid = start_run(c, scenario=small_fleet(), preset=None, speed=0, duration_s=1.0)["id"]
        wait_status(c, rid, {"finished"})
        path = f"/api/runs/{rid}/stream"
        # RSV_MAX_WS_CLIENTS=3: three silent sockets on the ended run, a fourth handshake is refused while they live.
        silent = [SilentClient(server, path) for _ in range(3)]
        assert [s.status for s in silent] == [101, 101, 101]
        assert SilentClient(server, path).status == 429
        # They are all let go (end message, close, abort) within 3 s; then there is room again.
        wait_for(lambda: not any(server_holds(server.port, s.port) for s in silent), 3.0, period=0.05, what="closed")

        def end_message() -> dict[str, Any] | None:
            try:
                with connect(f"{server.ws_url}{path}", open_timeout=10) as ws:
                    return json.loads(ws.recv(timeout=5))
            except InvalidStatus as exc:
                assert exc.response.status_code == 429
                return None

        assert wait_for(end_message, 3.0, period=0.1) == {"type": "end", "run_id": rid, "status": "finished"}
        for s in silent:
            s.close()
