"""Make the README screenshots (docs/img/{dashboard,viser,plan,review,map-edits,phone}.png) from a real server
and chromium.

Usage: `.venv/bin/python tests/web/make_screenshots.py [--only plan,review]` (a few minutes; not part of the
test suite). A paper run is played fast until a vehicle heads home, a hotspot is added, then the dashboard and
the 3D view are captured; the harbour preset is opened in the plan editor, and a batch run of it is reviewed
half-way through.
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


def plan_and_review(srv: Server, browser: object) -> None:
    """docs/img/plan.png (the harbour preset in the plan editor) and docs/img/review.png (a batch run of it)."""
    page = browser.new_page(viewport={"width": 1440, "height": 1000})  # type: ignore[attr-defined]
    page.goto(f"{srv.url}/?viewer=off#plan")
    page.wait_for_function("window.rsvPlan.sc && document.querySelectorAll('#plan-form input').length")
    page.select_option("#plan-new", "harbour")
    page.wait_for_function("window.rsvPlan.sc.name === 'harbour' || window.rsvPlan.islands.length > 0")
    page.click("#plan-save")
    page.wait_for_function("window.rsvPlan.id !== null")
    page.wait_for_timeout(1200)
    page.screenshot(path=str(IMG / "plan.png"))
    plan_id = page.evaluate("window.rsvPlan.id")
    r = srv.api("POST", "/api/runs", json={"plan": plan_id, "mode": "batch", "duration_s": 120.0})
    assert r.status_code == 201, r.text
    rid = r.json()["id"]
    wait_for(lambda: srv.api("GET", f"/api/runs/{rid}").json()["status"] == "finished", timeout=600, period=1.0,
             what="the batch run")  # fmt: skip
    page.goto(f"{srv.url}/?viewer=off#run={rid}")
    page.wait_for_function("window.rsvDashboard.rv.loaded && window.rsvDashboard.shown", timeout=60_000)
    page.locator("#rv-slider").fill("80")
    page.wait_for_function("window.rsvDashboard.shown && Math.abs(window.rsvDashboard.shown.t_s - 80) < 0.2")
    page.wait_for_timeout(800)
    page.screenshot(path=str(IMG / "review.png"), full_page=True)
    page.close()


def map_edits(srv: Server, browser: object, rid: str) -> None:
    """docs/img/map-edits.png (a live run's 2D map, a hotspot's pop-up open) and docs/img/phone.png (the plan
    page at 390x844)."""
    page = browser.new_page(viewport={"width": 1440, "height": 900})  # type: ignore[attr-defined]
    page.goto(f"{srv.url}/?viewer=off#run={rid}")
    page.wait_for_selector("#map-edit .add-hot:enabled", timeout=60_000)
    page.wait_for_selector("#run-map .pm-hot.live-edit", timeout=20_000)
    page.wait_for_timeout(1500)
    page.locator("#run-map details.map-legend summary").click()  # folded: the pop-up opens where it was
    page.wait_for_timeout(300)
    page.locator("#run-map .pm-hot.live-edit").first.click()
    page.wait_for_timeout(500)
    page.locator("#run-map").scroll_into_view_if_needed()
    page.screenshot(path=str(IMG / "map-edits.png"))
    page.close()
    ctx = browser.new_context(viewport={"width": 390, "height": 844}, has_touch=True, is_mobile=True,  # type: ignore[attr-defined]
                              device_scale_factor=2)
    page = ctx.new_page()
    page.goto(f"{srv.url}/?viewer=off#plan")
    page.wait_for_function("window.rsvPlan.sc && window.rsvPlan.boats.length > 0", timeout=30_000)
    page.wait_for_timeout(1200)
    page.screenshot(path=str(IMG / "phone.png"))
    ctx.close()


def main() -> int:
    """Start a server, play a paper run to its first return, capture the dashboard and the viser view."""
    from playwright.sync_api import sync_playwright

    only = set(sys.argv[sys.argv.index("--only") + 1].split(",")) if "--only" in sys.argv else None
    IMG.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        srv = Server(Path(tmp) / "data").start()
        try:
            if only is not None:
                exe = shutil.which("chromium")
                assert exe, "chromium is not installed"
                with sync_playwright() as p:
                    browser = p.chromium.launch(executable_path=exe, headless=True, args=CHROMIUM_ARGS)
                    if only & {"plan", "review"}:
                        plan_and_review(srv, browser)
                    browser.close()
                print(f"wrote {', '.join(sorted(only))}")
                return 0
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
                page.click("#tab-3d")
                frame = page.frame_locator("#viser")
                frame.get_by_text(f"run {rid[:8]}").first.wait_for(state="attached", timeout=60_000)
                page.wait_for_function(
                    "window.rsvDashboard.hist && window.rsvDashboard.hist.t.length > 150", timeout=60_000
                )
                frame.locator(".mantine-Notification-closeButton").evaluate_all("bs => bs.forEach(b => b.click())")
                page.wait_for_timeout(1000)
                page.screenshot(path=str(IMG / "dashboard.png"), full_page=True)
                page.close()
                map_edits(srv, browser, rid)
                plan_and_review(srv, browser)
                browser.close()
        finally:
            srv.stop()
    print(f"wrote {IMG / 'dashboard.png'} and {IMG / 'viser.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
