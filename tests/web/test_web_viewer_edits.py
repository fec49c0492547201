"""The viewer's GUI edits (hotspot click, station drag, gains) go through manager.edit; refusals are shown.

Every test drives a real RunManager (tmp data dir, SQLite registry, MCAP log) with a real live run of the
`paper` preset; only the viser browser-client handle (`_Client`: its notification method) is a stand-in.
"""

from __future__ import annotations

from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

from rsv_web_testing import wait_for

from rsv_engine.mission.presets import get_preset
from server.viewer import FleetViewer, SceneFrame, _ClientView

SPEED = 2.0  # x real time: a few engine steps per test, little CPU
RAY = SimpleNamespace(ray_origin=(50.0, -50.0, 100.0), ray_direction=(0.0, 0.7071, -0.7071))


class _Client:
    """The part of a viser ClientHandle the edit path uses."""

    client_id = 0

    def __init__(self) -> None:
        self.notes: list[tuple[str, str]] = []

    def add_notification(self, title: str, body: str, **_: Any) -> None:
        self.notes.append((title, body))


def _run(coro: Any) -> None:
    """Run a coroutine that never awaits (Playwright's sync API keeps an event loop busy in this thread)."""
    try:
        coro.send(None)
    except StopIteration:
        return
    raise AssertionError("the callback awaited something")


def _view(run_id: str) -> _ClientView:
    view = _ClientView(_Client())  # type: ignore[arg-type]
    view.run_id = run_id
    view.gui = {
        "last_edit": SimpleNamespace(content=""),
        "spread": SimpleNamespace(value=8.0),
        "weight": SimpleNamespace(value=3.0),
    }
    return view


def _live_paper(make_manager: Callable[..., Any], **settings: Any) -> tuple[Any, str]:
    """A real manager and a live `paper` run on it that has published its first frame."""
    manager = make_manager(**settings)
    run = manager.create(get_preset("paper"), mode="live", speed=SPEED)
    assert run.status == "running", run
    wait_for(lambda: manager.latest_frame(run.id), 10, 0.02, what="the run's first frame")
    return manager, run.id


def _steps_pass(manager: Any, run_id: str, dt_s: float = 0.5) -> None:
    """Wait until the run has stepped `dt_s` more simulated seconds (a queued edit would be applied by then)."""
    t0 = manager.get(run_id).sim_time_s
    wait_for(lambda: manager.get(run_id).sim_time_s >= t0 + dt_s, 10, 0.02, what=f"{dt_s} s of simulation")


def _n_edits(manager: Any, run_id: str) -> int:
    """Edits the live run has applied (its frame observer counts them)."""
    return manager.detail(run_id).n_edits


def test_click_on_the_water_adds_a_gaussian_where_the_ray_meets_z0(make_manager: Callable[..., Any]) -> None:
    """A ray from (50, -50, 100) towards (50, 50, 0) puts the hotspot at (50, 50), in the run's scenario."""
    manager, rid = _live_paper(make_manager)
    assert manager.scenario(rid).density.components == []
    viewer = FleetViewer(manager)
    view = _view(rid)
    viewer._on_scene_click(view, RAY)
    assert view.client.notes == []
    assert "add_gaussians" in view.gui["last_edit"].content
    (g,) = wait_for(lambda: manager.scenario(rid).density.components, 10, 0.02, what="the hotspot in the run")
    assert abs(g.mean[0] - 50) < 1e-6 and abs(g.mean[1] - 50) < 1e-3
    assert g.sigma == (8.0, 8.0) and g.weight == 3.0
    wait_for(lambda: _n_edits(manager, rid) == 1, 10, 0.02, what="one edit recorded by the run")
    # The frame echoing the edit follows the step that applied it.
    (record,) = wait_for(lambda: manager.latest_frame(rid)["edits"], 10, 0.02, what="the edit in the run's frame")
    assert record["edit"]["add_gaussians"][0]["mean"] == [g.mean[0], g.mean[1]]


def test_station_drag_sends_one_edit_at_the_end_and_a_refusal_names_the_field(
    make_manager: Callable[..., Any],
) -> None:
    """Dragging base1 inside the area is one station edit; outside it, the notification names the field."""
    manager, rid = _live_paper(make_manager)
    start = manager.scenario(rid).stations[0].position
    viewer = FleetViewer(manager)
    view = _view(rid)
    drag = viewer._station_drag_callback(view, "base1")
    target = SimpleNamespace(position=(20.0, 30.0, 0.3))
    for phase in ("start", "update", "update"):
        _run(drag(SimpleNamespace(phase=phase, target=target)))
    assert view.dragging == {"base1"}
    _steps_pass(manager, rid)
    assert manager.scenario(rid).stations[0].position == start and _n_edits(manager, rid) == 0  # nothing sent yet

    _run(drag(SimpleNamespace(phase="end", target=target)))
    assert view.dragging == set()
    wait_for(lambda: manager.scenario(rid).stations[0].position == (20.0, 30.0), 10, 0.02, what="base1 moved")
    station = manager.scenario(rid).stations[0]
    assert station.id == "base1"
    wait_for(lambda: _n_edits(manager, rid) == 1, 10, 0.02, what="one edit recorded by the run")
    # The frame echoing the edit follows the step that applied it.
    (record,) = wait_for(lambda: manager.latest_frame(rid)["edits"], 10, 0.02, what="the edit in the run's frame")
    assert record["edit"]["stations"] == [{"id": "base1", "position": [20.0, 30.0]}]

    target.position = (500.0, 30.0, 0.3)
    _run(drag(SimpleNamespace(phase="end", target=target)))
    title, body = view.client.notes[-1]
    assert title == "Edit refused" and body.startswith("stations.0.position"), body
    _steps_pass(manager, rid)
    assert manager.scenario(rid).stations[0].position == (20.0, 30.0) and _n_edits(manager, rid) == 1


def test_scene_frame_arrays_from_a_stream_frame(make_manager: Callable[..., Any]) -> None:
    """A frame becomes (N, d) arrays: positions, unit battery fractions, bar colours by h_en."""
    manager, rid = _live_paper(make_manager)
    frame = wait_for(
        lambda: (f := manager.latest_frame(rid)) is not None and f.get("cells") and f, 10, 0.02, what="cells"
    )
    sf = SceneFrame.from_frame(frame, seq=1)
    assert sf.xy.shape == (6, 2) and sf.wxyz.shape == (6, 4) and sf.bar_colors.shape == (6, 3)
    assert ((sf.energy_frac >= 0) & (sf.energy_frac <= 1)).all()
    assert sf.edges.shape[1:] == (2, 3) and len(sf.edges) >= 6 * 3
    assert sf.station_xy.shape == (6, 2)


def test_with_an_api_key_the_view_edits_like_the_dashboard(make_manager: Callable[..., Any]) -> None:
    """The /viser/ proxy checks the key before a tab reaches the viewer, so the 3D GUI is not read-only:
    a station drag from a tab of a keyed service reaches the run (tests/server/test_viewer_proxy.py covers the
    door itself)."""
    manager, rid = _live_paper(make_manager, api_key="a-real-secret")
    viewer = FleetViewer(manager)
    view = _view(rid)
    drag_end = SimpleNamespace(phase="end", target=SimpleNamespace(position=(20.0, 30.0, 0.3)))
    _run(viewer._station_drag_callback(view, "base1")(drag_end))
    assert view.client.notes == [] and "stations" in view.gui["last_edit"].content
    wait_for(lambda: _n_edits(manager, rid) == 1, 10, 0.02, what="one edit recorded by the run")
