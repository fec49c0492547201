"""A live run: one background thread stepping the simulation, paced at `speed` x real time."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rsv_engine.mission.edits import ParamEdit
from rsv_engine.mission.scenario import Scenario
from server.runs.frames import FrameHub, FrameObserver
from server.runs.logcap import LogCap

if TYPE_CHECKING:
    from rsv_engine.sim.simulation import Simulation

__all__ = ["LiveRun"]

log = logging.getLogger(__name__)

CALL_WALL_S = 0.01  # wall time of one `advance` call of the run's thread (see LiveRun._steps_per_call)
MAX_LAG_S = 1.0  # wall time a paced run may fall behind (and catch up on) before it re-anchors its pacing
PAUSED_FRAME_PERIOD_S = 0.5  # frames keep coming while paused (status, edits queued)

EndCallback = Callable[["LiveRun", str, dict[str, Any] | None, str | None], None]


class LiveRun:
    """Owns the Simulation (with its McapRecorder and FrameObserver) and the thread that steps it."""

    def __init__(
        self,
        run_id: str,
        scenario: Scenario,
        log_path: Path,
        *,
        speed: float,
        frame_rate_hz: float,
        on_end: EndCallback,
        max_log_mb: float | None = None,
    ) -> None:
        from rsv_engine.log.recorder import McapRecorder
        from rsv_engine.sim.simulation import Simulation

        self.run_id = run_id
        self.speed = speed
        self.status = "running"
        self.hub = FrameHub()
        self.frames = FrameObserver(run_id, hub=self.hub, status=lambda: self.status, rate_hz=frame_rate_hz)
        self.recorder = McapRecorder(log_path)
        cap = [] if max_log_mb is None else [LogCap(log_path, max_log_mb)]  # RSV_MAX_LOG_MB: fails the run
        self.sim = Simulation(scenario, observers=[self.recorder, self.frames, *cap])
        self._on_end = on_end
        self._stop = threading.Event()
        self._resume = threading.Event()
        self._resume.set()
        self._wake = threading.Event()
        self._held = threading.Event()  # set by the thread while it is paused
        self._repace = True
        self.stop_reason = "stopped"
        self._thread = threading.Thread(target=self._main, name=f"rsv-live-{run_id[:8]}", daemon=True)

    # --- control (any thread) ---------------------------------------------------------------------------

    def start(self) -> None:
        """Start stepping."""
        self._thread.start()

    def pause(self, wait_s: float = 2.0) -> None:
        """Pause after the current step; returns once the thread holds still (or after `wait_s`)."""
        if self.status == "running":
            self.status = "paused"
            self._held.clear()
            self._resume.clear()
            self._wake.set()
        if self.status == "paused" and self._thread.is_alive():
            self._held.wait(wait_s)

    def resume(self) -> None:
        """Resume a paused run."""
        if self.status == "paused":
            self.status = "running"
            self._repace = True
            self._resume.set()
            self._wake.set()

    def stop(self, reason: str = "stopped") -> None:
        """Stop after the current step; the log is finished on the run's thread."""
        self.stop_reason = reason
        self._stop.set()
        self._resume.set()
        self._wake.set()

    def join(self, timeout: float | None = None) -> bool:
        """Wait for the thread; True if it ended."""
        if self._thread.is_alive():
            self._thread.join(timeout)
        return not self._thread.is_alive()

    def submit_edit(self, edit: ParamEdit, check: Callable[[Scenario], None] | None = None) -> Scenario:
        """Validate (`check` sees the result) and queue an edit for the next step; speed re-paces at once."""
        # Built on (and checked against) the scenario after every edit submitted so far, applied or not,
        # atomically with the step thread's draining of the queue (Simulation.submit_edit).
        new = self.sim.submit_edit(edit, check=check)
        if edit.speed is not None:
            self.speed = edit.speed
            self._repace = True
            self._wake.set()
        return new

    @property
    def sim_time_s(self) -> float:
        """Simulated time reached."""
        return self.sim.t_s

    # --- the run's thread -------------------------------------------------------------------------------

    def _main(self) -> None:
        sim = self.sim
        summary: dict[str, Any] | None = None
        error: str | None = None
        final = "finished"
        anchor_wall = anchor_sim = 0.0
        try:
            while not sim.done:
                if self._stop.is_set():
                    final = self.stop_reason
                    break
                if not self._resume.is_set():
                    self._paused_loop()
                    continue
                if self._repace:
                    self._repace = False
                    anchor_wall, anchor_sim = time.monotonic(), sim.t_s
                speed = self.speed
                t0 = time.perf_counter()
                done = sim.advance(self._steps_per_call(sim, speed))
                if done:  # wall time per step, smoothed over ~20 calls
                    self._step_wall_s += 0.05 * ((time.perf_counter() - t0) / done - self._step_wall_s)
                if speed > 0:
                    delay = anchor_wall + (sim.t_s - anchor_sim) / speed - time.monotonic()
                    if delay > 0.0005:
                        self._wake.wait(delay)
                        self._wake.clear()
                    elif delay < -MAX_LAG_S:
                        self._repace = True
            self.status = final
        except Exception as exc:  # the engine failed: record it, keep the service up
            log.exception("live run %s failed", self.run_id)
            final, error = "failed", f"{type(exc).__name__}: {exc}"
            self.status = final
        self._held.set()  # nobody waits for a pause that will not come
        try:
            summary = sim.finish()
        except Exception as exc:
            log.exception("live run %s: finishing failed", self.run_id)
            final, error = "failed", error or f"{type(exc).__name__}: {exc}"
            self.status = final
        finally:
            self.recorder.close()  # idempotent: a finished file even when finish() raised
        try:
            if sim.step_index > 0 or sim.partition is not None:
                self.frames.publish_now(sim, status=final)
        except Exception:
            log.exception("live run %s: last frame failed", self.run_id)
        self.hub.end(final)
        self._on_end(self, final, summary, error)

    _step_wall_s = 0.0  # smoothed wall time of one step (for speed 0: as fast as it goes)

    def _steps_per_call(self, sim: Simulation, speed: float) -> int:
        """Steps for one `advance`: about CALL_WALL_S of wall time, so pacing, edits, pause and stop act
        within that; more than one lets the compiled engine take several steps per kernel call (it stops
        earlier for anything discrete and for the recorder's samples)."""
        if speed > 0:
            return max(1, int(speed * CALL_WALL_S / sim.dt_s))
        return max(1, min(1000, int(CALL_WALL_S / self._step_wall_s))) if self._step_wall_s > 0 else 1

    def _paused_loop(self) -> None:
        self._held.set()
        try:
            self.frames.publish_now(self.sim)
        except Exception:
            log.exception("live run %s: paused frame failed", self.run_id)
        while not self._resume.wait(PAUSED_FRAME_PERIOD_S):
            try:
                self.frames.publish_now(self.sim)
            except Exception:
                log.exception("live run %s: paused frame failed", self.run_id)
        self._held.clear()
        self._repace = True
