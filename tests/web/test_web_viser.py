"""The viser view in a real browser: renders, moves, one run per tab, a clicked hotspot pulls a centroid."""

from __future__ import annotations

import io
import json
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import Server, wait_for
from PIL import Image
from websockets.sync.client import connect

CLOSE_NOTIFICATIONS = "document.querySelectorAll('.mantine-Notification-closeButton').forEach(b => b.click())"


class FrameTap:
    """The newest stream frame of a run, read on a background thread from WS /api/runs/{id}/stream."""

    def __init__(self, server: Server, run_id: str) -> None:
        self.frame: dict[str, Any] | None = None
        self.count = 0
        self._ws = connect(f"ws://127.0.0.1:{server.port}/api/runs/{run_id}/stream")
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        try:
            for text in self._ws:
                data = json.loads(text)
                if data.get("type") == "frame":
                    self.frame = data
                    self.count += 1
        except Exception:  # closed at the end of the test
            pass

    def next(self, timeout: float = 10.0) -> dict[str, Any]:
        """A frame newer than the current one."""
        n = self.count
        wait_for(lambda: self.count > n, timeout, what="a new frame")
        assert self.frame is not None
        return self.frame

    def close(self) -> None:
        self._ws.close()


def _image(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.float64)


def _open_viser(
    context: Any, server: Server, run_id: str, external: list[str], size: tuple[int, int] = (1100, 720)
) -> Any:
    """A tab on the viser view of `run_id` (requests leaving 127.0.0.1 are noted in `external`)."""
    page = context.new_page()
    page.set_viewport_size({"width": size[0], "height": size[1]})

    def note(request: Any) -> None:
        if not request.url.startswith(("http://127.0.0.1", "ws://127.0.0.1", "data:", "blob:")):
            external.append(request.url)

    page.on("request", note)
    page.goto(f"{server.viser_url}/?websocket=ws://127.0.0.1:{server.viser_port}/run/{run_id}")
    page.get_by_text(f"run {run_id[:8]}").first.wait_for(timeout=45_000)
    page.evaluate(CLOSE_NOTIFICATIONS)
    return page


@pytest.fixture
def paper_run(server: Server) -> Any:
    """A live paper run at 2x (stopped afterwards)."""
    run = server.start_run("paper", speed=2.0)
    yield run
    server.api("POST", f"/api/runs/{run['id']}/stop")


def test_scene_renders_moves_and_a_clicked_hotspot_moves_a_centroid(
    server: Server, paper_run: dict[str, Any], context: Any, output_dir: Path
) -> None:
    """A non-blank canvas that changes as the boats move; a click on the water adds a hotspot near a centroid."""
    run_id = paper_run["id"]
    external: list[str] = []
    page = _open_viser(context, server, run_id, external)
    canvas = page.locator("canvas").first
    box = canvas.bounding_box()
    assert box is not None
    page.wait_for_timeout(1500)
    a = _image(page.screenshot(clip=box))  # a page clip: element screenshots wait ~15 s for stability here
    assert a.std() > 10.0, "the rendered view is blank"
    assert len(np.unique(a.reshape(-1, 3), axis=0)) > 100, "the rendered view has hardly any colours"
    page.wait_for_timeout(1500)
    b = _image(page.screenshot(clip=box))
    assert np.abs(a - b).mean() > 0.05, "the view did not change while the boats moved"
    page.screenshot(path=str(output_dir / "viser.png"))

    # Click the water in the middle of the canvas: the viewer adds a Gaussian there via manager.edit.
    tap = FrameTap(server, run_id)
    try:
        before = tap.next()
        assert not before["density"]["components"]
        page.mouse.click(box["x"] + 0.4 * box["width"], box["y"] + 0.55 * box["height"])
        edited = wait_for(
            lambda: tap.frame if tap.frame and tap.frame["density"]["components"] else None,
            timeout=10,
            what="the hotspot in the stream",
        )
        mean = np.asarray(edited["density"]["components"][0]["mean"])
        c0 = {c["id"]: np.asarray(c["p"]) for c in before["centroids"]}
        nearest = min(c0, key=lambda k: float(np.linalg.norm(c0[k] - mean)))
        time.sleep(1.5)  # a few CVT updates
        after = tap.next()
        c1 = {c["id"]: np.asarray(c["p"]) for c in after["centroids"]}
        moved = max(float(np.linalg.norm(c1[k] - c0[k])) for k in c0)
        closer = float(np.linalg.norm(c0[nearest] - mean) - np.linalg.norm(c1[nearest] - mean))
        assert moved > 1.0, f"no centroid moved (max {moved:.2f} m)"
        assert closer > 1.0, f"the nearest centroid did not move toward the hotspot ({closer:.2f} m)"
        assert after["n_edits"] >= 1 and "add_gaussians" in json.dumps(after["edits"][-1])
    finally:
        tap.close()
    page.wait_for_timeout(600)
    page.screenshot(path=str(output_dir / "viser-hotspot.png"))
    assert external == [], f"the viser client fetched from outside: {external[:3]}"


def test_two_tabs_watch_two_runs_and_the_dashboard_embeds_the_view(
    server: Server, paper_run: dict[str, Any], context: Any, output_dir: Path
) -> None:
    """Each tab shows the run it asked for; the dashboard's iframe shows the selected run."""
    other = server.start_run("hotspot", speed=2.0)
    try:
        external: list[str] = []
        p1 = _open_viser(context, server, paper_run["id"], external, size=(720, 480))
        p2 = _open_viser(context, server, other["id"], external, size=(720, 480))
        assert p1.get_by_text(f"run {paper_run['id'][:8]}").count() >= 1
        assert p1.get_by_text(f"run {other['id'][:8]}").count() == 0
        assert p2.get_by_text(f"run {other['id'][:8]}").count() >= 1
        p1.close()
        p2.close()

        page = context.new_page()
        page.set_viewport_size({"width": 1440, "height": 1000})
        page.goto(f"{server.url}/#run={other['id']}")
        page.wait_for_function("document.querySelectorAll('.vehicle').length === 6", timeout=20_000)
        frame = page.frame_locator("#viser")
        frame.get_by_text(f"run {other['id'][:8]}").first.wait_for(timeout=45_000)
        frame.locator(".mantine-Notification-closeButton").evaluate_all("bs => bs.forEach(b => b.click())")
        page.wait_for_timeout(2500)  # charts and trails fill in
        page.screenshot(path=str(output_dir / "dashboard.png"), full_page=True)
    finally:
        server.api("POST", f"/api/runs/{other['id']}/stop")
