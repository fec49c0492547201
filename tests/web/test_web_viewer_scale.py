"""FleetViewer at scale: 200 vehicles of a real live run pushed to a connected tab at 20 Hz within the frame budget."""

from __future__ import annotations

import statistics
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from rsv_web_testing import free_port, wait_for

from rsv_engine.mission.presets import random_fleet
from server.viewer import FleetViewer

FRAME_BUDGET_MS = 50.0  # 20 Hz
N = 200  # the service's default RSV_MAX_VEHICLES


@pytest.mark.timing  # a CPU-time budget per tick: meaningful on a quiet machine only
def test_200_vehicles_update_within_the_20hz_budget(
    browser: Any, output_dir: Path, make_manager: Callable[..., Any]
) -> None:
    """A tick (boats, bars, cells, centroids, links, trails) for N = 200 costs well under 50 ms of CPU."""
    # A real RunManager (SQLite registry, MCAP log) streaming the real engine's frames at the service's 20 Hz.
    manager = make_manager(max_vehicles=N, frame_rate_hz=20.0)
    run = manager.create(random_fleet(N, seed=3, mixture=True), mode="live", speed=1.0)
    assert run.status == "running", run
    wait_for(lambda: manager.latest_frame(run.id), 20, 0.02, what="the run's first frame")
    # The viewer alone, with no API in front of it: a browser sends no custom header on a websocket handshake,
    # so the tab could not carry the proxy's token (the gate is tested through the proxy in test_viewer_proxy).
    viewer = FleetViewer(manager, port=free_port(), require_proxy_token=False)
    viewer.start()
    page = browser.new_page(viewport={"width": 640, "height": 400})
    try:
        page.goto(f"http://127.0.0.1:{viewer.get_port()}/?websocket=ws://127.0.0.1:{viewer.get_port()}/run/{run.id}")
        wait_for(lambda: viewer.server is not None and viewer.server.get_clients(), 60, what="a viser client")
        view = wait_for(lambda: next(iter(viewer._views.values()), None), 60, what="the tab's view")
        wait_for(lambda: view.handles is not None, 60, what="the scene")
        assert view.run_id == run.id
        viewer.tick_times_ms.clear()
        viewer.tick_cpu_ms.clear()
        t_sim0 = manager.get(run.id).sim_time_s
        # The run publishes its frames at 20 Hz; wait for 30 ticks (a loaded machine gets fewer per second).
        wait_for(lambda: len(viewer.tick_cpu_ms) >= 30, 20, 0.05, what="30 viewer ticks")
        cpu, wall = sorted(viewer.tick_cpu_ms), sorted(viewer.tick_times_ms)
        assert len(cpu) >= 10, f"only {len(cpu)} ticks"
        assert manager.get(run.id).status == "running" and manager.get(run.id).sim_time_s > t_sim0
        p50, p95 = statistics.median(cpu), cpu[int(0.95 * (len(cpu) - 1))]
        note = (
            f"N={N}, {len(cpu)} ticks: CPU median {p50:.2f} ms, p95 {p95:.2f} ms; "
            f"wall median {statistics.median(wall):.2f} ms, p95 {wall[int(0.95 * (len(wall) - 1))]:.2f} ms\n"
        )
        (output_dir / "viewer-200-ticks.txt").write_text(note)
        print(note)
        assert p50 < FRAME_BUDGET_MS / 2, note
        assert view.handles.n == N
    finally:
        page.close()
        viewer.stop()  # the fixture then shuts the manager down (the run's log is finished)
