"""FleetViewer at scale: 200 vehicles pushed to a connected tab at 20 Hz within the frame budget."""

from __future__ import annotations

import statistics
import time
from pathlib import Path
from typing import Any

from conftest import free_port, wait_for
from fakes import FakeManager

from rsv_engine.presets import random_fleet
from server.viewer import FleetViewer

FRAME_BUDGET_MS = 50.0  # 20 Hz


def test_200_vehicles_update_within_the_20hz_budget(browser: Any, output_dir: Path) -> None:
    """The viewer's tick (boats, bars, cells, centroids, links, trails) stays well inside 50 ms for N = 200."""
    manager = FakeManager()
    run = manager.create(random_fleet(200, seed=3, mixture=True), start=False, cvt_every=10)
    viewer = FleetViewer(manager, port=free_port())
    viewer.start()
    page = browser.new_page(viewport={"width": 800, "height": 520})
    try:
        page.goto(f"http://127.0.0.1:{viewer.get_port()}/?websocket=ws://127.0.0.1:{viewer.get_port()}/run/{run.id}")
        wait_for(lambda: viewer.server is not None and viewer.server.get_clients(), 30, what="a viser client")
        view = wait_for(lambda: next(iter(viewer._views.values()), None), 30, what="the tab's view")
        wait_for(lambda: view.handles is not None, 30, what="the scene")
        viewer.tick_times_ms.clear()
        t0 = time.monotonic()
        while time.monotonic() - t0 < 3.0:  # frames at 20 Hz, as the service publishes them
            manager.advance(run.id, 0.05)
            time.sleep(0.05)
        ticks = sorted(viewer.tick_times_ms)
        assert len(ticks) >= 20, f"only {len(ticks)} ticks in 3 s"
        p50, p95 = statistics.median(ticks), ticks[int(0.95 * (len(ticks) - 1))]
        (output_dir / "viewer-200-ticks.txt").write_text(
            f"N=200, {len(ticks)} ticks: median {p50:.2f} ms, p95 {p95:.2f} ms, max {ticks[-1]:.2f} ms\n"
        )
        print(f"viewer tick, 200 vehicles: median {p50:.2f} ms, p95 {p95:.2f} ms")
        assert p50 < FRAME_BUDGET_MS / 2, f"median tick {p50:.1f} ms"
        assert view.handles.n == 200
        page.wait_for_timeout(500)
        page.screenshot(path=str(output_dir / "viser-200.png"))
    finally:
        page.close()
        viewer.stop()
        manager.close()
