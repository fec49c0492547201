"""A stand-in run manager emitting stream frames per docs/ARCHITECTURE.md (viewer tests, benchmarks)."""

from __future__ import annotations

import itertools
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely
from shapely.geometry import MultiPoint, Polygon

from rsv_engine.edits import EditError, ParamEdit, apply_edit
from rsv_engine.scenario import DensitySpec, Scenario

__all__ = ["FakeManager", "FakeRun", "density_values"]

GRID_PX = 60  # samples per side for the weighted centroids


def density_values(spec: DensitySpec, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """phi at the points (x, y) (any shape): the floor plus the Gaussian bumps."""
    phi = np.full(np.broadcast(x, y).shape, spec.floor, dtype=float)
    for c in spec.components:
        phi += c.weight * np.exp(-0.5 * ((x - c.mean[0]) / c.sigma[0]) ** 2 - 0.5 * ((y - c.mean[1]) / c.sigma[1]) ** 2)
    return phi


@dataclass
class FakeRun:
    """Public view of a fake run (the fields a RunPublic is expected to carry)."""

    id: str
    name: str
    status: str
    mode: str = "live"
    scenario: Scenario | None = field(default=None, repr=False)


class _Sim:
    """A crude Lloyd-descent fleet with a battery cycle; enough to exercise the viewer."""

    def __init__(self, run: FakeRun, scenario: Scenario, speed: float, cvt_every: int = 5) -> None:
        self.run = run
        self.cvt_every = cvt_every
        self.scenario = scenario
        self.speed = speed
        self.t_s = 0.0
        n = len(scenario.vehicles)
        self.xy = np.array([v.position for v in scenario.vehicles], dtype=float)
        self.psi = np.array([v.heading_rad for v in scenario.vehicles], dtype=float)
        self.E = np.array([v.energy_mv for v in scenario.vehicles], dtype=float)
        self.modes = ["COVER"] * n
        self.centroids = self.xy.copy()
        self.cells: list[dict[str, Any]] = []
        self.H = 0.0
        self.events: list[dict[str, Any]] = []
        self.edits: list[dict[str, Any]] = []
        self.pending: list[ParamEdit] = []
        self.lock = threading.Lock()
        self.step_index = 0
        self._partition()

    def station_xy(self) -> np.ndarray:
        idx = self.scenario.station_index()
        return np.array([self.scenario.stations[idx[v.station]].position for v in self.scenario.vehicles])

    def _partition(self) -> None:
        poly = self.scenario.polygon()
        pts = self.xy + 1e-6 * np.arange(len(self.xy))[:, None]
        cells = shapely.voronoi_polygons(MultiPoint(pts), extend_to=poly.buffer(poly.length), ordered=True)
        xmin, ymin, xmax, ymax = poly.bounds
        gx, gy = np.meshgrid(np.linspace(xmin, xmax, GRID_PX), np.linspace(ymin, ymax, GRID_PX))
        phi = density_values(self.scenario.density, gx, gy)
        inside = shapely.contains_xy(poly, gx, gy)
        d2 = (gx[..., None] - self.xy[:, 0]) ** 2 + (gy[..., None] - self.xy[:, 1]) ** 2
        owner = np.argmin(d2, axis=-1)
        out_cells: list[dict[str, Any]] = []
        polys = list(cells.geoms)
        H = 0.0
        for i, v in enumerate(self.scenario.vehicles):
            m = inside & (owner == i)
            w = phi[m]
            if w.sum() > 0:
                self.centroids[i] = [np.sum(gx[m] * w) / w.sum(), np.sum(gy[m] * w) / w.sum()]
                H += float(np.sum(d2[..., i][m] * w))
            cell = polys[i] if i < len(polys) else None
            rings: list[list[list[float]]] = []
            if cell is not None:
                piece = cell.intersection(poly)
                for g in getattr(piece, "geoms", [piece]):
                    if isinstance(g, Polygon) and not g.is_empty:
                        rings.append([[float(a), float(b)] for a, b in g.exterior.coords])
            out_cells.append({"id": v.id, "rings": rings})
        self.cells = out_cells
        self.H = H * (xmax - xmin) * (ymax - ymin) / GRID_PX**2

    def step(self, dt: float) -> None:
        with self.lock:
            pending, self.pending = self.pending, []
        for edit in pending:
            self.scenario = apply_edit(self.scenario, edit)
            if edit.speed is not None:
                self.speed = edit.speed
            self.edits.append(
                {
                    "t_s": self.t_s,
                    "step": self.step_index,
                    "edit": edit.model_dump(mode="json", exclude_defaults=True),
                }
            )
        b = self.scenario.battery
        st = self.station_xy()
        for i in range(len(self.xy)):
            mode = self.modes[i]
            goal = st[i] if mode in ("RETURN", "CHARGE") else self.centroids[i]
            d = goal - self.xy[i]
            dist = float(np.hypot(*d))
            if dist > 1e-3 and mode != "CHARGE":
                step = min(dist, 1.5 * dt)
                self.xy[i] += d / dist * step
                self.psi[i] = math.atan2(d[1], d[0])
            if mode == "CHARGE":
                self.E[i] = min(b.e_max_mv, self.E[i] + 20 * b.charge_mv_per_s * dt)
            else:
                self.E[i] = max(b.e_min_mv, self.E[i] - 10 * b.discharge_mv_per_s * dt)
            new = mode
            if mode == "COVER" and self.h_en(i, st) <= b.reserve_mv * 0.1:
                new = "RETURN"
            elif mode == "RETURN" and dist < 1.0:
                new = "CHARGE"
            elif mode == "CHARGE" and self.E[i] >= b.e_max_mv - 1:
                new = "LEAVE"
            elif mode == "LEAVE" and float(np.hypot(*(self.xy[i] - st[i]))) > 5:
                new = "COVER"
            if new != mode:
                self.modes[i] = new
                v = self.scenario.vehicles[i]
                self.events.append(
                    {
                        "t_s": self.t_s,
                        "kind": "mode",
                        "vehicle": v.id,
                        "from": mode,
                        "to": new,
                        "energy_mv": float(self.E[i]),
                        "message": f"{v.id}: {mode} -> {new}",
                    }
                )
        self.t_s += dt
        self.step_index += 1
        if self.step_index % self.cvt_every == 0:
            self._partition()

    def h_en(self, i: int, st: np.ndarray) -> float:
        b = self.scenario.battery
        d = float(np.hypot(*(self.xy[i] - st[i])))
        return float(self.E[i] - b.e_min_mv - b.reserve_mv * 0.5 - b.discharge_mv_per_s * d / b.return_speed_m_per_s)

    def frame(self) -> dict[str, Any]:
        s = self.scenario
        st = self.station_xy()
        vehicles = [
            {
                "id": v.id,
                "x": float(self.xy[i, 0]),
                "y": float(self.xy[i, 1]),
                "psi_b": float(self.psi[i]),
                "psi": float(self.psi[i]),
                "U": 1.0,
                "E": float(self.E[i]),
                "mode": self.modes[i],
                "h_en": self.h_en(i, st),
                "target": self.centroids[i].tolist(),
                "station": st[i].tolist(),
            }
            for i, v in enumerate(s.vehicles)
        ]
        return {
            "type": "frame",
            "run_id": self.run.id,
            "status": self.run.status,
            "t_s": self.t_s,
            "H": self.H,
            "vehicles": vehicles,
            "cells": self.cells,
            "centroids": [{"id": v.id, "p": self.centroids[i].tolist()} for i, v in enumerate(s.vehicles)],
            "stations": [{"id": x.id, "position": list(x.position), "radius_m": x.radius_m} for x in s.stations],
            "density": s.density.model_dump(mode="json"),
            "battery": {"e_min_mv": s.battery.e_min_mv, "e_max_mv": s.battery.e_max_mv},
            "n_events": len(self.events),
            "events": self.events[-20:],
            "n_edits": len(self.edits),
            "edits": self.edits[-20:],
        }


class FakeManager:
    """The run-manager surface FleetViewer uses: list_runs, get, latest_frame, subscribe, edit, pause, ..."""

    def __init__(self, frame_hz: float = 20.0) -> None:
        self._runs: dict[str, FakeRun] = {}
        self._sims: dict[str, _Sim] = {}
        self._subs: dict[str, list[Callable[[dict[str, Any]], None]]] = {}
        self._latest: dict[str, dict[str, Any]] = {}
        self._ids = itertools.count(1)
        self._frame_hz = frame_hz
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.edit_calls: list[tuple[str, ParamEdit]] = []

    def create(self, scenario: Scenario, *, speed: float = 1.0, start: bool = True, cvt_every: int = 5) -> FakeRun:
        """Create a run; with `start` a thread steps it in (roughly) real time x speed."""
        run = FakeRun(id=f"run{next(self._ids)}", name=scenario.name, status="running", scenario=scenario)
        sim = _Sim(run, scenario, speed, cvt_every)
        with self._lock:
            self._runs[run.id] = run
            self._sims[run.id] = sim
            self._subs[run.id] = []
        self._publish(run.id)
        if start:
            threading.Thread(target=self._drive, args=(run.id,), daemon=True).start()
        return run

    def _drive(self, run_id: str) -> None:
        sim = self._sims[run_id]
        period = 1.0 / self._frame_hz
        while not self._stop.is_set() and sim.run.status in ("running", "paused"):
            time.sleep(period)
            if sim.run.status == "running":
                sim.step(period * max(sim.speed, 0.1))
                self._publish(run_id)

    def advance(self, run_id: str, dt: float = 0.05) -> dict[str, Any]:
        """Step a run once by hand and publish its frame (for runs created with start=False)."""
        self._sims[run_id].step(dt)
        return self._publish(run_id)

    def _publish(self, run_id: str) -> dict[str, Any]:
        frame = self._sims[run_id].frame()
        self._latest[run_id] = frame
        for cb in list(self._subs.get(run_id, ())):
            cb(frame)
        return frame

    def close(self) -> None:
        self._stop.set()

    # --- the manager API ---
    def list_runs(self) -> list[FakeRun]:
        return list(self._runs.values())[::-1]

    def get(self, run_id: str) -> FakeRun:
        return self._runs[run_id]

    def latest_frame(self, run_id: str) -> dict[str, Any] | None:
        return self._latest.get(run_id)

    def subscribe(self, run_id: str, callback: Callable[[dict[str, Any]], None]) -> Callable[[], None]:
        subs = self._subs[run_id]
        subs.append(callback)

        def unsubscribe() -> None:
            if callback in subs:
                subs.remove(callback)

        return unsubscribe

    def edit(self, run_id: str, edit: ParamEdit) -> Scenario:
        sim = self._sims[run_id]
        self.edit_calls.append((run_id, edit))
        try:
            new = apply_edit(sim.scenario, edit)
        except EditError:
            raise
        with sim.lock:
            sim.pending.append(edit)
        return new

    def pause(self, run_id: str) -> None:
        self._runs[run_id].status = "paused"

    def resume(self, run_id: str) -> None:
        self._runs[run_id].status = "running"

    def stop(self, run_id: str) -> None:
        self._runs[run_id].status = "stopped"
