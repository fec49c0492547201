"""The dashboard in a real browser: a live paper run, its cards and charts, edits, errors and the log."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from rsv_web_testing import Server, wait_for

from rsv_engine.mission.presets import get_preset


def _card_values(page: Any) -> dict[str, str]:
    """Vehicle id -> the E text of its card."""
    return page.evaluate(
        "() => Object.fromEntries([...document.querySelectorAll('.vehicle')]"
        ".map(c => [c.dataset.vehicle, c.querySelector('.e').textContent]))"
    )


def test_live_paper_run_cards_edits_errors_and_log(server: Server, context: Any, output_dir: Path) -> None:
    """Open /, start a live paper run, watch six cards change, edit a gain, see 422 fields, get the log."""
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(server.url + "/?viewer=off")  # the 3D view has its own test; software WebGL is slow here
    page.wait_for_selector("#preset option[value=paper]", state="attached")

    # Start a live paper run from the form.
    page.select_option("#preset", "paper")
    page.select_option("#mode", "live")
    page.fill("#speed", "4")
    page.click("#start-run")
    page.wait_for_selector("#run-view:not([hidden])")
    page.wait_for_function("document.querySelectorAll('.vehicle').length === 6", timeout=20_000)
    assert page.locator("#stream-pill").inner_text() == "stream: live"
    run_id = page.evaluate("window.rsvDashboard.selected")

    # Battery values change over time; the lowest is highlighted; every card has a mode badge.
    first = _card_values(page)
    wait_for(lambda: _card_values(page) != first, timeout=15, what="battery values changing")
    assert page.locator(".vehicle.lowest").count() == 1
    badges = [b.lower() for b in page.locator(".vehicle .mode").all_text_contents()]
    assert len(badges) == 6 and set(badges) <= {"covering", "returning", "charging", "leaving"}
    # Time to the forced return (h_en reaching the trigger), or what the boat does instead.
    assert all(re.search(r"\d|returning now|charging", t) for t in page.locator(".vehicle .tte").all_inner_texts())
    page.wait_for_function("window.rsvDashboard.hist && window.rsvDashboard.hist.t.length > 10")
    assert page.locator("#chart-battery canvas").count() == 1 and page.locator("#chart-cost canvas").count() == 1

    # A gain edit is accepted, then echoed by the stream as an applied edit.
    page.select_option("#gain-name", "guidance.k_q_m_per_s")
    # Each gain with its description, unit, range and default, from the scenario's JSON schema.
    page.wait_for_function("document.querySelector('#gain-hint').textContent.includes('position guidance')")
    schema = server.api("GET", "/api/scenarios/schema").json()["$defs"]["GuidanceGains"]["properties"]["k_q_m_per_s"]
    hint = page.inner_text("#gain-hint")
    assert schema["description"] in hint and "in m/s" in hint and "default 1" in hint, hint
    assert page.inner_text("#gain-unit") == "m/s"
    assert page.locator("#gain-name option[value='guidance.k_q_m_per_s']").inner_text() == "guidance.k_q_m_per_s (m/s)"
    page.select_option("#gain-name", "observer.k1")
    assert "no single unit" in page.inner_text("#gain-hint")
    page.select_option("#gain-name", "guidance.k_q_m_per_s")
    page.fill("#gain-value", "1.5")
    page.click("#gain-apply")
    page.wait_for_selector("#gain-result.ok")
    assert "Accepted" in page.inner_text("#gain-result")
    page.wait_for_function(
        "[...document.querySelectorAll('#edits code')].some(c => c.textContent.includes('k_q_m_per_s'))",
        timeout=10_000,
    )
    # A refused one names the field.
    page.fill("#gain-value", "-2")
    page.click("#gain-apply")
    page.wait_for_selector("#gain-result.err")
    assert "gains.guidance.k_q_m_per_s" in page.inner_text("#gain-result")

    # Download the log (MCAP magic at the start).
    with page.expect_download() as info:
        page.click("#btn-log")
    target = output_dir / f"{run_id}.mcap"
    info.value.save_as(target)
    assert target.read_bytes()[:5] == b"\x89MCAP"

    # Upload an invalid scenario: the 422 names the field.
    bad = get_preset("paper").model_dump(mode="json")
    bad["vehicles"][0]["energy_mv"] = 9999.0
    bad_file = output_dir / "invalid-scenario.json"
    bad_file.write_text(json.dumps(bad))
    page.click(".seg[data-source=scenario]")
    page.set_input_files("#scenario-file", str(bad_file))
    page.wait_for_function("document.querySelector('#scenario-json').value.length > 100")
    page.click("#start-run")
    page.wait_for_selector("#new-run-error:not([hidden])")
    text = page.inner_text("#new-run-error")
    assert "scenario.vehicles.0.energy_mv" in text, text
    page.locator("#new-run").screenshot(path=str(output_dir / "dashboard-invalid-scenario.png"))

    # Malformed JSON is caught before the request.
    page.fill("#scenario-json", "{not json")
    page.click("#start-run")
    page.wait_for_function("document.querySelector('#new-run-error').innerText.includes('not valid JSON')")

    # Pause and resume through the header buttons.
    page.click("#btn-pause")
    page.wait_for_selector("#run-status.st-paused")
    page.click("#btn-resume")
    page.wait_for_selector("#run-status.st-running")
    assert errors == []


def test_api_key_field_then_disconnected_state_and_reconnect(context: Any, output_dir: Path, tmp_path: Path) -> None:
    """With RSV_API_KEY the page asks for the key; when the server dies it says so, and it reconnects."""
    key = "web-test-7c1f2a9e"
    srv = Server(tmp_path / "data", api_key=key).start()
    try:
        run = srv.start_run(speed=2.0)
        page = context.new_page()
        page.goto(srv.url + "/?viewer=off")
        page.wait_for_selector("#apikey-box.needs")
        assert page.locator(".run-item").count() == 0
        page.fill("#apikey", key)
        page.click("#apikey-save")
        page.wait_for_selector(f".run-item[data-run='{run['id']}']")
        page.click(".run-item")
        page.wait_for_function("document.querySelectorAll('.vehicle').length === 6", timeout=20_000)
        assert page.locator("#stream-pill").inner_text() == "stream: live"

        srv.kill()
        page.wait_for_selector("#banner:not([hidden])", timeout=15_000)
        assert "reconnecting" in page.inner_text("#banner")
        page.screenshot(path=str(output_dir / "dashboard-disconnected.png"))
        srv.start()
        page.wait_for_selector("#banner", state="hidden", timeout=20_000)
        assert page.locator("#server-pill").inner_text() == "API online"
    finally:
        srv.stop()
