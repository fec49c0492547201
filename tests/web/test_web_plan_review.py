"""The plan page and the review in a real browser: draw water with an island, docks, boats; save, reload, run as
batch, review it and scrub to an event; an uploaded scenario without gains; the low-margin banner; axe-core."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from rsv_web_testing import Server, wait_for

from rsv_engine.mission.presets import get_preset

AXE = Path(__file__).resolve().parent / "vendor" / "axe-core" / "axe.min.js"


def axe_violations(page: Any) -> list[dict[str, Any]]:
    """Serious and critical axe-core violations of the page as it is now."""
    page.add_script_tag(path=str(AXE))
    result = page.evaluate("async () => (await axe.run(document, {resultTypes: ['violations']})).violations")
    return [
        {"id": v["id"], "impact": v["impact"], "nodes": [n["target"] for n in v["nodes"]][:5]}
        for v in result
        if v["impact"] in ("serious", "critical")
    ]


def click_at(page: Any, x: float, y: float, *, button: str = "left") -> None:
    """A real mouse click on the plan map at local metres (x, y)."""
    px = page.evaluate(
        """([x, y]) => { const m = window.rsvPlan.m.map; const p = m.latLngToContainerPoint([y, x]);
           const r = m.getContainer().getBoundingClientRect(); return [r.left + p.x, r.top + p.y]; }""",
        [x, y],
    )
    page.mouse.click(px[0], px[1], button=button)


def view_box(page: Any) -> tuple[float, float, float, float]:
    b = page.evaluate(
        "(() => { const b = window.rsvPlan.m.map.getBounds();"
        " return [b.getWest(), b.getSouth(), b.getEast(), b.getNorth()]; })()"
    )
    return tuple(b)


def test_draw_save_reload_run_batch_review_and_scrub(server: Server, context: Any, output_dir: Path) -> None:
    """Draw an area with an island, two docks, four boats; save, reload, run as batch, review, scrub, play."""
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(server.url + "/?viewer=off#plan")
    page.wait_for_function("window.rsvPlan.sc && document.querySelectorAll('#plan-form input').length > 20")
    page.select_option("#plan-new", "__blank__")
    page.wait_for_function("window.rsvPlan.sc && window.rsvPlan.sc.vehicles.length === 0")

    # Draw the area (a 100 m square in the middle of the view) and an island in it.
    w, s, e, n = view_box(page)
    cx, cy = (w + e) / 2, (s + n) / 2
    square = [(cx - 50, cy - 50), (cx + 50, cy - 50), (cx + 50, cy + 50), (cx - 50, cy + 50)]
    page.click("[data-tool=area]")
    for p in [*square, square[0]]:
        click_at(page, *p)
    page.wait_for_function("window.rsvPlan.area !== null")
    island = [(cx + 5, cy - 10), (cx + 25, cy - 10), (cx + 15, cy + 12)]
    page.click("[data-tool=island]")
    for p in [*island, island[0]]:
        click_at(page, *p)
    page.wait_for_function("window.rsvPlan.islands.length === 1")

    # Two docks, then four boats spread over the western half.
    page.click("[data-tool=dock]")
    click_at(page, cx - 45, cy - 45)
    click_at(page, cx - 45, cy + 45)
    page.click("[data-tool=dock]")  # off
    page.fill("#plan-spread-n", "4")
    page.click("[data-tool=spread]")
    click_at(page, cx - 40, cy - 40)
    click_at(page, cx - 5, cy + 40)
    page.wait_for_function("window.rsvPlan.boats.length === 4")
    assert page.inner_text("#plan-summary").startswith("1 island(s) · 2 dock(s) · 4 boat(s)")

    # One boat starts just above its return threshold (h_en(0) = 4 mV): it heads home within the run.
    boats = page.evaluate("window.rsvPlan.boats.map(b => [b.id, b.mk.getLatLng().lng, b.mk.getLatLng().lat,"
                          " b.station])")  # fmt: skip
    docks = page.evaluate("window.rsvPlan.docks.map(d => [d.id, d.mk.getLatLng().lng, d.mk.getLatLng().lat,"
                          " d.radius_m])")  # fmt: skip
    bid, bx, by, bst = boats[0]
    dock = next(d for d in docks if d[0] == bst)
    eps = 524.0 + 0.2 / 0.5 * max(math.dist((bx, by), (dock[1], dock[2])) - dock[3], 0.0)
    e0 = round(3000.0 + eps + 4.0, 1)
    page.fill(f"#plan-boats li[data-boat={bid}] input.energy", str(e0))
    page.dispatch_event(f"#plan-boats li[data-boat={bid}] input.energy", "change")
    page.fill("#pf-duration_s", "30")
    page.dispatch_event("#pf-duration_s", "change")
    page.fill("#plan-name", "harbour with an island")
    page.wait_for_function("document.querySelector('#plan-errors').hidden", timeout=10_000)

    # An invalid gain is named next to its field.
    page.fill("#pf-gains-differentiator-k3", "1.5")
    page.dispatch_event("#pf-gains-differentiator-k3", "change")
    page.wait_for_selector("[data-field='gains.differentiator.k3'] .field-error:not([hidden])", timeout=10_000)
    page.fill("#pf-gains-differentiator-k3", "2.5")
    page.dispatch_event("#pf-gains-differentiator-k3", "change")
    page.wait_for_function("document.querySelector('#plan-errors').hidden", timeout=10_000)

    page.click("#plan-save")
    page.wait_for_function("window.rsvPlan.id !== null && !window.rsvPlan.dirty")
    plan_id = page.evaluate("window.rsvPlan.id")
    page.screenshot(path=str(output_dir / "plan-drawn.png"), timeout=60_000)
    violations = axe_violations(page)
    assert violations == [], json.dumps(violations, indent=1)

    # The saved plan, from the API: the island is a hole, the boat energies are kept.
    plan = server.api("GET", f"/api/scenarios/{plan_id}").json()
    region = plan["scenario"]["region"]
    assert len(region["holes"]) == 1 and len(region["exterior"]) == 4
    assert len(plan["scenario"]["stations"]) == 2 and len(plan["scenario"]["vehicles"]) == 4
    assert plan["scenario"]["vehicles"][0]["energy_mv"] == e0 and plan["scenario"]["duration_s"] == 30

    # GeoJSON out and back in: the same water, docks and boats.
    with page.expect_download() as info:
        page.click(".plan-files > summary")  # the file actions' menu
        page.click("#plan-dl-geojson")
    gj_path = output_dir / "plan.geojson"
    info.value.save_as(gj_path)
    gj = json.loads(gj_path.read_text())
    assert [f["properties"]["kind"] for f in gj["features"]].count("boat") == 4
    page.set_input_files("#plan-upload", str(gj_path))
    page.wait_for_function("window.rsvPlan.id === null && window.rsvPlan.boats.length === 4")
    assert page.evaluate("window.rsvPlan.islands.length") == 1 and page.evaluate("window.rsvPlan.docks.length") == 2

    # Reload: the plan comes back from the registry; run it as batch.
    page.goto(server.url + f"/?viewer=off#plan={plan_id}")
    page.reload()
    page.wait_for_function(f"window.rsvPlan.id === '{plan_id}' && window.rsvPlan.boats.length === 4")
    assert page.evaluate("window.rsvPlan.islands.length") == 1
    assert page.locator(f"#plans [data-plan='{plan_id}']").count() == 1
    page.click("#plan-run-batch")
    page.wait_for_selector("#run-view:not([hidden])")
    page.wait_for_selector("#run-status.st-finished", timeout=90_000)
    page.wait_for_function("window.rsvDashboard.rv.loaded && window.rsvDashboard.shown", timeout=30_000)
    run_id = page.evaluate("window.rsvDashboard.selected")
    run = server.api("GET", f"/api/runs/{run_id}").json()
    assert run["source"] == f"plan:{plan_id}" and run["name"] == "harbour with an island"

    # The review: the final state, charts from the log, and the return of the low boat among the events.
    # (the last progress frame of the batch may be on screen for a moment before the log's final state)
    page.wait_for_function("Math.abs(window.rsvDashboard.shown.t_s - 30.0) < 0.06", timeout=15_000)
    assert page.locator("#chart-margin canvas").count() == 1
    page.wait_for_function(
        f"[...document.querySelectorAll('#events .ev-jump')].some(b => b.textContent.includes('{bid}'))"
    )
    button = page.locator("#events .ev-jump", has_text=bid).last
    t_event = float(button.get_attribute("data-t"))
    assert 0 < t_event < 30
    button.click()
    page.wait_for_function(f"window.rsvDashboard.shown && Math.abs(window.rsvDashboard.shown.t_s - {t_event}) < 0.06")
    assert page.evaluate("window.rsvDashboard.rv.t") == t_event
    k = page.evaluate(f"window.rsvDashboard.shown.vehicles.findIndex(v => v.id === '{bid}')")
    after = page.evaluate(f"window.rsvDashboard.shown.vehicles[{k}]")
    assert after["h_en"] < 60 and page.locator(f".vehicle[data-vehicle={bid}].alert-warn").count() == 1
    assert page.inner_text("#rv-time").startswith(f"{t_event:.1f} / 30.0 s")

    # Play at x100 from the start: time moves on its own.
    page.select_option("#rv-speed", "100")
    page.locator("#rv-slider").fill("0")
    page.click("#rv-play")
    page.wait_for_function("window.rsvDashboard.rv.t > 10", timeout=15_000)
    page.click("#rv-play")
    page.screenshot(path=str(output_dir / "review.png"), timeout=60_000)
    violations = axe_violations(page)
    assert violations == [], json.dumps(violations, indent=1)
    assert errors == []


def test_uploaded_scenario_without_gains_edit_and_low_margin_banner(
    server: Server, context: Any, output_dir: Path
) -> None:
    """A scenario file that leaves `gains` (and battery) to defaults: every gain is listed and editable; a
    boat below the warning margin shows the banner and its card highlighted in the live run."""
    sc = get_preset("paper").model_dump(mode="json", exclude={"gains", "vessel", "disturbance"})
    sc["duration_s"] = 300.0
    sc["vehicles"][0]["energy_mv"] = 3600.0  # h_en(0) ~ 45 mV: below the 60 mV warning level
    path = output_dir / "scenario-without-gains.json"
    path.write_text(json.dumps(sc))
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(server.url + "/?viewer=off")
    page.wait_for_selector("#preset option[value=paper]", state="attached")
    page.click(".seg[data-source=scenario]")
    page.set_input_files("#scenario-file", str(path))
    page.wait_for_function("document.querySelector('#scenario-json').value.length > 100")
    page.fill("#speed", "2")
    page.click("#start-run")
    page.wait_for_selector("#run-view:not([hidden])")
    page.wait_for_function("document.querySelectorAll('#gain-name option').length >= 28", timeout=15_000)
    page.select_option("#gain-name", "control.k3")
    assert page.input_value("#gain-value") == "1.0" or page.input_value("#gain-value") == "1"
    page.fill("#gain-value", "1.25")
    page.click("#gain-apply")
    page.wait_for_selector("#gain-result.ok")
    run_id = page.evaluate("window.rsvDashboard.selected")
    wait_for(lambda: server.api("GET", f"/api/runs/{run_id}/scenario").json()["gains"]["control"]["k3"] == 1.25,
             timeout=10, what="the edit applied")  # fmt: skip

    page.wait_for_selector("#alert-banner:not([hidden])", timeout=20_000)
    assert "rsv1" in page.inner_text("#alert-banner")
    assert page.locator(".vehicle[data-vehicle=rsv1].alert-warn, .vehicle[data-vehicle=rsv1].alert-danger").count() == 1
    assert page.locator("#stream-pill").inner_text() == "stream: live"
    assert page.inner_text("#stat-h").endswith("%") and "H = " in page.get_attribute("#stat-h", "title")
    assert "m" in page.inner_text("#stat-sep")
    assert all(t and t != "—" for t in page.locator(".vehicle .tte").all_inner_texts())
    page.click("#btn-pause")
    page.wait_for_function("document.querySelector('#stream-pill').textContent === 'stream: paused'", timeout=10_000)
    page.screenshot(path=str(output_dir / "run-low-margin.png"), timeout=60_000)
    violations = axe_violations(page)
    assert violations == [], json.dumps(violations, indent=1)
    page.click("#btn-stop")
    assert errors == []
