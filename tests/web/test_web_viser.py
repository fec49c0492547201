"""The viser view in a real browser: renders, moves, one run per tab, a clicked hotspot pulls a centroid."""

from __future__ import annotations

import io
import json
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image
from rsv_web_testing import Server, wait_for
from websockets.sync.client import connect

CLOSE_NOTIFICATIONS = "document.querySelectorAll('.mantine-Notification-closeButton').forEach(b => b.click())"
LOCAL = ("http://127.0.0.1", "ws://127.0.0.1", "data:", "blob:")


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


@dataclass
class ViserTab:
    """A browser tab on the viser view of one run."""

    run: dict[str, Any]
    page: Any
    external: list[str] = field(default_factory=list)


def _image(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.float64)


def _open_viser(context: Any, server: Server, run_id: str, size: tuple[int, int] = (1100, 720)) -> ViserTab:
    """A tab on the viser view of `run_id` (requests leaving 127.0.0.1 are noted in `external`)."""
    page = context.new_page()
    page.set_viewport_size({"width": size[0], "height": size[1]})
    tab = ViserTab({"id": run_id}, page)
    page.on("request", lambda r: None if r.url.startswith(LOCAL) else tab.external.append(r.url))
    page.goto(server.viewer_url(run_id))
    page.get_by_text(f"run {run_id[:8]}").first.wait_for(state="attached", timeout=45_000)
    page.evaluate(CLOSE_NOTIFICATIONS)
    return tab


@pytest.fixture(scope="module")
def paper_tab(server: Server, browser: Any) -> Iterator[ViserTab]:
    """A live paper run at 2x and one viser tab watching it (shared by this module's tests)."""
    run = server.start_run("paper", speed=2.0)
    context = browser.new_context(viewport={"width": 1100, "height": 720})
    tab = _open_viser(context, server, run["id"])
    tab.run = run
    yield tab
    context.close()
    server.api("POST", f"/api/runs/{run['id']}/stop")


def test_scene_renders_and_changes_as_the_boats_move(paper_tab: ViserTab, output_dir: Path) -> None:
    """The canvas is not blank, has many colours, and differs a second and a half later."""
    page = paper_tab.page
    box = page.locator("canvas").first.bounding_box()
    assert box is not None
    page.wait_for_timeout(1000)
    a = _image(page.screenshot(clip=box))  # a page clip: element screenshots wait ~15 s for stability here
    assert a.std() > 10.0, "the rendered view is blank"
    assert len(np.unique(a.reshape(-1, 3), axis=0)) > 100, "the rendered view has hardly any colours"
    page.wait_for_timeout(1500)
    b = _image(page.screenshot(clip=box))
    assert np.abs(a - b).mean() > 0.05, "the view did not change while the boats moved"
    assert paper_tab.external == [], f"the viser client fetched from outside: {paper_tab.external[:3]}"


def test_panel_starts_minimized_and_shows_h_as_the_page_does(paper_tab: ViserTab) -> None:
    """The control panel starts on its rail (the 3D canvas has nearly the whole tab) and opens on demand; the
    status line stays in view in a small window of its own and gives H as the dashboard does: a percentage of
    its first value, not 3.0e+06."""
    page = paper_tab.page
    width = page.viewport_size["width"]
    canvas = page.locator("canvas").first
    box = canvas.bounding_box()
    assert box is not None and box["width"] > 0.9 * width, (box, width)
    status = page.get_by_text(f"run {paper_tab.run['id'][:8]} · t =").first
    text = status.text_content() or ""
    assert "% of H(0)" in text and "e+" not in text, text  # against the run's own H0, which frames carry
    pct = float(text.split("H = ")[1].split(" %")[0])
    assert 0.0 < pct <= 200.0, text
    page.locator("[aria-label='Expand column']").click()
    wait_for(lambda: (canvas.bounding_box() or box)["width"] < box["width"] - 150, timeout=10, what="panel opened")
    page.locator("[aria-label='Collapse panel area']").click()  # as it was, for the tests after this one
    wait_for(lambda: (canvas.bounding_box() or {"width": 0})["width"] > 0.9 * width, timeout=10, what="panel closed")


def test_a_hotspot_clicked_on_the_water_moves_a_centroid(server: Server, paper_tab: ViserTab, output_dir: Path) -> None:
    """Clicking the water adds a Gaussian (via manager.edit); the nearest cell's centroid moves toward it."""
    page, run_id = paper_tab.page, paper_tab.run["id"]
    box = page.locator("canvas").first.bounding_box()
    assert box is not None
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
    page.wait_for_timeout(800)
    page.screenshot(path=str(output_dir / "viser.png"))


def test_two_tabs_watch_two_runs(server: Server, paper_tab: ViserTab, browser: Any) -> None:
    """A second tab on another run shows that run while the first keeps its own."""
    other = server.start_run("hotspot", speed=0.5)
    context = browser.new_context()
    try:
        second = _open_viser(context, server, other["id"], size=(480, 320))  # small: software WebGL
        # its status line, once the run's first frames reach the tab (a second run starts its partition first)
        second.page.get_by_text(f"run {other['id'][:8]} · t =").first.wait_for(state="attached", timeout=90_000)
        assert second.page.get_by_text(f"run {paper_tab.run['id'][:8]}").count() == 0
        first = paper_tab.page
        first.get_by_text(f"run {paper_tab.run['id'][:8]}").first.wait_for(state="attached", timeout=10_000)
        assert first.get_by_text(f"run {other['id'][:8]}").count() == 0
    finally:
        context.close()
        server.api("POST", f"/api/runs/{other['id']}/stop")


def test_the_dashboard_embeds_the_view_of_the_selected_run(
    server: Server, paper_tab: ViserTab, context: Any, output_dir: Path
) -> None:
    """The dashboard's iframe shows the selected run (screenshot for the README)."""
    run_id = paper_tab.run["id"]
    paper_tab.page.close()  # one software-rendered viser tab at a time is plenty for two CPUs
    page = context.new_page()
    page.goto(f"{server.url}/#run={run_id}")
    page.wait_for_function("document.querySelectorAll('.vehicle').length === 6", timeout=20_000)
    page.click("#tab-3d")  # the 3D view is a tab of the map panel, loaded when shown
    frame = page.frame_locator("#viser")
    frame.get_by_text(f"run {run_id[:8]}").first.wait_for(state="attached", timeout=45_000)
    frame.locator(".mantine-Notification-closeButton").evaluate_all("bs => bs.forEach(b => b.click())")
    page.wait_for_function("window.rsvDashboard.hist && window.rsvDashboard.hist.t.length > 30", timeout=20_000)
    page.wait_for_timeout(1500)  # trails and charts fill in
    page.screenshot(path=str(output_dir / "dashboard.png"), full_page=True)
    box = page.locator("#viser").bounding_box()
    assert box is not None and box["width"] > 300 and box["height"] > 200, box  # the view is shown, not collapsed
    assert page.locator(".vehicle").count() == 6
    png = (output_dir / "dashboard.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000  # a picture with content, not a blank page
