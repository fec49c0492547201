"""The plan-time feasibility check of a run, on the request or, for costly geometry, at the start of the run.

`feasibility.check` builds the run's water (clearance-shrunk polygon, navigation mesh, routes home): milliseconds
for a few reflex corners, seconds near RSV_MAX_PATH_NODES. A request waits for it only while the water has at
most RSV_SYNC_CHECK_MAX_PATH_NODES reflex corners (counted by the limits already, cached), so an infeasible plan
of ordinary geometry is still a 422 naming each finding. Above that the run is accepted (`checking` in the
answer) and runs the check first on its own thread or worker: infeasible, it ends `failed` with the findings as
its error before any step is simulated (unless `allow_infeasible`).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rsv_engine.mission.scenario import Scenario
    from rsv_engine.sim.feasibility import Feasibility

__all__ = ["infeasible_note", "precheck_file", "refusal_text"]


def refusal_text(report: Feasibility) -> str:
    """The infeasible findings as one error line (field, code, message), as the 422 would name them."""
    parts = [f"scenario.{'.'.join(str(p) for p in f.loc)}: infeasible ({f.code}): {f.message}"
             for f in report.infeasible]
    return "the plan-time check found the plan infeasible: " + "; ".join(parts) + " (allow_infeasible runs it anyway)"


def infeasible_note(scenario: Scenario) -> str | None:
    """Run the check; the refusal line if the plan is infeasible, else None."""
    from rsv_engine.sim import feasibility

    report = feasibility.check(scenario)
    return refusal_text(report) if report.infeasible else None


def precheck_file(control_dir: Path, run_id: str) -> Path:
    """Present while a batch run's worker must check the plan before simulating it."""
    return control_dir / f"{run_id}.precheck"
