"""Stream frames: a SimObserver that builds the frame on the simulation thread and a hub that fans it out."""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from rsv_engine.control.modes import MODE_NAMES
from rsv_engine.sim.simulation import SimObserverBase
from server.runs.estimates import as_json as eta_json
from server.runs.estimates import estimates

if TYPE_CHECKING:
    from rsv_engine.sim.simulation import Event, Simulation

__all__ = ["FrameHub", "FrameObserver", "build_frame", "frame_metrics"]

log = logging.getLogger(__name__)

FRAME_EVENTS = 20  # events and edits carried by each frame
KEPT_EVENTS = 100  # events kept for GET /api/runs/{id}
IDLE_FRAME_PERIOD_S = 1.0  # frame period when nobody is subscribed (keeps latest_frame and metrics fresh)
DECIMALS = 4  # positions to 0.1 mm, angles to 0.1 mrad: plenty for a display, a third of the JSON


def _r(a: np.ndarray) -> list[Any]:
    return np.round(np.asarray(a, dtype=float), DECIMALS).tolist()


class FrameHub:
    """Subscribers of one run's frames: dict callbacks (viewer) and text callbacks (WebSockets)."""

    # The frame is serialised once per publish, and only if a text subscriber exists. Callbacks run on the
    # publishing (simulation) thread and must be quick; one that raises is logged and kept.

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._next = 0
        self._subs: dict[int, tuple[Callable[[Any], None], bool, Callable[[str], None] | None]] = {}
        self.latest: dict[str, Any] | None = None
        self.ended: str | None = None

    def subscribe(
        self,
        callback: Callable[[Any], None],
        *,
        text: bool = False,
        on_end: Callable[[str], None] | None = None,
    ) -> Callable[[], None]:
        """Add a subscriber; returns its unsubscribe function. `on_end(status)` is called once at the end."""
        with self._lock:
            key = self._next
            self._next += 1
            self._subs[key] = (callback, text, on_end)
            ended = self.ended
        if ended is not None and on_end is not None:
            on_end(ended)

        def unsubscribe() -> None:
            with self._lock:
                self._subs.pop(key, None)

        return unsubscribe

    def has_subscribers(self) -> bool:
        """True if anyone listens."""
        return bool(self._subs)

    def publish(self, frame: dict[str, Any]) -> None:
        """Make `frame` the latest and hand it to every subscriber."""
        self.latest = frame
        with self._lock:
            subs = list(self._subs.values())
        text = json.dumps(frame, separators=(",", ":")) if any(t for _, t, _ in subs) else None
        for callback, wants_text, _ in subs:
            try:
                callback(text if wants_text else frame)
            except Exception:
                log.exception("frame subscriber failed")

    def end(self, status: str) -> None:
        """Tell every subscriber the run ended with `status`."""
        with self._lock:
            self.ended = status
            subs = list(self._subs.values())
        for _, _, on_end in subs:
            if on_end is not None:
                try:
                    on_end(status)
                except Exception:
                    log.exception("end subscriber failed")


def frame_metrics(frame: dict[str, Any]) -> dict[str, float | int | None]:
    """Scalar metrics of a frame (latest metrics of GET /api/runs/{id})."""
    vehicles = frame["vehicles"]
    energies = [v["E"] for v in vehicles]
    margins = [v["h_en"] for v in vehicles]
    metrics: dict[str, float | int | None] = {
        "t_s": frame["t_s"],
        "H": frame["H"],
        "min_energy_mv": min(energies) if energies else None,
        "mean_energy_mv": sum(energies) / len(energies) if energies else None,
        "min_h_en_mv": min(margins) if margins else None,
        "n_vehicles": len(vehicles),
        "min_separation_m": (frame.get("invariants") or {}).get("min_separation_m"),
        "max_outside_m": (frame.get("invariants") or {}).get("max_outside_m"),
    }
    for mode in MODE_NAMES:
        metrics[f"n_{mode.lower()}"] = sum(1 for v in vehicles if v["mode"] == mode)
    return metrics


class _PartitionCache:
    """The JSON-ready cells and centroids of the latest partition (they change at the CVT rate only)."""

    def __init__(self) -> None:
        self.partition: Any = None
        self.cells: list[dict[str, Any]] = []
        self.centroids: list[dict[str, Any]] = []

    def update(self, sim: Simulation) -> None:
        part = sim.partition
        if part is self.partition:
            return
        self.partition = part
        if part is None:
            self.cells, self.centroids = [], []
            return
        ids = getattr(sim, "partition_ids", sim.ids)
        self.cells = [
            {"id": vid, "rings": [_r(ring) for ring in rings]} for vid, rings in zip(ids, part.cells, strict=True)
        ]
        self.centroids = [{"id": vid, "p": p} for vid, p in zip(ids, _r(part.centroids), strict=True)]


def build_frame(
    sim: Simulation,
    *,
    run_id: str,
    status: str,
    cache: _PartitionCache,
    events: deque[dict[str, Any]],
    n_events: int,
    edits: deque[dict[str, Any]],
    n_edits: int,
) -> dict[str, Any]:
    """The stream frame of docs/ARCHITECTURE.md for the simulation's current state."""
    st = sim.state()
    sc = sim.scenario
    cache.update(sim)
    x, y, psi_b, psi, U, E, h_en = (_r(a) for a in (st.x, st.y, st.psi_b, st.psi, st.U, st.E, st.h_en))
    target, station = _r(st.target), _r(st.station)
    vehicles = [
        {
            "id": vid,
            "x": x[i],
            "y": y[i],
            "psi_b": psi_b[i],
            "psi": psi[i],
            "U": U[i],
            "E": E[i],
            "mode": st.modes[i],
            "h_en": h_en[i],
            "target": target[i],
            "station": station[i],
        }
        for i, vid in enumerate(st.ids)
    ]
    eta = estimates(sim, st)
    queued = getattr(getattr(sim, "docks", None), "queued", None)
    for i, v in enumerate(vehicles):
        v["eta"] = eta_json(eta, i)
        v["queued"] = bool(queued[i]) if queued is not None else False  # waiting at a holding point
    narrows = _traffic(sim, vehicles)
    # Real waters: each boat's planned path when it bends (else None), the invariants shown on the dashboard.
    paths = getattr(sim, "paths", ())
    for i, v in enumerate(vehicles):
        v["path"] = _r(paths[i]) if i < len(paths) and len(paths[i]) > 2 else None
    inv = getattr(sim, "_inv", {})
    sep = inv.get("min_separation_m")
    part = sim.partition
    return {
        "type": "frame",
        "run_id": run_id,
        "status": status,
        "t_s": round(float(st.t_s), 6),
        "H": None if part is None else float(part.H),
        "H0": _h0(sim),
        "vehicles": vehicles,
        "cells": cache.cells,
        "centroids": cache.centroids,
        "stations": [{"id": s.id, "position": list(s.position), "radius_m": s.radius_m, "capacity": s.capacity}
                     for s in sc.stations],
        "invariants": {
            "min_separation_m": None if sep is None or not np.isfinite(sep) else round(float(sep), 4),
            "max_outside_m": round(float(inv.get("max_outside_m", 0.0)), 4),
        },
        "narrows": narrows,
        "density": sc.density.model_dump(mode="json"),
        "battery": {"e_min_mv": sc.battery.e_min_mv, "e_max_mv": sc.battery.e_max_mv},
        "n_events": n_events,
        "events": list(events)[-FRAME_EVENTS:],
        "n_edits": n_edits,
        "edits": list(edits)[-FRAME_EVENTS:],
    }


def _h0(sim: Simulation) -> float | None:
    """The run's first coverage cost: the 100 % the pages show H against."""
    h0 = getattr(getattr(sim, "_metrics", None), "h0", None)
    return float(h0) if h0 is not None and math.isfinite(h0) else None


def _traffic(sim: Simulation, vehicles: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each vehicle's `wait` (seconds queued at its dock, blocked outside a one-way narrow, yielding one; the
    narrow it waits for now) and the narrows (id, outline, holders) for the maps."""
    tr = getattr(sim, "traffic", None)
    if tr is None or not hasattr(sim, "waiting_times"):
        return []
    queued, blocked, yielding = sim.waiting_times()
    names = [nr.id for nr in tr.narrows]
    for i, v in enumerate(vehicles):
        k = int(tr.blocked[i])
        v["wait"] = {"queued_s": round(float(queued[i]), 1), "blocked_s": round(float(blocked[i]), 1),
                     "yielding_s": round(float(yielding[i]), 1), "narrow": names[k] if k >= 0 else None,
                     "yielding": bool(tr.yielding[i])}
    return [{"id": nr.id, "outline": _r(np.asarray(nr.poly.exterior.coords)),
             "holders": [sim.ids[h] for h in sorted(nr.holders)]} for nr in tr.narrows]


class FrameObserver(SimObserverBase):
    """Builds a frame every 1/rate_hz of wall time (on the simulation thread) and publishes it to `hub`."""

    def __init__(self, run_id: str, hub: FrameHub, *, status: Callable[[], str], rate_hz: float = 20.0) -> None:
        self.run_id = run_id
        self.hub = hub
        self.status = status
        self.period_s = 1.0 / rate_hz
        self._next = 0.0  # monotonic deadline of the next frame
        self._cache = _PartitionCache()
        self.events: deque[dict[str, Any]] = deque(maxlen=KEPT_EVENTS)
        self.n_events = 0
        self.edits: deque[dict[str, Any]] = deque(maxlen=FRAME_EVENTS)
        self.n_edits = 0
        self.metrics: dict[str, float | int | None] = {}

    def publish_now(self, sim: Simulation, status: str | None = None) -> dict[str, Any]:
        """Build and publish a frame now."""
        frame = build_frame(
            sim,
            run_id=self.run_id,
            status=status or self.status(),
            cache=self._cache,
            events=self.events,
            n_events=self.n_events,
            edits=self.edits,
            n_edits=self.n_edits,
        )
        self.metrics = frame_metrics(frame)
        self.hub.publish(frame)
        return frame

    def steps_until_due(self, sim: Simulation) -> int:
        # Frames follow the wall clock; the live run's thread keeps each `advance` call to ~10 ms of wall
        # time, so this observer never needs the compiled engine to stop at a given step.
        return 1 << 30

    def on_step(self, sim: Simulation) -> None:
        now = time.monotonic()
        period = self.period_s if self.hub.has_subscribers() else IDLE_FRAME_PERIOD_S
        if now < self._next and self._next - now <= period:  # (a deadline further than a period: new subscriber)
            return
        # Deadlines advance by whole periods, so steps that land late do not lower the mean rate.
        self._next = self._next + period if 0.0 <= now - self._next < period else now + period
        self.publish_now(sim)

    def on_event(self, sim: Simulation, event: Event) -> None:
        self.events.append(event.to_dict())
        self.n_events += 1

    def on_edit(self, sim: Simulation, record: dict[str, Any]) -> None:
        self.edits.append(record)
        self.n_edits += 1
        # Echo the edit at once rather than up to one period later.
        self._next = 0.0
