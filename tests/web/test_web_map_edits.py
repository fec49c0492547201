"""Live edits from the run's 2D map in a real browser: density hotspots added, moved, reshaped and removed,
docks moved, through PATCH /params (the server's scenario is read back after each), and a refused edit (a
dock on land: 422) shown on the map; at 1440x900 with the mouse and at 390x844 with touch."""

from __future__ import annotations

from typing import Any

import pytest
from rsv_web_testing import Server, wait_for

pytestmark = pytest.mark.web

SPEED = 1.0  # x real time: the run stays live (and editable) for the whole test, at little CPU


def _scenario(server: Server, run_id: str) -> dict[str, Any]:
    r = server.api("GET", f"/api/runs/{run_id}/scenario")
    assert r.status_code == 200, r.text
    return r.json()


def _hotspots(server: Server, run_id: str) -> list[dict[str, Any]]:
    return list(_scenario(server, run_id)["density"].get("components") or [])


def _px(page: Any, x: float, y: float) -> tuple[float, float]:
    """Page pixels of local metres (x, y) on the run map."""
    p = page.evaluate(
        """([x, y]) => { const m = window.rsvDashboard.map.map, p = m.latLngToContainerPoint([y, x]);
           const r = m.getContainer().getBoundingClientRect(); return [r.left + p.x, r.top + p.y]; }""",
        [x, y],
    )
    return float(p[0]), float(p[1])


def _open_run(server: Server, page: Any) -> str:
    run_id = server.start_run("paper", speed=SPEED, name="map edits")["id"]
    page.goto(f"{server.url}/?viewer=off#run={run_id}")
    page.wait_for_selector("#map-edit .add-hot:enabled", timeout=60_000)
    page.wait_for_function("document.querySelectorAll('#run-map .pm-dock.live-edit').length === 6", timeout=20_000)
    return run_id


def _stop(server: Server, run_id: str) -> None:
    server.api("POST", f"/api/runs/{run_id}/stop")
    wait_for(lambda: server.api("GET", f"/api/runs/{run_id}").json()["status"] == "stopped", timeout=30, what="stopped")


def test_map_edits_with_the_mouse(server: Server, browser: Any) -> None:
    """Add a hotspot with a click, drag it, drag a dock; drag a dock onto land: refused, named, put back."""
    ctx = browser.new_context(viewport={"width": 1440, "height": 900})
    page = ctx.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    try:
        run_id = _open_run(server, page)
        n0 = len(_hotspots(server, run_id))
        page.locator("#map-edit .add-hot").click()
        page.mouse.click(*_px(page, 60.0, 40.0))
        wait_for(lambda: len(_hotspots(server, run_id)) == n0 + 1, timeout=10, what="hotspot added")
        added = _hotspots(server, run_id)[-1]
        assert abs(added["mean"][0] - 60.0) < 1.0 and abs(added["mean"][1] - 40.0) < 1.0, added
        page.wait_for_selector("#map-edit .edit-result.ok", timeout=5_000)
        # Drag it 20 m west: the server's hotspot moves with it (same count).
        page.wait_for_function(f"document.querySelectorAll('#run-map .pm-hot.live-edit').length === {n0 + 1}",
                               timeout=10_000)
        x0, y0 = _px(page, *added["mean"])
        page.mouse.move(x0, y0)
        page.mouse.down()
        x1, y1 = _px(page, added["mean"][0] - 20.0, added["mean"][1])
        page.mouse.move((x0 + x1) / 2, y1, steps=4)
        page.mouse.move(x1, y1, steps=4)
        page.mouse.up()
        wait_for(lambda: any(abs(g["mean"][0] - (added["mean"][0] - 20.0)) < 1.0 for g in _hotspots(server, run_id)),
                 timeout=10, what="hotspot moved")
        assert len(_hotspots(server, run_id)) == n0 + 1
        # A dock dragged 10 m east stays in the water: accepted.
        dock = _scenario(server, run_id)["stations"][0]
        dx, dy = _px(page, *dock["position"])
        ex, ey = _px(page, dock["position"][0] + 10.0, dock["position"][1])
        page.mouse.move(dx, dy)
        page.mouse.down()
        page.mouse.move(ex, ey, steps=6)
        page.mouse.up()
        moved_x = dock["position"][0] + 10.0
        wait_for(lambda: abs(_scenario(server, run_id)["stations"][0]["position"][0] - moved_x) < 1.0,
                 timeout=10, what="dock moved")
        # The same dock dragged out of the area (onto land): 422, named on the map, the server keeps it.
        page.wait_for_timeout(300)
        before = _scenario(server, run_id)["stations"][0]["position"]
        dx, dy = _px(page, *before)
        ex, ey = _px(page, -15.0, before[1])
        page.mouse.move(dx, dy)
        page.mouse.down()
        page.mouse.move(ex, ey, steps=6)
        page.mouse.up()
        page.wait_for_selector("#map-edit .edit-result.err", timeout=10_000)
        text = page.inner_text("#map-edit .edit-result")
        assert "422" in text and "stations.0.position" in text and "not in the water" in text, text
        assert _scenario(server, run_id)["stations"][0]["position"] == before
        # The marker went back to where the run has its dock.
        back = page.evaluate("""(() => { const m = document.querySelector('#run-map .pm-dock.live-edit');
            const r = m.getBoundingClientRect(); return [r.left + r.width / 2, r.top + r.height / 2]; })()""")
        bx, by = _px(page, *before)
        assert abs(back[0] - bx) < 3 and abs(back[1] - by) < 3, (back, bx, by)
        _stop(server, run_id)
        # An ended run: the map no longer edits.
        page.wait_for_selector("#map-edit .add-hot:disabled", timeout=20_000)
        assert page.locator("#run-map .pm-dock.live-edit").count() == 0
        assert not errors, errors
    finally:
        ctx.close()


def test_map_edits_with_touch_on_a_phone(server: Server, browser: Any) -> None:
    """390x844 with touch: tap Add hotspot then the water; tap the hotspot, change its weight, then remove it;
    a dock typed onto land in its pop-up is refused and the refusal is shown."""
    ctx = browser.new_context(viewport={"width": 390, "height": 844}, has_touch=True, is_mobile=True,
                              device_scale_factor=2)
    page = ctx.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    try:
        run_id = _open_run(server, page)
        page.locator("#run-map").scroll_into_view_if_needed()
        # The legend starts folded on a phone (open, it covers the map and takes the taps).
        assert page.locator("#run-map details.map-legend").get_attribute("open") is None
        n0 = len(_hotspots(server, run_id))
        page.locator("#map-edit .add-hot").tap()
        page.touchscreen.tap(*_px(page, 50.0, 50.0))
        wait_for(lambda: len(_hotspots(server, run_id)) == n0 + 1, timeout=10, what="hotspot added")
        page.wait_for_function(f"document.querySelectorAll('#run-map .pm-hot.live-edit').length === {n0 + 1}",
                               timeout=10_000)
        page.wait_for_timeout(300)
        marker = page.locator("#run-map .pm-hot.live-edit").nth(n0)
        marker.tap()
        pop = page.locator("#run-map .leaflet-popup .edit-pop")
        pop.locator("input.w").fill("7.5")
        pop.locator("button.apply").tap()
        wait_for(lambda: _hotspots(server, run_id)[-1]["weight"] == 7.5, timeout=10, what="weight set")
        page.wait_for_function(f"document.querySelectorAll('#run-map .pm-hot.live-edit').length === {n0 + 1}",
                               timeout=10_000)
        page.wait_for_timeout(300)
        page.locator("#run-map .pm-hot.live-edit").nth(n0).tap()
        page.locator("#run-map .leaflet-popup .edit-pop button.remove").tap()
        wait_for(lambda: len(_hotspots(server, run_id)) == n0, timeout=10, what="hotspot removed")
        # A dock typed onto land: refused, the refusal on the map. (The pop-ups panned the map to show
        # themselves and two quick taps zoom it: once it settles, the area is fitted again, as the operator
        # would pan back.)
        page.wait_for_timeout(800)
        page.evaluate("window.rsvDashboard.map.fitRings([[[0, 0], [100, 0], [100, 100], [0, 100]]])")
        page.wait_for_timeout(300)
        before = _scenario(server, run_id)["stations"][1]["position"]
        page.locator("#run-map .pm-dock.live-edit").nth(1).tap()
        pop = page.locator("#run-map .leaflet-popup .edit-pop")
        pop.locator("input.x").fill("-40")
        pop.locator("button.apply").tap()
        page.wait_for_selector("#map-edit .edit-result.err", timeout=10_000)
        assert "not in the water" in page.inner_text("#map-edit .edit-result")
        assert _scenario(server, run_id)["stations"][1]["position"] == before
        assert page.evaluate("document.documentElement.scrollWidth") <= 392
        _stop(server, run_id)
        assert not errors, errors
    finally:
        ctx.close()
