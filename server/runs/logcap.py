"""The per-run log cap (RSV_MAX_LOG_MB) while a run runs: an observer that fails the run when its log reaches it.

Raising from `on_step` ends the run through the engine's failure path: the live thread and the batch worker then
finish the simulation (summary) and close the recorder, so the log is a finished file; the run is `failed` with
the reason. Batch workers learn the cap from `<control_dir>/<run_id>.cap` (written by the manager before submit).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from rsv_engine.sim.simulation import SimObserver, Simulation

__all__ = ["CHECK_PERIOD_S", "LogCap", "LogCapExceeded", "cap_file", "write_cap_file"]

CHECK_PERIOD_S = 0.5  # wall time between two looks at the log's size (the recorder flushes every second)
MIB = 2**20


class LogCapExceeded(RuntimeError):
    """The run's log reached RSV_MAX_LOG_MB."""


def cap_file(control_dir: Path, run_id: str) -> Path:
    """Where the manager leaves a batch run's cap for its worker."""
    return control_dir / f"{run_id}.cap"


def write_cap_file(control_dir: Path, run_id: str, max_mb: float) -> None:
    """Leave the cap of `run_id` (MB) for its worker."""
    path = cap_file(control_dir, run_id)
    tmp = path.with_suffix(".cap-tmp")
    tmp.write_text(repr(float(max_mb)))
    os.replace(tmp, path)


class LogCap(SimObserver):
    """Raises LogCapExceeded from `on_step` once the file at `log_path` is larger than `max_mb`."""

    def __init__(self, log_path: Path, max_mb: float) -> None:
        self.log_path = Path(log_path)
        self.max_mb = max_mb
        self._next_check = 0.0

    @classmethod
    def from_file(cls, path: Path, log_path: str | Path) -> list[LogCap]:
        """[LogCap] from a cap file written by `write_cap_file`, [] when there is none (no cap)."""
        try:
            return [cls(Path(log_path), float(Path(path).read_text()))]
        except (OSError, ValueError):
            return []

    def steps_until_due(self, sim: Simulation) -> int:
        # A look every simulated second is plenty (the cap is checked against wall time anyway) and lets the
        # compiled engine take many steps per call.
        return max(1, round(1.0 / sim.dt_s))

    def on_step(self, sim: Simulation) -> None:
        now = time.monotonic()
        if now < self._next_check:
            return
        self._next_check = now + CHECK_PERIOD_S
        try:
            size = self.log_path.stat().st_size
        except OSError:
            return
        if size > self.max_mb * MIB:
            raise LogCapExceeded(
                f"the log reached {size / MIB:.1f} MB at t = {sim.t_s:.1f} s, above the cap of {self.max_mb:g} MB "
                "(RSV_MAX_LOG_MB)"
            )
