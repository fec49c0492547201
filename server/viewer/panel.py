"""The tab's control panel (viser GUI): run selector, playback, gains, density hotspots, view options; every
change is sent as an edit through the run manager (the same validated, logged path as PATCH /params)."""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Any

import numpy as np
import viser
from shapely.geometry import Point, Polygon

from rsv_engine.mission.edits import EditError, GainsPatch, ParamEdit, StationEdit
from rsv_engine.mission.scenario import GaussianSpec
from server.viewer.state import (
    DEFAULT_TRAIL_S,
    TRAIL_HZ,
    TRAIL_MAX_SAMPLES,
    _ClientView,
    _error_text,
    _field,
    _short,
    _ViewerBase,
)

GAIN_SLIDERS: tuple[tuple[str, str, float, float, float], ...] = (
    # (group, name, min, max, step)
    ("guidance", "k_q_m_per_s", 0.1, 5.0, 0.1),
    ("guidance", "delta_q_m", 0.1, 10.0, 0.1),
    ("guidance", "k_r_rad_per_s", 0.05, 3.0, 0.05),
    ("barrier", "alpha_per_s", 0.05, 5.0, 0.05),
    ("barrier", "trigger_mv", 0.0, 100.0, 1.0),
)


class _Panel(_ViewerBase):
    """The GUI part of `FleetViewer`."""

    def _sync_controls(self, view: _ClientView, run_id: str, scenario: dict[str, Any] | None) -> None:
        """Show the run's current speed and gains in the tab's sliders (without sending anything)."""
        g = view.gui
        with contextlib.suppress(Exception):
            speed = float(_field(self.manager.get(run_id), "speed"))
            view.speed_known = speed
            g["speed"].value = min(max(speed, 0.0), 20.0)
        gains = (scenario or {}).get("gains") or {}
        for group, name, lo, hi, _step in GAIN_SLIDERS:
            value = (gains.get(group) or {}).get(name)
            if value is None:
                continue
            view.gains_known[f"{group}.{name}"] = float(value)
            g[f"{group}.{name}"].value = min(max(float(value), lo), hi)

    def _build_gui(self, view: _ClientView) -> None:
        gui = view.client.gui
        g = view.gui
        # The status line in a small window of its own: it stays in view while the control panel is on its rail.
        status = gui.add_panel(order=0)
        with status.add_tab("Status", viser.Icon.INFO_CIRCLE):
            g["status"] = gui.add_markdown("_waiting for a run_")
        status.float(x=12, y=12, width=380)
        g["status_panel"] = status
        with gui.add_folder("Run", order=0):
            g["run"] = gui.add_dropdown("Run", ["(no runs)"], initial_value="(no runs)", hint="Run shown in this tab")
            g["play"] = gui.add_button_group("Playback", ["Pause", "Resume"])
            g["speed"] = gui.add_slider("Speed (x real time)", 0.0, 20.0, 0.5, 1.0, hint="0 = as fast as possible")
        with gui.add_folder("Gains", order=1, expand_by_default=False):
            for group, name, lo, hi, step in GAIN_SLIDERS:
                key = f"{group}.{name}"
                g[key] = gui.add_slider(name, lo, hi, step, lo, hint=f"gains.{key}")
            g["gains_apply"] = gui.add_button("Apply gains", icon=viser.Icon.CHECK)
        with gui.add_folder("Density", order=2):
            g["click_adds"] = gui.add_checkbox("Click water adds hotspot", True)
            g["weight"] = gui.add_slider("Hotspot weight", 0.1, 20.0, 0.1, 4.0)
            g["spread"] = gui.add_slider("Hotspot spread (m)", 1.0, 100.0, 0.5, 10.0)
            g["hotspot"] = gui.add_dropdown("Hotspot", ["(none)"], initial_value="(none)")
            g["hot_apply"] = gui.add_button("Set weight/spread of selected")
            g["hot_remove"] = gui.add_button("Remove selected", color="red", icon=viser.Icon.TRASH)
        with gui.add_folder("View", order=3, expand_by_default=False):
            g["trail"] = gui.add_slider("Trail (s)", 0.0, TRAIL_MAX_SAMPLES / TRAIL_HZ, 1.0, DEFAULT_TRAIL_S)
            g["labels"] = gui.add_checkbox("Labels", True)
            g["drag"] = gui.add_checkbox("Drag stations", True)
            g["reset_cam"] = gui.add_button("Reset camera", icon=viser.Icon.HOME)
        g["last_edit"] = gui.add_markdown("", order=4)

        @g["run"].on_update
        def _(_: Any) -> None:
            rid = view.run_labels.get(g["run"].value)
            if rid is not None and rid != view.run_id:
                self._attach(view, rid)

        @g["play"].on_click
        def _(event: Any) -> None:
            rid = view.run_id
            if rid is None:
                return
            try:
                (self.manager.pause if event.target.value == "Pause" else self.manager.resume)(rid)
            except Exception as exc:
                self._notify_error(view, "Playback", _error_text(exc))

        @g["speed"].on_update
        def _(_: Any) -> None:
            speed = float(g["speed"].value)
            if view.speed_known is None or abs(speed - view.speed_known) > 1e-9:  # not our own sync
                view.speed_known = speed
                self._submit(view, ParamEdit(speed=speed))

        @g["gains_apply"].on_click
        def _(_: Any) -> None:
            patch: dict[str, dict[str, float]] = {}
            changed: dict[str, float] = {}
            for group, name, *_rest in GAIN_SLIDERS:
                key = f"{group}.{name}"
                value = float(g[key].value)
                if key not in view.gains_known or abs(value - view.gains_known[key]) > 1e-12:
                    patch.setdefault(group, {})[name] = value
                    changed[key] = value
            if not patch:
                self._notify_error(view, "Gains", "no gain changed")
                return
            if self._submit(view, ParamEdit(gains=GainsPatch.model_validate(patch))):
                view.gains_known.update(changed)

        @g["click_adds"].on_update
        def _(_: Any) -> None:
            view.click_adds = bool(g["click_adds"].value)

        @g["hot_apply"].on_click
        def _(_: Any) -> None:
            k = self._selected_hotspot(view)
            if k is None:
                return
            old = view.components[k]
            s = float(g["spread"].value)
            new = GaussianSpec(mean=old.mean, sigma=(s, s), weight=float(g["weight"].value))
            self._submit(view, ParamEdit(remove_gaussians=[k], add_gaussians=[new]))

        @g["hot_remove"].on_click
        def _(_: Any) -> None:
            k = self._selected_hotspot(view)
            if k is not None:
                self._submit(view, ParamEdit(remove_gaussians=[k]))

        @g["trail"].on_update
        def _(_: Any) -> None:
            view.trail_s = float(g["trail"].value)
            view.last_trail = 0.0

        @g["labels"].on_update
        def _(_: Any) -> None:
            view.labels_on = bool(g["labels"].value)
            view.last_label = 0.0

        @g["drag"].on_update
        def _(_: Any) -> None:
            view.drag_stations = bool(g["drag"].value)
            with view.lock:
                if view.handles is not None:
                    for c in view.handles.controls.values():
                        c.visible = view.drag_stations

        @g["reset_cam"].on_click
        def _(_: Any) -> None:
            view.camera_set_for = None

        @view.client.scene.on_click()
        def _(event: Any) -> None:
            self._on_scene_click(view, event)

    def _set_run_options(self, view: _ClientView, runs: list[tuple[str, str]], selected: str | None) -> None:
        labels = {label: rid for rid, label in runs}
        if labels == view.run_labels:
            return
        view.run_labels = labels
        dd = view.gui["run"]
        options = list(labels) or ["(no runs)"]
        sel_label = next((lab for lab, rid in labels.items() if rid == selected), options[0])
        dd.options = options
        dd.value = sel_label

    def _selected_hotspot(self, view: _ClientView) -> int | None:
        value = str(view.gui["hotspot"].value)
        if not value.startswith("#"):
            self._notify_error(view, "Hotspot", "no hotspot selected")
            return None
        return int(value[1:].split(" ", 1)[0])

    def _on_scene_click(self, view: _ClientView, event: Any) -> None:
        """Click on the water: add a Gaussian hotspot at the ray's intersection with z = 0."""
        if not view.click_adds or view.run_id is None:
            return
        o = np.asarray(event.ray_origin, dtype=float)
        d = np.asarray(event.ray_direction, dtype=float)
        if abs(d[2]) < 1e-9 or -o[2] / d[2] <= 0:
            return
        p = o - o[2] / d[2] * d
        feed = self._feeds.get(view.run_id)
        if (
            feed is not None
            and feed.region is not None
            and not Polygon(feed.region).buffer(1e-6).contains(Point(p[0], p[1]))
        ):
            self._notify_error(view, "Hotspot", f"({p[0]:.1f}, {p[1]:.1f}) is outside the area")
            return
        s = float(view.gui["spread"].value)
        spec = GaussianSpec(mean=(float(p[0]), float(p[1])), sigma=(s, s), weight=float(view.gui["weight"].value))
        self._submit(view, ParamEdit(add_gaussians=[spec]))

    def _station_drag_callback(self, view: _ClientView, station_id: str) -> Callable[[Any], Any]:
        """A drag callback for a station's gizmo: the move is one edit, sent when the drag ends."""

        async def on_drag(event: Any) -> None:  # async: viser keeps the phases in order
            if event.phase == "start":
                view.dragging.add(station_id)
            elif event.phase == "end":
                view.dragging.discard(station_id)
                x, y = float(event.target.position[0]), float(event.target.position[1])
                self._submit(view, ParamEdit(stations=[StationEdit(id=station_id, position=(x, y))]))

        return on_drag

    def _submit(self, view: _ClientView, edit: ParamEdit) -> bool:
        """Send an edit through the manager (the same validated, logged path as PATCH /params)."""
        rid = view.run_id
        if rid is None:
            return False
        try:
            self.manager.edit(rid, edit)
        except EditError as exc:
            self._notify_error(view, "Edit refused", f"{exc.field}: {exc.message}")
            return False
        except Exception as exc:  # RunLimitError (422 errors naming the field), RunConflict (run ended), ...
            self._notify_error(view, "Edit refused", _error_text(exc))
            return False
        summary = edit.model_dump(mode="json", exclude_defaults=True)
        view.gui["last_edit"].content = f"**Sent** `{_short(summary)}`"
        return True

    def _notify_error(self, view: _ClientView, title: str, body: str) -> None:
        with contextlib.suppress(Exception):
            view.client.add_notification(title, body, color="red", auto_close_seconds=6.0)
