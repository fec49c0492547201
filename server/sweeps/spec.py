"""The sweep body as the service takes it, and the checks that cost nothing (run before any expansion).

The service's base is a preset, a saved plan or an inline scenario, never a file: a path in a request body would
have the server open whatever it names (`/etc/passwd`, a FIFO that blocks a worker thread, a 1 GiB file read into
memory). The CLI's `rsv sweep` keeps `base.file` (engine `BaseSpec`), read on the user's own machine.

`sweep_size_errors` bounds everything a sweep multiplies (runs, fleet sizes) from the numbers in the request alone,
so a refusal costs microseconds whatever the request asks for: `expand` builds and places every run's fleet, which
for `vehicles.count = 10**6` or 10 000 grid points of 200 boats takes minutes.
"""

from __future__ import annotations

import math
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, model_validator

from rsv_engine.sweep.run import COUNT_PATH, SweepSpec
from server.core.config import Settings
from server.core.limits import limit_error

__all__ = ["NO_FILE", "ServiceBaseSpec", "ServiceSweepSpec", "sweep_runs", "sweep_size_errors"]

NO_FILE = ("file: the service opens no file a request names; send the scenario inline (base.scenario), "
           "or save it first (POST /api/scenarios) and name it (base.plan)")


class ServiceBaseSpec(BaseModel):
    """Where the base scenario comes from: exactly one of a preset, a saved plan, an inline scenario."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    preset: str | None = Field(None, max_length=64)
    plan: str | None = Field(None, max_length=64, description="id of a plan saved in the service")
    scenario: dict[str, Any] | None = None

    @model_validator(mode="before")
    @classmethod
    def _no_file(cls, data: Any) -> Any:
        # Refused before anything looks at the value: not read, not stat'ed, not resolved.
        if isinstance(data, dict) and "file" in data:
            raise ValueError(NO_FILE)
        return data

    @model_validator(mode="after")
    def _exactly_one(self) -> ServiceBaseSpec:
        given = [k for k in ("preset", "plan", "scenario") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError("give exactly one of preset, plan, scenario")
        return self

    @property
    def file(self) -> None:
        """Never a file (the engine's resolve_base asks)."""
        return None


class ServiceSweepSpec(SweepSpec):
    """A sweep file as the body of POST /api/sweeps (`base` without `file`)."""

    base: ServiceBaseSpec  # type: ignore[assignment]


def sweep_runs(spec: SweepSpec) -> int:
    """How many runs `spec` expands to (a grid: the product of the axes; random / lhs: `samples`)."""
    if spec.mode != "grid":
        return int(spec.samples or 0)
    n = 1
    for axis in spec.axes:
        n *= len(axis.values) if axis.values is not None else int(axis.num or 1)
    return n


def _count_values(spec: SweepSpec) -> list[tuple[list[str | int], float]]:
    """(loc, fleet size) for every fleet size the sweep can ask for, without generating a run."""
    out: list[tuple[list[str | int], float]] = []
    for path, value in spec.set.items():
        if path == COUNT_PATH and isinstance(value, int | float) and not isinstance(value, bool):
            out.append((["body", "set", path], float(value)))
    for i, axis in enumerate(spec.axes):
        if axis.path != COUNT_PATH:
            continue
        if axis.values is not None:
            out += [(["body", "axes", i, "values"], float(v)) for v in axis.values
                    if isinstance(v, int | float) and not isinstance(v, bool)]
        elif axis.high is not None:
            out.append((["body", "axes", i, "high"], float(axis.high)))
    return out


def sweep_size_errors(spec: SweepSpec, settings: Settings) -> list[dict[str, Any]]:
    """The sizes of `spec` above the service's limits, from the request's numbers alone (no run is built)."""
    errors: list[dict[str, Any]] = []
    n = sweep_runs(spec)
    if n > settings.max_sweep_runs:
        where: list[str | int] = ["body", "samples"] if spec.mode != "grid" else ["body", "axes"]
        errors.append(limit_error(where, f"{n} runs, at most {settings.max_sweep_runs} (RSV_MAX_SWEEP_RUNS)"))
    for loc, count in _count_values(spec):
        if not math.isfinite(count) or count > settings.max_vehicles:
            errors.append(limit_error(loc, f"vehicles.count {count:g}: at most {settings.max_vehicles} vehicles "
                                           "(RSV_MAX_VEHICLES)"))
            break
    return errors
