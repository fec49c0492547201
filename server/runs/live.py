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
        precheck: bool = False,
    ) -> None:
        from rsv_engine.log.recorder import McapRecorder

        self.run_id = run_id
        self.speed = speed
        self.status = "running"
        self.hub = FrameHub()
        self.frames = FrameObserver(run_id, hub=self.hub, status=lambda: self.status, rate_hz=frame_rate_hz)
        self.scenario = scenario
        self.precheck = precheck  # the plan-time check first, on this run's thread (server/runs/precheck.py)
        self.recorder = McapRecorder(log_path)
        self._observers = [self.recorder, self.frames]
        if max_log_mb is not None:
            self._observers.append(LogCap(log_path, max_log_mb))  # RSV_MAX_LOG_MB: fails the run
        # Built on the run's thread (water, path graph, first partition: up to seconds for a large geometry),
        # never on the request's: None until then.
        self.sim: Simulation | None = None
        self.ready = threading.Event()  # set once the simulation exists (or its set-up failed)
        self._setup_lock = threading.Lock()
        self._early_edits: list[ParamEdit] = []  # edits submitted during the set-up
        self._head = scenario  # the scenario after them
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
        with self._setup_lock:
            if self.sim is None:
                # Still setting up: checked the same way against the scenario so far, handed to the
                # simulation (in order) as soon as it exists.
                from rsv_engine.mission.edits import apply_edit

                new = apply_edit(self._head, edit)
                if check is not None:
                    check(new)
                self._early_edits.append(edit)
                self._head = new
            else:
                new = self.sim.submit_edit(edit, check=check)
        if edit.speed is not None:
            self.speed = edit.speed
            self._repace = True
            self._wake.set()
        return new

    @property
    def sim_time_s(self) -> float:
        """Simulated time reached (0 while setting up)."""
        return self.sim.t_s if self.sim is not None else 0.0

    @property
    def edits(self) -> list[dict[str, Any]]:
        """The edits applied so far."""
        return list(self.sim.edits) if self.sim is not None else []

    @property
    def current_scenario(self) -> Scenario:
        """The scenario with the edits applied so far."""
        return self.sim.scenario if self.sim is not None else self._head

    # --- the run's thread -------------------------------------------------------------------------------

    def _setup(self) -> Simulation | None:
        from rsv_engine.sim.simulation import Simulation

        try:
            if self.precheck:
                from server.runs.precheck import infeasible_note

                note = infeasible_note(self.scenario)
                if note is not None:
                    self.status = "failed"
                    self._setup_error = note
                    return None
            sim = Simulation(self.scenario, observers=self._observers)
            with self._setup_lock:
                for edit in self._early_edits:
                    sim.submit_edit(edit)  # checked when submitted, on the same chain of scenarios
                self._early_edits.clear()
                self.sim = sim
            return sim
        except Exception as exc:  # a scenario the engine cannot set up: the run fails, the service stays up
            log.exception("live run %s: set-up failed", self.run_id)
            self.status = "failed"
            self._setup_error = f"set-up failed: {type(exc).__name__}: {exc}"
            return None
        finally:
            self.ready.set()

    _setup_error: str | None = None

    def _main(self) -> None:
        sim = self._setup()
        if sim is None:
            self._held.set()
            try:
                self.recorder.close()
            except Exception:
                log.exception("live run %s: closing the log failed", self.run_id)
            self.hub.end("failed")
            self._on_end(self, "failed", None, self._setup_error)
            return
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
            try:
                self.recorder.close()  # idempotent: a finished file even when finish() raised
            except Exception as exc:  # a full disk: the log stays recoverable up to its last flush
                log.error("live run %s: closing the log failed: %s", self.run_id, exc)
                final, error = "failed", error or f"{type(exc).__name__}: {exc} (closing the log)"
                self.status = final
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
        assert self.sim is not None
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
