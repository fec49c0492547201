"""Host allow-list (DNS rebinding), foreign Origin (CSRF) and non-JSON bodies, on a real `rsv serve`."""

from __future__ import annotations

import http.client
import json
from typing import Any

import pytest
from rsv_server_testing import ServerProcess, start_run
from websockets.sync.client import connect


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Any:
    srv = ServerProcess(
        tmp_path_factory.mktemp("guard") / "data",
        env={"RSV_ALLOWED_HOSTS": "ops.example,*.fleet.example"},
        clean_env=True,
    ).start()
    yield srv
    srv.stop()


def raw(srv: ServerProcess, method: str, path: str, headers: dict[str, str], body: bytes | None = None) -> Any:
    """One request with exactly these headers (http.client sends the Host we give)."""
    conn = http.client.HTTPConnection("127.0.0.1", srv.port, timeout=10)
    conn.putrequest(method, path, skip_host=True, skip_accept_encoding=True)
    for name, value in headers.items():
        conn.putheader(name, value)
    if body is not None:
        conn.putheader("Content-Length", str(len(body)))
    conn.endheaders(body)
    resp = conn.getresponse()
    data = resp.read()
    conn.close()
    return resp.status, json.loads(data) if data else None


@pytest.mark.parametrize(
    ("host", "ok"),
    [
        ("127.0.0.1:{port}", True),
        ("localhost:{port}", True),
        ("[::1]:{port}", True),
        ("ops.example", True),  # RSV_ALLOWED_HOSTS
        ("a.fleet.example:443", True),  # a wildcard entry
        ("evil.example", False),  # DNS rebinding: the attacker's name pointed at 127.0.0.1
        ("fleet.example.evil.example", False),
        ("127.0.0.1.evil.example", False),
        ("", False),
        ("localhost:notaport", False),
    ],
)
def test_host_allow_list_on_http(server: ServerProcess, host: str, ok: bool) -> None:
    status, body = raw(server, "GET", "/api/runs", {"Host": host.format(port=server.port)})
    if ok:
        assert status == 200, body
    else:
        assert status == 400 and "RSV_ALLOWED_HOSTS" in body["detail"]


def ws_handshake_status(srv: ServerProcess, path: str, headers: dict[str, str]) -> int:
    """The HTTP status answering a WebSocket handshake sent with exactly these headers."""
    conn = http.client.HTTPConnection("127.0.0.1", srv.port, timeout=10)
    conn.putrequest("GET", path, skip_host=True, skip_accept_encoding=True)
    for name, value in {
        "Upgrade": "websocket", "Connection": "Upgrade", "Sec-WebSocket-Version": "13",
        "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ==", **headers,
    }.items():  # fmt: skip
        conn.putheader(name, value)
    conn.endheaders()
    status = conn.getresponse().status
    conn.close()
    return status


def test_host_allow_list_on_websocket(server: ServerProcess) -> None:
    with server.client() as c:
        rid = start_run(c, speed=1.0, duration_s=60.0)["id"]
        path = f"/api/runs/{rid}/stream"
        assert ws_handshake_status(server, path, {"Host": "evil.example"}) == 403
        assert ws_handshake_status(server, path, {"Host": f"localhost:{server.port}"}) == 101
        assert ws_handshake_status(server, path, {"Host": "ops.example", "Origin": "https://evil.example"}) == 403
        with connect(f"{server.ws_url}{path}", open_timeout=10) as ws:
            assert json.loads(ws.recv(timeout=5))["type"] == "frame"
        c.post(f"/api/runs/{rid}/stop")


def test_foreign_origin_cannot_mutate(server: ServerProcess) -> None:
    with server.client() as c:
        rid = start_run(c, speed=1.0, duration_s=60.0)["id"]
        host = f"127.0.0.1:{server.port}"
        # The case: a page elsewhere POSTs text/plain to /stop (a "simple" request: no CORS preflight).
        for ctype in ("text/plain", "application/json"):
            status, body = raw(
                server, "POST", f"/api/runs/{rid}/stop",
                {"Host": host, "Origin": "https://evil.example", "Content-Type": ctype}, b"{}",
            )  # fmt: skip
            assert status == 403 and "origin" in body["detail"], (ctype, body)
        foreign = {"Host": host, "Origin": "null", "Content-Type": "application/json"}
        targets = [("PATCH", f"/api/runs/{rid}/params"), ("DELETE", f"/api/runs/{rid}"), ("POST", "/api/runs")]
        for method, path in targets:
            status, _ = raw(server, method, path, foreign, b"{}")
            assert status == 403, (method, path)
        assert c.get(f"/api/runs/{rid}").json()["status"] == "running"
        # Reads from a foreign origin are not refused by the server (the browser's CORS keeps them from the page).
        status, _ = raw(server, "GET", f"/api/runs/{rid}", {"Host": host, "Origin": "https://evil.example"})
        assert status == 200
        # The dashboard's own origin (and loopback origins) may.
        status, body = raw(
            server, "POST", f"/api/runs/{rid}/pause", {"Host": host, "Origin": f"http://{host}"},
        )  # fmt: skip
        assert status == 200 and body["status"] == "paused"
        status, body = raw(server, "POST", f"/api/runs/{rid}/stop", {"Host": host, "Origin": "http://localhost:5173"})
        assert status == 200 and body["status"] == "stopped"


@pytest.mark.parametrize(
    ("ctype", "body", "status"),
    [
        ("text/plain", b'{"preset": "paper"}', 415),
        ("application/x-www-form-urlencoded", b"preset=paper", 415),
        ("multipart/form-data; boundary=x", b"--x--", 415),
        (None, b'{"preset": "paper"}', 415),  # a body without a type
        ("application/json; charset=utf-8", b'{"preset": "nope"}', 422),  # JSON: on to validation
        ("application/merge-patch+json", b'{"preset": "nope"}', 422),
    ],
)
def test_mutating_routes_take_json_only(server: ServerProcess, ctype: str | None, body: bytes, status: int) -> None:
    headers = {"Host": f"127.0.0.1:{server.port}"}
    if ctype is not None:
        headers["Content-Type"] = ctype
    got, data = raw(server, "POST", "/api/runs", headers, body)
    assert got == status, data
    if status == 415:
        assert "JSON" in data["detail"]


def test_bodyless_control_requests_need_no_content_type(server: ServerProcess) -> None:
    with server.client() as c:
        rid = start_run(c, speed=1.0, duration_s=60.0)["id"]
        status, body = raw(server, "POST", f"/api/runs/{rid}/stop", {"Host": f"127.0.0.1:{server.port}"}, b"")
        assert status == 200 and body["status"] == "stopped"
        status, _ = raw(server, "DELETE", f"/api/runs/{rid}", {"Host": f"localhost:{server.port}"})
        assert status == 204
