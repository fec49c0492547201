"""The sweeps page in headless Chromium against a real server: a 422 naming the axis, a sweep run to the end,
its table and plots, a row opened as a run in mission control."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rsv_web_testing import Server


def test_sweep_page_runs_a_sweep_shows_table_and_plots_and_opens_a_row(
    server: Server, context: Any, output_dir: Path
) -> None:
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(server.url + "/sweeps.html")
    page.wait_for_selector("#base option[value='preset:paper']", state="attached")
    page.select_option("#base", "preset:paper")
    page.fill("#duration", "3")
    rows = page.locator(".axis-row")
    rows.nth(1).locator(".ax-values").fill("0.5, -1")  # alpha must be > 0
    page.click("#start")
    page.wait_for_function("document.querySelector('#form-errors').textContent.includes('axes.1')")
    assert "alpha_per_s = -1" in page.text_content("#form-errors")
    rows.nth(1).locator(".ax-del").click()
    rows.nth(0).locator(".ax-values").fill("2, 3")
    page.fill("#name", "two-fleets")
    page.click("#start")
    page.wait_for_selector("#d-status.pill-ok", timeout=90_000)
    assert page.text_content("#d-counts").startswith("2/2 runs")
    body = page.locator("#d-table tbody tr")
    assert body.count() == 2
    assert body.nth(0).locator("td").nth(1).text_content() == "ok"
    page.wait_for_selector("#d-plots img", timeout=30_000)
    assert page.locator("#d-plots figure").count() >= 2  # metrics vs fleet size, Pareto front
    page.screenshot(path=str(output_dir / "sweeps.png"), full_page=True)
    body.nth(1).locator("button").click()
    page.wait_for_url("**/index.html#run=*", timeout=30_000)
    assert "#run=" in page.url
    assert not errors, errors
