"""Against a real `rsv serve` (uvicorn) on 127.0.0.1: batch run + log, live stream, edits, slow clients, auth."""

from __future__ import annotations

import base64
import json
import os
import socket
import time
from pathlib import Path
from typing import Any

import httpx
import pytest
from rsv_server_testing import ServerProcess, start_run, wait_for, wait_status
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from rsv_engine.log.logfile import load_log


def test_config_and_viewer_port(live_server: ServerProcess) -> None:
    body = httpx.get(f"{live_server.base_url}/api/config").json()
    assert body["viser_port"] == live_server.viser_port and body["auth_required"] is False
    with socket.create_connection(("127.0.0.1", live_server.viser_port), timeout=5):
        pass  # the viser viewer listens where the config says


def test_batch_paper_run_completes_and_its_log_reads_end_to_end(live_server: ServerProcess, tmp_path: Path) -> None:
    with live_server.client() as c:
        run = start_run(c, preset="paper", mode="batch", duration_s=20.0)
        assert run["mode"] == "batch"
        done = wait_status(c, run["id"], {"finished", "failed"}, timeout=90)
        assert done["status"] == "finished", done
        assert done["sim_time_s"] == pytest.approx(20.0)
        r = c.get(f"/api/runs/{run['id']}/log.mcap")
        assert r.status_code == 200
        summary = c.get(f"/api/runs/{run['id']}/summary").json()
    path = tmp_path / "paper.mcap"
    path.write_bytes(r.content)
    log = load_log(path, require_finished=True)
    assert log.finished and log.scenario is not None and log.scenario["name"] == "paper"
    assert log.t[0] == pytest.approx(0.0, abs=0.06) and log.t[-1] == pytest.approx(20.0)
    assert len(log.t) >= 20 * 19 and set(log.ids) == {f"rsv{i}" for i in range(1, 7)}
    assert log.summary is not None and log.summary["sim_time_s"] == pytest.approx(summary["sim_time_s"])


def test_live_run_streams_frames_and_edits_reach_them(live_server: ServerProcess, tmp_path: Path) -> None:
    with live_server.client() as c:
        rid = start_run(c, speed=1.0, duration_s=600.0)["id"]
        with connect(f"{live_server.ws_url}/api/runs/{rid}/stream", open_timeout=10) as ws:
            t0 = time.monotonic()
            frames = [json.loads(ws.recv(timeout=5)) for _ in range(30)]
            rate = 30 / (time.monotonic() - t0)
            assert all(f["type"] == "frame" and len(f["vehicles"]) == 6 for f in frames)
            assert rate > 12.0, rate
            hotspot = {"mean": [80.0, 20.0], "sigma": [6.0, 6.0], "weight": 40.0}
            edit = {"add_gaussians": [hotspot], "stations": [{"id": "base2", "position": [20.0, 60.0]}]}
            assert c.patch(f"/api/runs/{rid}/params", json=edit).status_code == 200
            for _ in range(100):
                f = json.loads(ws.recv(timeout=5))
                if f["n_edits"] >= 1:
                    break
            assert f["density"]["components"][0]["mean"] == [80.0, 20.0]
            assert next(s for s in f["stations"] if s["id"] == "base2")["position"] == [20.0, 60.0]
            assert next(v for v in f["vehicles"] if v["id"] == "rsv2")["station"] == [20.0, 60.0]
        assert c.post(f"/api/runs/{rid}/pause").json()["status"] == "paused"
        t_paused = c.get(f"/api/runs/{rid}").json()["sim_time_s"]
        time.sleep(0.5)
        assert c.get(f"/api/runs/{rid}").json()["sim_time_s"] == pytest.approx(t_paused)
        assert c.post(f"/api/runs/{rid}/resume").json()["status"] == "running"
        wait_for(lambda: c.get(f"/api/runs/{rid}").json()["sim_time_s"] > t_paused + 0.3)
        assert c.post(f"/api/runs/{rid}/stop").json()["status"] == "stopped"
        data = c.get(f"/api/runs/{rid}/log.mcap").content
    path = tmp_path / "live.mcap"
    path.write_bytes(data)
    log = load_log(path, require_finished=True)
    assert len(log.edits) == 1 and log.edits[0]["edit"]["add_gaussians"][0]["weight"] == 40.0


def _stuck_client(url_host: str, port: int, path: str) -> socket.socket:
    """A WebSocket client that completes the handshake and then never reads."""
    sock = socket.create_connection((url_host, port))
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall(
        (
            f"GET {path} HTTP/1.1\r\nHost: {url_host}:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    return sock


@pytest.mark.timing  # frame rate and real-time factor over 2 s of wall time
def test_stuck_clients_do_not_slow_the_run_or_others(live_server: ServerProcess) -> None:
    with live_server.client() as c:
        rid = start_run(c, speed=1.0, duration_s=600.0)["id"]
        stuck = [_stuck_client("127.0.0.1", live_server.port, f"/api/runs/{rid}/stream") for _ in range(4)]
        try:
            time.sleep(1.5)  # long enough for the stuck clients' buffers to fill
            t0 = c.get(f"/api/runs/{rid}").json()["sim_time_s"]
            w0 = time.monotonic()
            with connect(f"{live_server.ws_url}/api/runs/{rid}/stream", open_timeout=10) as ws:
                n = 0
                while time.monotonic() - w0 < 2.0:
                    ws.recv(timeout=5)
                    n += 1
            rtf = (c.get(f"/api/runs/{rid}").json()["sim_time_s"] - t0) / (time.monotonic() - w0)
            assert n / 2.0 > 12.0, n
            assert rtf == pytest.approx(1.0, abs=0.15)
        finally:
            for s in stuck:
                s.close()
            c.post(f"/api/runs/{rid}/stop")


@pytest.mark.parametrize(
    "path",
    [
        "/api/runs/..%2f..%2fetc%2fpasswd/log.mcap",
        "/api/runs/%2e%2e/%2e%2e/etc/passwd",
        "/api/runs/../../etc/passwd",
        "/api/runs/%2e%2e%2f%2e%2e%2fruns.sqlite3/log.mcap",
        "/api/runs/0123456789abcdef0123456789abcdef/log.mcap",
        "/api/runs/0123456789abcdef0123456789abcdef%00/summary",
    ],
)
def test_traversal_looking_ids_are_404_on_the_wire(live_server: ServerProcess, path: str) -> None:
    import http.client

    conn = http.client.HTTPConnection("127.0.0.1", live_server.port, timeout=10)
    conn.request("GET", path)  # sent verbatim: http.client does not normalise dot segments
    r = conn.getresponse()
    body = r.read()
    conn.close()
    assert r.status == 404 and b"root:" not in body and b"SQLite" not in body


def test_api_key_on_a_real_server(server_factory: Any) -> None:
    srv = server_factory(env={"RSV_API_KEY": "e2e-key-123456"})
    assert httpx.get(f"{srv.base_url}/api/health").status_code == 200
    assert httpx.get(f"{srv.base_url}/api/runs").status_code == 401
    headers = {"X-API-Key": "e2e-key-123456"}
    with srv.client(headers=headers) as c:
        assert c.get("/api/runs").status_code == 200
        rid = start_run(c, speed=1.0, duration_s=60.0)["id"]
        with pytest.raises(InvalidStatus) as info:
            with connect(f"{srv.ws_url}/api/runs/{rid}/stream", open_timeout=10):
                pass
        assert info.value.response.status_code == 401
        with connect(f"{srv.ws_url}/api/runs/{rid}/stream", additional_headers=headers, open_timeout=10) as ws:
            assert json.loads(ws.recv(timeout=5))["type"] == "frame"
        with pytest.raises(InvalidStatus) as info:
            with connect(
                f"{srv.ws_url}/api/runs/{rid}/stream",
                additional_headers={**headers, "Origin": "https://evil.example"},
                open_timeout=10,
            ):
                pass
        assert info.value.response.status_code == 403
        c.post(f"/api/runs/{rid}/stop")
