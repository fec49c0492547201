"""The viewer's GUI edits (hotspot click, station drag, gains) go through manager.edit; refusals are shown."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

from fakes import FakeManager

from rsv_engine.presets import get_preset
from server.viewer import FleetViewer, SceneFrame, _ClientView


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


def test_click_on_the_water_adds_a_gaussian_where_the_ray_meets_z0() -> None:
    """A ray from (50, -50, 100) towards (50, 50, 0) puts the hotspot at (50, 50)."""
    manager = FakeManager()
    run = manager.create(get_preset("paper"), start=False)
    viewer = FleetViewer(manager)
    view = _view(run.id)
    viewer._on_scene_click(view, SimpleNamespace(ray_origin=(50.0, -50.0, 100.0), ray_direction=(0.0, 0.7071, -0.7071)))
    ((rid, edit),) = manager.edit_calls
    assert rid == run.id
    (g,) = edit.add_gaussians
    assert abs(g.mean[0] - 50) < 1e-6 and abs(g.mean[1] - 50) < 1e-3
    assert g.sigma == (8.0, 8.0) and g.weight == 3.0
    assert "add_gaussians" in view.gui["last_edit"].content


def test_station_drag_sends_one_edit_at_the_end_and_a_refusal_names_the_field() -> None:
    """Dragging base1 inside the area is one station edit; outside it, the notification names the field."""
    manager = FakeManager()
    run = manager.create(get_preset("paper"), start=False)
    viewer = FleetViewer(manager)
    view = _view(run.id)
    drag = viewer._station_drag_callback(view, "base1")
    target = SimpleNamespace(position=(20.0, 30.0, 0.3))
    for phase in ("start", "update", "update", "end"):
        _run(drag(SimpleNamespace(phase=phase, target=target)))
    ((_, edit),) = manager.edit_calls
    assert edit.stations[0].id == "base1" and edit.stations[0].position == (20.0, 30.0)
    assert view.dragging == set()

    target.position = (500.0, 30.0, 0.3)
    _run(drag(SimpleNamespace(phase="end", target=target)))
    title, body = view.client.notes[-1]
    assert title == "Edit refused" and body.startswith("stations.0.position")


def test_scene_frame_arrays_from_a_stream_frame() -> None:
    """A frame becomes (N, d) arrays: positions, unit battery fractions, bar colours by h_en."""
    manager = FakeManager()
    run = manager.create(get_preset("paper"), start=False)
    frame = manager.advance(run.id)
    sf = SceneFrame.from_frame(frame, seq=1)
    assert sf.xy.shape == (6, 2) and sf.wxyz.shape == (6, 4) and sf.bar_colors.shape == (6, 3)
    assert ((sf.energy_frac >= 0) & (sf.energy_frac <= 1)).all()
    assert sf.edges.shape[1:] == (2, 3) and len(sf.edges) >= 6 * 3
    assert sf.station_xy.shape == (6, 2)


def test_the_view_is_read_only_when_the_service_needs_an_api_key() -> None:
    """viser has no authentication: with RSV_API_KEY set, GUI edits are refused and nothing reaches the manager."""
    manager = FakeManager()
    manager.settings = SimpleNamespace(api_key="secret")  # type: ignore[attr-defined]
    run = manager.create(get_preset("paper"), start=False)
    viewer = FleetViewer(manager)
    view = _view(run.id)
    viewer._on_scene_click(view, SimpleNamespace(ray_origin=(50.0, -50.0, 100.0), ray_direction=(0.0, 0.7071, -0.7071)))
    assert manager.edit_calls == []
    assert view.client.notes[-1][0] == "Read-only view"
