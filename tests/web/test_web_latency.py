"""Input latency of the dashboard with the 3D view rendering (reported, not asserted: a wall-clock number)."""

from __future__ import annotations

import json
import statistics
from pathlib import Path
from typing import Any

from rsv_web_testing import Server

# Page side: for every `input` event on the gain field, the time from the event to the next animation frame
# (the browser can paint the change then) as a performance measure.
PROBE = """() => {
  window.__lat = [];
  const box = document.querySelector('#gain-value');
  box.addEventListener('input', (ev) => {
    const t0 = ev.timeStamp;
    performance.mark('rsv-input');
    requestAnimationFrame(() => {
      performance.measure('rsv-input-to-frame', 'rsv-input');
      window.__lat.push(performance.now() - t0);
    });
  });
}"""


def _type_and_measure(page: Any, n: int = 25) -> list[float]:
    page.evaluate("window.__lat = []")
    page.click("#gain-value")
    for k in range(n):
        page.keyboard.type(str(k % 10))
        page.wait_for_timeout(40)
    page.wait_for_function(f"window.__lat.length >= {n}", timeout=20_000)
    return page.evaluate("window.__lat")


def _stats(values: list[float]) -> dict[str, float]:
    q = statistics.quantiles(values, n=20)
    return {"n": len(values), "median_ms": round(statistics.median(values), 1), "p95_ms": round(q[-1], 1),
            "max_ms": round(max(values), 1)}  # fmt: skip


def test_input_latency_with_the_3d_view_rendering(server: Server, context: Any, output_dir: Path) -> None:
    """Typing in a control while the 3D view renders (software WebGL here): the page keeps answering; the 3D
    view is unloaded when its tab is hidden. The latencies go to test-output/web/input-latency.json."""
    run = server.start_run(speed=2.0)
    page = context.new_page()
    page.goto(f"{server.url}/#run={run['id']}")
    page.wait_for_function("document.querySelectorAll('.vehicle').length === 6", timeout=20_000)
    page.evaluate(PROBE)
    two_d = _type_and_measure(page)
    page.click("#tab-3d")
    page.frame_locator("#viser").get_by_text(f"run {run['id'][:8]}").first.wait_for(state="attached", timeout=45_000)
    page.wait_for_timeout(1500)  # the scene is up and rendering
    page.fill("#gain-value", "")
    three_d = _type_and_measure(page)
    report = {"2d_map_tab": _stats(two_d), "3d_view_tab_rendering": _stats(three_d)}
    (output_dir / "input-latency.json").write_text(json.dumps(report, indent=2))
    print("input -> next frame latency:", json.dumps(report))
    assert len(three_d) >= 25 and all(v >= 0 for v in three_d)
    measures = page.evaluate("performance.getEntriesByName('rsv-input-to-frame').length")
    assert measures >= 50
    # Hidden, the 3D view does not render: its page is unloaded.
    page.click("#tab-2d")
    assert page.get_attribute("#viser", "src") == "about:blank"
    assert page.is_hidden("#view-3d") and page.is_visible("#run-map")
    server.api("POST", f"/api/runs/{run['id']}/stop")
