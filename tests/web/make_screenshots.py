"""Make the README screenshots (docs/img/dashboard.png, docs/img/viser.png) from a real server and chromium.

Usage: `.venv/bin/python tests/web/make_screenshots.py` (about a minute; not part of the test suite).
A paper run is played fast until a vehicle heads home, a hotspot is added, then both views are captured.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/, for rsv_testing

from rsv_web_testing import CHROMIUM_ARGS, REPO, Server, wait_for  # noqa: E402

IMG = REPO / "docs" / "img"
CLOSE_NOTIFICATIONS = "document.querySelectorAll('.mantine-Notification-closeButton').forEach(b => b.click())"


def main() -> int:
    """Start a server, play a paper run to its first return, capture the dashboard and the viser view."""
    from playwright.sync_api import sync_playwright

    IMG.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        srv = Server(Path(tmp) / "data").start()
        try:
            run = srv.start_run("paper", speed=0.0)  # as fast as possible until something happens
            rid = run["id"]

            def heading_home() -> bool:
                m = srv.api("GET", f"/api/runs/{rid}").json().get("metrics", {})
                return (m.get("n_return") or 0) + (m.get("n_charge") or 0) > 0

            wait_for(heading_home, timeout=240, period=0.5, what="a vehicle heading home")
            patch = {
                "speed": 3.0,
                "add_gaussians": [{"mean": [70.0, 65.0], "sigma": [12.0, 12.0], "weight": 4.0}],
            }
            r = srv.api("PATCH", f"/api/runs/{rid}/params", json=patch)
            assert r.status_code == 200, r.text
            exe = shutil.which("chromium")
            assert exe, "chromium is not installed"
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=exe, headless=True, args=CHROMIUM_ARGS)
                page = browser.new_page(viewport={"width": 1280, "height": 800})
                page.goto(srv.viewer_url(rid))
                page.get_by_text(f"run {rid[:8]}").first.wait_for(state="attached", timeout=60_000)
                time.sleep(6)  # trails grow
                page.evaluate(CLOSE_NOTIFICATIONS)
                page.wait_for_timeout(500)
                page.screenshot(path=str(IMG / "viser.png"))
                page.close()

                page = browser.new_page(viewport={"width": 1440, "height": 1000})
                page.goto(f"{srv.url}/#run={rid}")
                page.wait_for_function("document.querySelectorAll('.vehicle').length === 6", timeout=30_000)
                frame = page.frame_locator("#viser")
                frame.get_by_text(f"run {rid[:8]}").first.wait_for(state="attached", timeout=60_000)
                page.wait_for_function(
                    "window.rsvDashboard.hist && window.rsvDashboard.hist.t.length > 150", timeout=60_000
                )
                frame.locator(".mantine-Notification-closeButton").evaluate_all("bs => bs.forEach(b => b.click())")
                page.wait_for_timeout(1000)
                page.screenshot(path=str(IMG / "dashboard.png"), full_page=True)
                browser.close()
        finally:
            srv.stop()
    print(f"wrote {IMG / 'dashboard.png'} and {IMG / 'viser.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
