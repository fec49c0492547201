"""rsv_engine: long-duration coverage control of robotic surface vehicles under battery constraints.

The curated API: what a script needs to build, run, log and analyse missions. Names are loaded on first
use (PEP 562), so `import rsv_engine.mission.scenario` stays as light as that module.

    import rsv_engine as rsv
    sc = rsv.get_preset("harbour")
    sim = rsv.Simulation(sc, observers=[rsv.McapRecorder("run.mcap")])
    summary = sim.run()          # to the scenario's end; the log is finished
    log = rsv.load_log("run.mcap")

Subpackages, lowest first (each imports only those before it): `mission` (scenario, presets, edits, the
geographic frame), `plant` (vessel, disturbance, battery), `world` (water and paths, docks, density),
`control` (the paper's laws and barriers), `coverage` (the CVT partition), `sim` (the closed loop, numpy
and compiled), `log` (the MCAP run log), `sweep` (many runs, Dask, dock planning), `cli` (`rsv`).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

_API: dict[str, str] = {
    # mission
    "Scenario": "rsv_engine.mission.scenario",
    "get_preset": "rsv_engine.mission.presets",
    "preset_names": "rsv_engine.mission.presets",
    "random_fleet": "rsv_engine.mission.presets",
    "ParamEdit": "rsv_engine.mission.edits",
    "EditError": "rsv_engine.mission.edits",
    "apply_edit": "rsv_engine.mission.edits",
    "GeoFrame": "rsv_engine.mission.geo",
    "export_geojson": "rsv_engine.mission.geojson",
    # world and coverage
    "Water": "rsv_engine.world.water",
    "build_density": "rsv_engine.world.density",
    "Partition": "rsv_engine.coverage.cvt",
    "partition": "rsv_engine.coverage.cvt",
    # the closed loop
    "Simulation": "rsv_engine.sim.simulation",
    "SimulationError": "rsv_engine.sim.simulation",
    "SimObserverBase": "rsv_engine.sim.simulation",
    "engine_fingerprint": "rsv_engine.sim.fingerprint",
    "engine_version": "rsv_engine.sim.fingerprint",
    # the run log
    "McapRecorder": "rsv_engine.log.recorder",
    "load_log": "rsv_engine.log.logfile",
    "log_info": "rsv_engine.log.logfile",
    "recover": "rsv_engine.log.logfile",
    "replay": "rsv_engine.log.logfile",
    "LogError": "rsv_engine.log.logfile",
    # many runs
    "SweepSpec": "rsv_engine.sweep.run",
    "expand": "rsv_engine.sweep.run",
    "run_sweep": "rsv_engine.sweep.run",
    "plan_docks": "rsv_engine.sweep.plan_docks",
}

__all__ = sorted(_API)


def __getattr__(name: str) -> Any:
    module = _API.get(name)
    if module is None:
        raise AttributeError(f"module 'rsv_engine' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_API))


if TYPE_CHECKING:  # for type checkers and editors: the same names, imported eagerly
    from rsv_engine.coverage.cvt import Partition, partition
    from rsv_engine.log.logfile import LogError, load_log, log_info, recover, replay
    from rsv_engine.log.recorder import McapRecorder
    from rsv_engine.mission.edits import EditError, ParamEdit, apply_edit
    from rsv_engine.mission.geo import GeoFrame
    from rsv_engine.mission.geojson import export_geojson
    from rsv_engine.mission.presets import get_preset, preset_names, random_fleet
    from rsv_engine.mission.scenario import Scenario
    from rsv_engine.sim.fingerprint import engine_fingerprint, engine_version
    from rsv_engine.sim.simulation import SimObserverBase, Simulation, SimulationError
    from rsv_engine.sweep.plan_docks import plan_docks
    from rsv_engine.sweep.run import SweepSpec, expand, run_sweep
    from rsv_engine.world.density import build_density
    from rsv_engine.world.water import Water
