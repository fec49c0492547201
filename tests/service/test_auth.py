"""RSV_API_KEY: every route but health, config and the static page needs X-API-Key; WebSockets too; origins."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from rsv_server_testing import make_settings
from starlette.testclient import WebSocketDenialResponse
from starlette.websockets import WebSocketDisconnect

from server.main import create_app

KEY = "test-key-0123456789"
RID = "0123456789abcdef0123456789abcdef"


@pytest.fixture
def keyed(tmp_path: Path) -> Any:
    static = tmp_path / "static"
    static.mkdir()
    (static / "index.html").write_text("<html>rsv</html>")
    with TestClient(create_app(make_settings(tmp_path / "data", api_key=KEY, static_dir=static))) as c:
        yield c


ROUTES = [
    ("GET", "/api/presets"),
    ("GET", "/api/presets/paper"),
    ("GET", "/api/runs"),
    ("POST", "/api/runs"),
    ("GET", f"/api/runs/{RID}"),
    ("GET", f"/api/runs/{RID}/summary"),
    ("GET", f"/api/runs/{RID}/log.mcap"),
    ("POST", f"/api/runs/{RID}/pause"),
    ("POST", f"/api/runs/{RID}/resume"),
    ("POST", f"/api/runs/{RID}/stop"),
    ("DELETE", f"/api/runs/{RID}"),
    ("PATCH", f"/api/runs/{RID}/params"),
]


@pytest.mark.parametrize(("method", "path"), ROUTES)
def test_routes_need_the_key(keyed: TestClient, method: str, path: str) -> None:
    assert keyed.request(method, path).status_code == 401
    assert keyed.request(method, path, headers={"X-API-Key": "wrong"}).status_code == 401
    ok = keyed.request(method, path, headers={"X-API-Key": KEY}, json={"preset": "paper", "duration_s": 0.2})
    assert ok.status_code != 401


def test_open_routes(keyed: TestClient) -> None:
    assert keyed.get("/api/health").status_code == 200
    assert keyed.get("/api/config").json()["auth_required"] is True
    r = keyed.get("/")
    assert r.status_code == 200 and "rsv" in r.text


def test_websocket_needs_the_key(keyed: TestClient) -> None:
    rid = keyed.post(
        "/api/runs", json={"preset": "paper", "speed": 1.0, "duration_s": 60.0}, headers={"X-API-Key": KEY}
    ).json()["id"]
    with pytest.raises(WebSocketDenialResponse) as info:
        with keyed.websocket_connect(f"/api/runs/{rid}/stream"):
            pass
    assert info.value.status_code == 401
    with keyed.websocket_connect(f"/api/runs/{rid}/stream", headers={"X-API-Key": KEY}) as ws:
        assert ws.receive_json()["type"] == "frame"
    with keyed.websocket_connect(f"/api/runs/{rid}/stream?api_key={KEY}") as ws:
        assert ws.receive_json()["type"] == "frame"
    keyed.post(f"/api/runs/{rid}/stop", headers={"X-API-Key": KEY})


@pytest.mark.parametrize(
    ("origin", "allowed"),
    [
        ("http://127.0.0.1:5173", True),
        ("http://localhost:3000", True),
        ("http://testserver", True),  # the server's own host
        ("https://evil.example", False),
        ("null", False),
        ("file://", False),
    ],
)
def test_websocket_origins(client: TestClient, origin: str, allowed: bool) -> None:
    rid = client.post("/api/runs", json={"preset": "paper", "speed": 1.0, "duration_s": 30.0}).json()["id"]
    if allowed:
        with client.websocket_connect(f"/api/runs/{rid}/stream", headers={"Origin": origin}) as ws:
            assert ws.receive_json()["type"] == "frame"
    else:
        with pytest.raises(WebSocketDisconnect) as info:
            with client.websocket_connect(f"/api/runs/{rid}/stream", headers={"Origin": origin}):
                pass
        assert info.value.code == 1008
    client.post(f"/api/runs/{rid}/stop")


def test_configured_origins(tmp_path: Path) -> None:
    settings = make_settings(tmp_path / "d", allowed_origins=["https://ops.example"])
    with TestClient(create_app(settings)) as c:
        rid = c.post("/api/runs", json={"preset": "paper", "speed": 1.0, "duration_s": 30.0}).json()["id"]
        with c.websocket_connect(f"/api/runs/{rid}/stream", headers={"Origin": "https://ops.example"}) as ws:
            assert ws.receive_json()["type"] == "frame"
        c.post(f"/api/runs/{rid}/stop")
