"""FleetViewer at scale: 200 vehicles pushed to a connected tab at 20 Hz within the frame budget."""

from __future__ import annotations

import statistics
import time
from pathlib import Path
from typing import Any

from fakes import FakeManager
from rsv_web_testing import free_port, wait_for

from rsv_engine.presets import random_fleet
from server.viewer import FleetViewer

FRAME_BUDGET_MS = 50.0  # 20 Hz


def test_200_vehicles_update_within_the_20hz_budget(browser: Any, output_dir: Path) -> None:
    """A tick (boats, bars, cells, centroids, links, trails) for N = 200 costs well under 50 ms of CPU."""
    manager = FakeManager()
    run = manager.create(random_fleet(200, seed=3, mixture=True), start=False, cvt_every=10)
    viewer = FleetViewer(manager, port=free_port())
    viewer.start()
    page = browser.new_page(viewport={"width": 640, "height": 400})
    try:
        page.goto(f"http://127.0.0.1:{viewer.get_port()}/?websocket=ws://127.0.0.1:{viewer.get_port()}/run/{run.id}")
        wait_for(lambda: viewer.server is not None and viewer.server.get_clients(), 60, what="a viser client")
        view = wait_for(lambda: next(iter(viewer._views.values()), None), 60, what="the tab's view")
        wait_for(lambda: view.handles is not None, 60, what="the scene")
        viewer.tick_times_ms.clear()
        viewer.tick_cpu_ms.clear()
        t0 = time.monotonic()
        # Frames at 20 Hz, as the service publishes them, until 30 ticks (a loaded machine gets fewer per second).
        while len(viewer.tick_cpu_ms) < 30 and time.monotonic() - t0 < 20.0:
            manager.advance(run.id, 0.05)
            time.sleep(0.05)
        cpu, wall = sorted(viewer.tick_cpu_ms), sorted(viewer.tick_times_ms)
        assert len(cpu) >= 10, f"only {len(cpu)} ticks"
        p50, p95 = statistics.median(cpu), cpu[int(0.95 * (len(cpu) - 1))]
        note = (
            f"N=200, {len(cpu)} ticks: CPU median {p50:.2f} ms, p95 {p95:.2f} ms; "
            f"wall median {statistics.median(wall):.2f} ms, p95 {wall[int(0.95 * (len(wall) - 1))]:.2f} ms\n"
        )
        (output_dir / "viewer-200-ticks.txt").write_text(note)
        print(note)
        assert p50 < FRAME_BUDGET_MS / 2, note
        assert view.handles.n == 200
    finally:
        page.close()
        viewer.stop()
        manager.close()
