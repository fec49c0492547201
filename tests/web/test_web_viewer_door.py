"""The dashboard's 3D view goes through the API's door: with a key, the iframe loads /viser/ on the page's own
origin and viser's client connects through the proxy; the key is needed for both."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import httpx
import pytest
from rsv_web_testing import Server

KEY = "door-browser-key-91ab"


@pytest.fixture(scope="module")
def keyed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    srv = Server(tmp_path_factory.mktemp("door") / "data", api_key=KEY).start()
    yield srv
    srv.stop()


def test_the_dashboard_iframe_shows_the_run_through_the_proxy_with_the_key(keyed: Server, browser: Any) -> None:
    run = keyed.start_run("paper", speed=2.0)
    context = browser.new_context(viewport={"width": 1280, "height": 900})
    context.add_init_script(f"localStorage.setItem('rsv.apiKey', {KEY!r})")
    requests: list[str] = []
    context.on("request", lambda r: requests.append(r.url))
    try:
        page = context.new_page()
        sockets: list[str] = []
        page.on("websocket", lambda ws: sockets.append(ws.url))
        page.goto(f"{keyed.url}/#run={run['id']}")
        page.locator("#tab-3d").click()  # the dashboard loads the 3D view only on its tab
        frame = page.frame_locator("#viser")
        frame.get_by_text(f"run {run['id'][:8]}").first.wait_for(state="attached", timeout=60_000)
        src = page.locator("#viser").get_attribute("src") or ""
        assert src.startswith("/viser/?api_key="), src
        # Nothing talks to viser's own port: the page and its websocket use the API's origin only.
        viser_port = httpx.get(f"{keyed.url}/api/config").json()["viser_port"]
        assert not [u for u in requests + sockets if f":{viser_port}" in u], (requests, sockets)
        assert f"ws://127.0.0.1:{keyed.port}/viser/run/{run['id']}?api_key={KEY}" in sockets, sockets
    finally:
        context.close()
        keyed.api("POST", f"/api/runs/{run['id']}/stop")


def test_without_the_key_the_viewer_page_is_refused(keyed: Server, browser: Any) -> None:
    page = browser.new_page()
    try:
        response = page.goto(f"{keyed.viser_url}/")
        assert response is not None and response.status == 401
        assert "Viser" not in page.content()
    finally:
        page.close()
