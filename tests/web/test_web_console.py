"""The operator's console in a real browser: the plan on a real (web-mercator) map with tiles from a local
tile server, the same map offline, and a batch run watched while it runs."""

from __future__ import annotations

import http.server
import math
import re
import threading
from collections.abc import Iterator
from typing import Any

import pytest
from rsv_web_testing import Server, free_port, wait_for
from test_web_plan_review import axe_violations, click_at

from rsv_engine.mission.geo import GeoFrame

pytestmark = pytest.mark.web



def _png() -> bytes:
    """A 1x1 PNG (Leaflet stretches it to the tile; what the test checks is which tiles were asked for)."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", 1, 1, 8, 6, 0, 0, 0)
    pixel = zlib.compress(b"\x00\x20\x40\x60\xff")
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", pixel) + chunk(b"IEND", b"")


PNG = _png()


class _Tiles(http.server.BaseHTTPRequestHandler):
    seen: list[str] = []

    def do_GET(self) -> None:  # noqa: N802 (http.server's name)
        type(self).seen.append(self.path)
        self.send_response(200)
        self.send_header("Content-Type", "image/png")
        self.send_header("Content-Length", str(len(PNG)))
        self.end_headers()
        self.wfile.write(PNG)

    def log_message(self, *args: Any) -> None:
        pass


@pytest.fixture
def tile_server() -> Iterator[tuple[str, list[str]]]:
    """A local XYZ tile server: its URL template and the paths it was asked for."""
    seen: list[str] = []
    handler = type("Tiles", (_Tiles,), {"seen": seen})
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{httpd.server_address[1]}/{{z}}/{{x}}/{{y}}.png", seen
    httpd.shutdown()
    httpd.server_close()


LON0, LAT0, D = 10.0, 59.9, 0.001  # a ~56 m x 111 m basin


def _geo_plan(server: Server) -> tuple[str, dict[str, Any]]:
    ring = [[LON0, LAT0], [LON0 + D, LAT0], [LON0 + D, LAT0 + D], [LON0, LAT0 + D], [LON0, LAT0]]
    doc = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {}, "geometry": {"type": "Polygon", "coordinates": [ring]}},
        {"type": "Feature", "properties": {"kind": "dock", "id": "quay"},
         "geometry": {"type": "Point", "coordinates": [LON0 + 0.1 * D, LAT0 + 0.1 * D]}},
        {"type": "Feature", "properties": {"kind": "boat", "id": "b1", "station": "quay"},
         "geometry": {"type": "Point", "coordinates": [LON0 + 0.5 * D, LAT0 + 0.5 * D]}},
    ]}  # fmt: skip
    r = server.api("POST", "/api/scenarios/geojson", json={"geojson": doc, "name": "basin"})
    assert r.status_code == 200, r.text
    sc = r.json()["scenario"]
    plan = server.api("POST", "/api/scenarios", json={"name": "basin", "scenario": sc})
    assert plan.status_code in (200, 201), plan.text
    return plan.json()["id"], sc


def _tile_of(lon: float, lat: float, z: int) -> tuple[int, int]:
    n = 2**z
    x = (lon + 180.0) / 360.0 * n
    y = (1.0 - math.asinh(math.tan(math.radians(lat))) / math.pi) / 2.0 * n
    return int(x), int(y)


def test_plan_on_real_map_tiles_line_up(server: Server, context: Any, tile_server: tuple[str, list[str]]) -> None:
    """A plan with a geographic origin is drawn on web mercator: the tiles asked for are the ones under the
    basin, and a dock drawn at its local metres sits on the pixel of its lon/lat (pyproj) to well under a pixel."""
    url, seen = tile_server
    plan_id, sc = _geo_plan(server)
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.add_init_script(f"localStorage.setItem('rsv.basemap', {url!r})")
    page.goto(f"{server.url}/?viewer=off#plan={plan_id}")
    page.wait_for_function("window.rsvPlan.m && window.rsvPlan.m.chart && window.rsvPlan.docks.length === 1",
                           timeout=20_000)
    page.wait_for_function("document.querySelectorAll('#plan-map .leaflet-tile-loaded').length > 0", timeout=15_000)
    z = page.evaluate("Math.round(window.rsvPlan.m.map.getZoom())")
    assert z >= 15  # a 100 m basin fills the map
    frame = GeoFrame.from_dict(sc["geo"])
    # The tile under the basin's centre was asked for (at the zoom shown, or its native cap 19).
    lon_c, lat_c = LON0 + D / 2, LAT0 + D / 2
    zt = min(z, 19)
    tx, ty = _tile_of(lon_c, lat_c, zt)
    assert f"/{zt}/{tx}/{ty}.png" in seen, seen[:10]
    # The dock's marker: its local metres through the page's chart vs its lon/lat (pyproj) on web mercator.
    dock_xy = sc["stations"][0]["position"]
    lon, lat = frame.to_lonlat([dock_xy])[0]
    px = page.evaluate(
        """([x, y, lon, lat]) => { const m = window.rsvPlan.m.map, z = m.getZoom();
           const a = m.options.crs.latLngToPoint(L.latLng(y, x), z);
           const b = L.CRS.EPSG3857.latLngToPoint(L.latLng(lat, lon), z);
           return [a.x - b.x, a.y - b.y, z]; }""",
        [dock_xy[0], dock_xy[1], float(lon), float(lat)],
    )
    assert math.hypot(px[0], px[1]) < 0.05, px  # pixels at zoom >= 15
    # The 2D map's legend and labels; the page stays accessible with the basemap, legend and labels.
    assert page.locator("#plan-map .leaflet-tile-loaded").count() > 0
    violations = axe_violations(page)
    assert violations == [], violations
    assert not errors
    page.close()


def test_plan_on_real_map_offline(server: Server, context: Any) -> None:
    """Tiles that cannot load (no internet): the basemap is given up after a few, the grid stays, the page says
    so once, and nothing throws."""
    plan_id, _ = _geo_plan(server)
    dead = free_port()
    page = context.new_page()
    errors: list[str] = []
    failed: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("requestfailed", lambda r: failed.append(r.url) if f":{dead}/" in r.url else None)
    page.add_init_script(f"localStorage.setItem('rsv.basemap', 'http://127.0.0.1:{dead}/{{z}}/{{x}}/{{y}}.png')")
    page.goto(f"{server.url}/?viewer=off#plan={plan_id}")
    page.wait_for_function("window.rsvPlan.m && window.rsvPlan.m.chart", timeout=20_000)
    page.wait_for_selector("#plan-map .map-note:not([hidden])", timeout=15_000)
    assert "unreachable" in page.inner_text("#plan-map .map-note")
    n = len(failed)
    page.mouse.move(700, 400)
    page.mouse.wheel(0, -300)  # zooming asks for no more tiles once the basemap is off
    page.wait_for_timeout(1500)
    assert len(failed) - n <= 2 and len(failed) < 40, len(failed)
    assert page.locator("#plan-map .leaflet-overlay-pane path").count() > 0  # the grid and the basin are drawn
    assert not errors
    page.close()


def test_batch_run_is_watchable_and_ends_true(server: Server, context: Any) -> None:
    """A batch run shows its boats, cards and charts while it runs (progress frames), and its pills say how
    it ended."""
    from rsv_engine.mission.presets import get_preset

    sc = get_preset("paper").model_dump(mode="json")
    sc["duration_s"] = 4000.0  # long enough to be watched for a few frames at 1 Hz
    page = context.new_page()
    page.goto(f"{server.url}/?viewer=off")
    page.wait_for_selector("#preset option[value=paper]", state="attached")
    r = server.api("POST", "/api/runs", json={"scenario": sc, "mode": "batch", "name": "watched batch"})
    assert r.status_code == 201, r.text
    run_id = r.json()["id"]
    page.goto(f"{server.url}/?viewer=off#run={run_id}")
    page.wait_for_function("document.querySelectorAll('.vehicle').length === 6", timeout=60_000)
    assert page.evaluate("window.rsvDashboard.rv.mode") == "live"
    assert "batch, 1 Hz" in page.inner_text("#stream-pill")
    t1 = page.evaluate("window.rsvDashboard.last.t_s")
    page.wait_for_function(f"window.rsvDashboard.last && window.rsvDashboard.last.t_s > {t1}", timeout=30_000)
    assert page.locator("#run-map path.leaflet-interactive, #run-map .leaflet-overlay-pane path").count() > 6
    # The cards' estimates come from the server (never a day for a margin of minutes).
    texts = page.locator(".vehicle .tte").all_inner_texts()
    assert not any(re.search(r"\dh ", t) and "charging" not in t for t in texts), texts
    # The map shows what the 3D view shows: centroids, the legend of modes, labels that can be hidden.
    assert page.locator("#run-map .centroid").count() == 6
    assert "returning" in page.inner_text("#run-map .map-legend")
    n_labels = page.locator("#run-map .map-label").count()
    assert n_labels >= 7  # six boats and the dock
    page.locator("#run-map .lbl-toggle").uncheck()
    page.wait_for_function("document.querySelectorAll('#run-map .map-label').length === 0", timeout=5_000)
    server.api("POST", f"/api/runs/{run_id}/stop")
    wait_for(lambda: server.api("GET", f"/api/runs/{run_id}").json()["status"] == "stopped", timeout=30, what="stopped")
    page.wait_for_function("document.querySelector('#stream-pill').textContent.includes('ended (stopped)')",
                           timeout=15_000)
    page.wait_for_function("document.querySelector('#run-status').textContent === 'stopped'", timeout=10_000)
    page.close()


def test_plan_page_on_a_phone_with_touch(server: Server, browser: Any) -> None:
    """390x844 with touch: the map comes first, full width, the tools reachable; a tap on Place boat then on
    the map places a boat."""
    ctx = browser.new_context(viewport={"width": 390, "height": 844}, has_touch=True, is_mobile=True,
                              device_scale_factor=2)
    try:
        page = ctx.new_page()
        page.goto(f"{server.url}/?viewer=off#plan")
        page.wait_for_function("window.rsvPlan.sc && window.rsvPlan.boats.length > 0", timeout=30_000)
        box = page.locator("#plan-map").bounding_box()
        assert box is not None and box["width"] >= 340 and box["height"] >= 300
        tools = page.locator("#plan-tools [data-tool=boat]").bounding_box()
        assert tools is not None and tools["y"] < box["y"] and tools["x"] + tools["width"] <= 390
        n = page.evaluate("window.rsvPlan.boats.length")
        page.locator("#plan-tools [data-tool=boat]").tap()
        page.wait_for_selector("#plan-tools [data-tool=boat][aria-pressed=true]")
        centre = page.evaluate(
            "(() => { const m = window.rsvPlan.m.map, c = m.latLngToContainerPoint(m.getCenter());"
            " const r = m.getContainer().getBoundingClientRect(); return [r.left + c.x, r.top + c.y]; })()")
        page.touchscreen.tap(centre[0] + 10, centre[1] + 10)
        page.wait_for_function(f"window.rsvPlan.boats.length === {n + 1}", timeout=10_000)
        assert page.evaluate("document.documentElement.scrollWidth") <= 392  # nothing wider than the phone
    finally:
        ctx.close()


def test_plan_page_at_1440x900_map_above_the_fold_and_no_shift(server: Server, browser: Any) -> None:
    """The whole map above the fold; an error appearing and going (a boat placed on land, then moved back)
    shifts nothing (layout-shift entries measured by the browser)."""
    ctx = browser.new_context(viewport={"width": 1440, "height": 900})
    try:
        page = ctx.new_page()
        page.goto(f"{server.url}/?viewer=off#plan")
        page.wait_for_function("window.rsvPlan.sc && window.rsvPlan.boats.length > 0", timeout=30_000)
        box = page.locator("#plan-map").bounding_box()
        assert box is not None and box["y"] + box["height"] <= 900 and box["height"] >= 360
        page.evaluate("""window.__shift = 0; new PerformanceObserver((l) => { for (const e of l.getEntries())
                         if (!e.hadRecentInput) window.__shift += e.value; })
                         .observe({type: 'layout-shift', buffered: false});""")
        before = page.locator("#plan-map").bounding_box()
        # A boat dragged out of the water (an error), then back.
        page.evaluate("""(() => { const b = window.rsvPlan.boats[0], p = b.mk.getLatLng();
            window.__home = p; b.mk.setLatLng([p.lat + 1e4, p.lng]); b.mk.fire('dragend'); })()""")
        page.wait_for_selector("#plan-errors:not([hidden])", timeout=10_000)
        page.evaluate("(() => { const b = window.rsvPlan.boats[0]; b.mk.setLatLng(window.__home);"
                      " b.mk.fire('dragend'); })()")
        page.wait_for_selector("#plan-errors", state="hidden", timeout=10_000)
        after = page.locator("#plan-map").bounding_box()
        assert before == after
        assert page.evaluate("window.__shift") < 0.01
    finally:
        ctx.close()


def test_run_map_draws_the_one_way_narrows_and_cards_show_time_waited(server: Server, context: Any) -> None:
    """A harbour with a one-way channel: the run map outlines each narrow (who holds it in its tooltip) and
    every boat's card says how long it waited (queued, blocked, yielding), live and after the run."""
    import numpy as np
    from harbours import narrow_channel

    h = narrow_channel(np.random.default_rng(3), 0, 600.0)
    page = context.new_page()
    page.goto(f"{server.url}/?viewer=off")
    page.wait_for_selector("#preset option[value=paper]", state="attached")
    r = server.api("POST", "/api/runs", json={"scenario": h.scenario, "mode": "live", "speed": 0, "name": "channel",
                                              "allow_infeasible": True})
    assert r.status_code == 201, r.text
    run_id = r.json()["id"]
    n = len(h.scenario["vehicles"])
    page.goto(f"{server.url}/?viewer=off#run={run_id}")
    page.wait_for_function(f"document.querySelectorAll('.vehicle').length === {n}", timeout=60_000)
    page.wait_for_function("(window.rsvDashboard.last?.narrows || []).length > 0", timeout=30_000)
    n_narrows = page.evaluate("window.rsvDashboard.last.narrows.length")
    page.wait_for_function(f"document.querySelectorAll('#run-map path.narrow').length === {n_narrows}",
                           timeout=10_000)
    assert "one-way narrow" in page.inner_text("#run-map .map-legend")
    waited = page.locator(".vehicle .wait").all_inner_texts()
    assert len(waited) == n and all(t and t != "—" for t in waited), waited
    server.api("POST", f"/api/runs/{run_id}/stop")
    wait_for(lambda: server.api("GET", f"/api/runs/{run_id}").json()["status"] == "stopped", timeout=30, what="stopped")
    summary = server.api("GET", f"/api/runs/{run_id}/summary").json()
    page.reload()  # review of the ended run: the waits come from its summary
    page.wait_for_function("window.rsvDashboard.waits !== null", timeout=30_000)
    page.wait_for_function(f"document.querySelectorAll('.vehicle .wait').length === {n}", timeout=30_000)
    per = summary["traffic"]["per_vehicle"]
    assert page.evaluate("Object.keys(window.rsvDashboard.waits).sort()") == sorted(per)
    page.close()


def test_plan_editor_undo_redo_and_escape(server: Server, context: Any) -> None:
    """Ctrl+Z / Ctrl+Shift+Z and the buttons step through the edits (a boat placed, a dock moved, a gain
    typed); Escape drops an island being drawn and puts the tool down."""
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(f"{server.url}/?viewer=off#plan")
    page.wait_for_function("window.rsvPlan.sc && window.rsvPlan.boats.length > 0", timeout=30_000)
    assert page.locator("#plan-undo").is_disabled() and page.locator("#plan-redo").is_disabled()
    n = page.evaluate("window.rsvPlan.boats.length")
    page.locator("#plan-tools [data-tool=boat]").click()
    click_at(page, 50.0, 50.0)
    page.wait_for_function(f"window.rsvPlan.boats.length === {n + 1}")
    dock0 = page.evaluate("(() => { const p = window.rsvPlan.docks[0].mk.getLatLng(); return [p.lng, p.lat]; })()")
    page.evaluate("""(() => { const d = window.rsvPlan.docks[0], p = d.mk.getLatLng();
        d.mk.setLatLng([p.lat, p.lng + 5]); d.mk.fire('dragend'); })()""")
    page.fill("#pf-gains-guidance-k_q_m_per_s", "1.7")
    page.locator("#pf-gains-guidance-k_q_m_per_s").dispatch_event("change")
    page.evaluate("document.activeElement.blur()")  # out of the field: Ctrl+Z is the editor's, not the field's
    dock_x = "window.rsvPlan.docks[0].mk.getLatLng().lng"
    gain = "document.querySelector('#pf-gains-guidance-k_q_m_per_s').value"
    page.keyboard.press("Control+z")  # the gain
    page.wait_for_function(f"{gain} !== '1.7'")
    page.keyboard.press("Control+z")  # the dock
    page.wait_for_function(f"Math.abs({dock_x} - {dock0[0]}) < 0.01")
    page.locator("#plan-undo").click()  # the boat
    page.wait_for_function(f"window.rsvPlan.boats.length === {n}")
    assert page.locator("#plan-undo").is_disabled()
    page.keyboard.press("Control+Shift+z")
    page.wait_for_function(f"window.rsvPlan.boats.length === {n + 1}")
    page.locator("#plan-redo").click()
    page.wait_for_function(f"Math.abs({dock_x} - {dock0[0] + 5}) < 0.01")
    page.keyboard.press("Control+Shift+z")
    page.wait_for_function(f"{gain} === '1.7'")
    assert page.locator("#plan-redo").is_disabled()
    # Escape while drawing an island: nothing added, the tool is put down.
    islands = page.evaluate("window.rsvPlan.islands.length")
    page.locator("#plan-tools [data-tool=island]").click()
    click_at(page, 40.0, 40.0)
    click_at(page, 60.0, 40.0)
    click_at(page, 60.0, 60.0)
    page.keyboard.press("Escape")
    page.wait_for_selector("#plan-tools [data-tool=island][aria-pressed=false]")
    click_at(page, 40.0, 40.0)  # a click after Escape draws nothing either
    page.wait_for_timeout(300)
    assert page.evaluate("window.rsvPlan.islands.length") == islands
    assert page.evaluate("window.rsvPlan.m.map.pm.globalDrawModeEnabled()") is False
    assert page.evaluate("window.rsvPlan.boats.length") == n + 1  # Escape undid nothing
    assert not errors, errors
    page.close()


def test_every_page_passes_axe_on_desktop_and_phone(server: Server, browser: Any) -> None:
    """axe-core finds no serious or critical violation on the sweeps page and /docs (vendored Swagger UI) at
    1440x900 and 390x844, nor on the run page's status pills in every state (failed, disconnected included);
    at 360 px nothing is wider than the screen."""
    for viewport in ({"width": 1440, "height": 900}, {"width": 390, "height": 844}):
        ctx = browser.new_context(viewport=viewport, has_touch=viewport["width"] < 500)
        try:
            page = ctx.new_page()
            page.goto(f"{server.url}/sweeps.html")
            page.wait_for_selector("#base option", state="attached", timeout=20_000)
            assert axe_violations(page) == [], ("sweeps", viewport)
            page.goto(f"{server.url}/docs")
            page.wait_for_selector(".opblock-summary-control", timeout=20_000)
            assert axe_violations(page) == [], ("docs", viewport)
            assert page.locator(".opblock-summary-control a[href]").count() == 0  # no link inside a button
        finally:
            ctx.close()
    ctx = browser.new_context(viewport={"width": 1440, "height": 900})
    try:
        page = ctx.new_page()
        run_id = server.start_run("paper", speed=1.0, name="pills")["id"]
        page.goto(f"{server.url}/?viewer=off#run={run_id}")
        page.wait_for_function("document.querySelectorAll('.vehicle').length === 6", timeout=60_000)
        # Nothing wider than the narrowest phone (360 px): the live run page (its review bar wraps), and below
        # the plan page.
        page.set_viewport_size({"width": 360, "height": 740})
        page.wait_for_timeout(800)
        assert page.evaluate("document.documentElement.scrollWidth") <= 360
        page.set_viewport_size({"width": 1440, "height": 900})
        server.api("POST", f"/api/runs/{run_id}/stop")
        page.wait_for_function("document.querySelector('#stream-pill').textContent.includes('ended')", timeout=20_000)
        for cls in ("pill-ok", "pill-wait", "pill-warn", "pill-bad"):
            page.evaluate(f"""(() => {{ for (const id of ['#stream-pill', '#server-pill', '#rv-mode'])
                {{ const p = document.querySelector(id); if (p) {{ p.hidden = false; p.className = 'pill {cls}';
                   p.textContent = 'disconnected'; }} }} }})()""")
            assert axe_violations(page) == [], cls
        page.set_viewport_size({"width": 360, "height": 740})
        page.goto(f"{server.url}/?viewer=off#plan")
        page.wait_for_function("window.rsvPlan.sc && window.rsvPlan.boats.length > 0", timeout=30_000)
        assert page.evaluate("document.documentElement.scrollWidth") <= 360
    finally:
        ctx.close()
