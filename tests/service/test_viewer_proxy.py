"""The 3D view behind the API's door: /viser/ proxies viser's page and websocket with the
stream's key and Origin checks; viser itself listens on loopback and refuses anything not from the proxy.

The websocket tests speak viser's own protocol (msgpack + zstd, as its browser client does) through a real
`rsv serve`: a key holder moves the speed slider of the 3D GUI and the run's speed changes.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import msgspec
import pytest
import viser
import zstandard
from rsv_server_testing import ServerProcess, start_run, wait_for
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import ClientConnection, connect

KEY = "proxy-test-key-5f2c"
FOREIGN = "http://evil.example"
PROTOCOL = f"viser-v{viser.__version__}"
SPEED_LABEL = "Speed (x real time)"  # server/viewer/panel.py's slider


@pytest.fixture(scope="module")
def open_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    srv = ServerProcess(tmp_path_factory.mktemp("open") / "data", viser=True, clean_env=True).start()
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def keyed_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    srv = ServerProcess(tmp_path_factory.mktemp("keyed") / "data", viser=True, api_key=KEY, clean_env=True).start()
    yield srv
    srv.stop()


def _viser_port(srv: ServerProcess, **kw: Any) -> int:
    port = httpx.get(f"{srv.base_url}/api/config", **kw).json()["viser_port"]
    assert isinstance(port, int) and port > 0
    return port


def _decode(raw: bytes) -> list[dict[str, Any]]:
    """viser's server->client frame: [u64 msgpack size][u64 zstd size][zstd msgpack]...binary buffers."""
    size, csize = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[16 : 16 + csize], max_output_size=size)
    return list(msgspec.msgpack.decode(inner)["messages"])


def _send(ws: ClientConnection, message: dict[str, Any]) -> None:
    ws.send(msgspec.msgpack.encode(message))


def _hello(ws: ClientConnection) -> None:
    """What the browser client sends first: its camera (viser treats a client as connected after it)."""
    _send(ws, {
        "type": "ViewerCameraMessage", "wxyz": (1.0, 0.0, 0.0, 0.0), "position": (0.0, -50.0, 40.0), "fov": 1.0,
        "near": 0.01, "far": 1000.0, "image_height": 600, "image_width": 800, "look_at": (0.0, 0.0, 0.0),
        "up_direction": (0.0, 0.0, 1.0),
    })  # fmt: skip


def _find_slider(ws: ClientConnection, label: str, timeout: float = 20.0) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        raw = ws.recv(timeout=max(0.1, deadline - time.monotonic()))
        if not isinstance(raw, bytes):
            continue
        for m in _decode(raw):
            if m.get("type") == "GuiSliderMessage" and (m.get("props") or {}).get("label") == label:
                return str(m["uuid"])
    raise AssertionError(f"no {label!r} slider within {timeout} s")


def _wait_attached(ws: ClientConnection, timeout: float = 20.0) -> None:
    """Until the tab's status line shows the run running (the view is attached and fed)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        raw = ws.recv(timeout=max(0.1, deadline - time.monotonic()))
        if isinstance(raw, bytes) and any(
            "**running**" in str((m.get("updates") or {}).get("_markdown", "")) for m in _decode(raw)
        ):
            return
    raise AssertionError(f"the view did not attach within {timeout} s")


def _refused_status(url: str, **kw: Any) -> int:
    with pytest.raises(InvalidStatus) as info:
        with connect(url, subprotocols=[PROTOCOL], open_timeout=10, **kw):  # type: ignore[list-item]
            pass
    return int(info.value.response.status_code)


def test_page_is_served_through_the_api_with_framing_and_referrer_locked(open_server: ServerProcess) -> None:
    r = httpx.get(f"{open_server.base_url}/viser/?darkMode", timeout=30)
    assert r.status_code == 200 and "Viser client" in r.text
    assert r.headers["content-security-policy"] == "frame-ancestors 'self'"
    assert r.headers["referrer-policy"] == "no-referrer"
    redirect = httpx.get(f"{open_server.base_url}/viser?darkMode", timeout=30)
    assert redirect.status_code == 307 and redirect.headers["location"] == "/viser/?darkMode"


def test_without_a_key_a_foreign_origin_can_neither_read_nor_control(open_server: ServerProcess) -> None:
    base = open_server.base_url
    assert httpx.get(f"{base}/viser/", headers={"Origin": FOREIGN}).status_code == 403
    assert httpx.get(f"{base}/viser/", headers={"Sec-Fetch-Site": "cross-site"}).status_code == 403
    url = f"{open_server.ws_url}/viser/"
    assert _refused_status(url, origin=FOREIGN) == 403  # type: ignore[arg-type]
    assert _refused_status(url.rstrip("/"), origin=FOREIGN) == 403  # type: ignore[arg-type]


def test_the_default_websocket_of_the_page_reaches_viser(open_server: ServerProcess) -> None:
    """Opened without ?websocket=, viser's client connects to its page address minus the slash: /viser."""
    with connect(f"{open_server.ws_url}/viser", subprotocols=[PROTOCOL], max_size=None) as ws:  # type: ignore[list-item]
        assert ws.subprotocol == PROTOCOL
        _hello(ws)
        assert _find_slider(ws, SPEED_LABEL)


def test_viser_listens_on_loopback_only_and_refuses_connections_not_from_the_proxy(
    open_server: ServerProcess,
) -> None:
    port = _viser_port(open_server)
    listening = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            if state == "0A" and int(local.rsplit(":", 1)[1], 16) == port:  # LISTEN
                listening.append(local.rsplit(":", 1)[0])
    assert listening and set(listening) <= {"0100007F", "00000000000000000000000001000000"}, listening
    # Direct, with the loopback Origin a browser page would send: closed before any message.
    received: list[Any] = []
    direct = f"ws://127.0.0.1:{port}/"
    with pytest.raises(ConnectionClosed) as info:
        with connect(direct, subprotocols=[PROTOCOL], origin=f"http://127.0.0.1:{port}") as ws:  # type: ignore[list-item,arg-type]
            with contextlib.suppress(ConnectionClosed):
                _hello(ws)
            while True:
                received.append(ws.recv(timeout=10))
    assert received == [] and info.value.rcvd is not None and info.value.rcvd.code == 1008


def test_with_a_key_nothing_is_readable_without_it_and_foreign_origins_are_refused(
    keyed_server: ServerProcess,
) -> None:
    base, ws = keyed_server.base_url, keyed_server.ws_url
    assert httpx.get(f"{base}/viser/").status_code == 401
    assert httpx.get(f"{base}/viser/?api_key=wrong").status_code == 401
    assert httpx.get(f"{base}/viser/", headers={"Origin": FOREIGN, "X-API-Key": KEY}).status_code == 403
    assert httpx.get(f"{base}/viser/?api_key={KEY}").status_code == 200
    assert _refused_status(f"{ws}/viser/") == 401
    assert _refused_status(f"{ws}/viser/?api_key={KEY}", origin=FOREIGN) == 403  # type: ignore[arg-type]


def test_a_key_holder_edits_the_run_from_the_3d_gui(keyed_server: ServerProcess) -> None:
    with keyed_server.client(headers={"X-API-Key": KEY}) as c:
        rid = start_run(c, speed=1.0, duration_s=600.0)["id"]
        url = f"{keyed_server.ws_url}/viser/run/{rid}?api_key={KEY}"
        with connect(url, subprotocols=[PROTOCOL], origin=keyed_server.base_url, max_size=None) as ws:  # type: ignore[list-item,arg-type]
            assert ws.subprotocol == PROTOCOL
            _hello(ws)
            uuid = _find_slider(ws, SPEED_LABEL)
            _wait_attached(ws)
            _send(ws, {"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": 3.0}})
            wait_for(lambda: c.get(f"/api/runs/{rid}").json()["speed"] == 3.0, timeout=20, what="speed edit")
        c.post(f"/api/runs/{rid}/stop")


def test_viewer_tabs_are_capped_like_stream_clients(tmp_path: Path) -> None:
    """RSV_MAX_WS_CLIENTS also bounds the 3D viewer's tabs (all runs together): the next one gets 429."""
    from fastapi.testclient import TestClient
    from rsv_server_testing import make_settings
    from starlette.testclient import WebSocketDenialResponse

    from server.main import create_app

    settings = make_settings(tmp_path / "data", viser_enabled=True, viser_port=0, max_ws_clients=1)
    with TestClient(create_app(settings)) as client:
        with client.websocket_connect("/viser/", subprotocols=[PROTOCOL]) as first:
            _send_bytes = msgspec.msgpack.encode({"type": "ViewerCameraMessage", "wxyz": (1.0, 0.0, 0.0, 0.0),
                "position": (0.0, -50.0, 40.0), "fov": 1.0, "near": 0.01, "far": 1000.0, "image_height": 600,
                "image_width": 800, "look_at": (0.0, 0.0, 0.0), "up_direction": (0.0, 0.0, 1.0)})  # fmt: skip
            first.send_bytes(_send_bytes)
            assert _decode(first.receive_bytes())  # viser talks through the proxy
            with pytest.raises(WebSocketDenialResponse) as info:
                with client.websocket_connect("/viser/", subprotocols=[PROTOCOL]):
                    pass
            assert info.value.status_code == 429

        def reconnects() -> bool:  # the slot frees once the first relay has wound down
            try:
                with client.websocket_connect("/viser/", subprotocols=[PROTOCOL]) as again:
                    again.send_bytes(_send_bytes)
                    return bool(_decode(again.receive_bytes()))
            except WebSocketDenialResponse:
                return False

        wait_for(reconnects, timeout=10, period=0.1, what="a free viewer slot")
