"""Dock planning: where to put K charging docks (and optionally how many boats) to maximise a persistence metric.

`scipy.optimize.differential_evolution` searches 2K coordinates in [0, 1] (+ the fleet size as an integer);
each candidate is mapped into the water (at least the clearance from land) and simulated, the population of a
generation in parallel through DE's `workers=` map (a Dask client's map, or any executor's). The incumbent
layout of the base scenario is part of the initial population, so the result is never worse than it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from rsv_engine.mission.scenario import Scenario

__all__ = ["OBJECTIVES", "DockObjective", "DockPlan", "dask_map", "evaluate", "layout_scenario", "plan_docks",
           "plot_convergence"]

# metric -> sign: DE minimises sign * metric (+ a penalty when the fleet did not survive).
OBJECTIVES: dict[str, float] = {
    "availability": -1.0, "coverage_fraction": -1.0, "energy_margin_mv": -1.0, "h_mean_rel": 1.0, "h_p95_rel": 1.0,
}
Objective = Literal["availability", "coverage_fraction", "energy_margin_mv", "h_mean_rel", "h_p95_rel"]
SURVIVAL_PENALTY = 1e3  # added to a layout whose fleet did not survive (below E_min, on land, too close)
DOCK_MARGIN_M = 1e-3  # docks are projected this far inside the clearance line (validation tolerance)


def _water(base: Scenario):  # -> shapely.Polygon
    import shapely

    water = base.polygon().buffer(-base.clearance_m)
    if water.is_empty:
        raise ValueError("the water inside the clearance is empty: no room for docks")
    shapely.prepare(water)
    return water


def _to_water(water: Any, xy: np.ndarray) -> np.ndarray:
    """(K, 2) points moved to the nearest point of `water` (shrunk by DOCK_MARGIN_M) where outside."""
    import shapely
    from shapely.ops import nearest_points

    inner = water.buffer(-DOCK_MARGIN_M)
    out = xy.copy()
    for k, (x, y) in enumerate(xy):
        if not shapely.contains_xy(inner, x, y):
            p = nearest_points(inner, shapely.Point(x, y))[0]
            out[k] = (p.x, p.y)
    return out


def layout_scenario(base: Scenario, docks_xy: np.ndarray, *, n_vehicles: int | None = None,
                    duration_s: float | None = None) -> Scenario:
    """`base` with docks at `docks_xy` (K, 2) (moved into the water) and boats assigned to their nearest dock,
    at most ceil(N / K) per dock (greedy by distance); `n_vehicles` resizes the fleet as a sweep does."""
    from rsv_engine.sweep.run import place_fleet

    water = _water(base)
    xy = _to_water(water, np.asarray(docks_xy, dtype=float).reshape(-1, 2))
    data = base.model_dump(mode="json")
    template = data["stations"][0]
    data["stations"] = [{**template, "id": f"dock{k + 1}", "position": [float(p[0]), float(p[1])]}
                        for k, p in enumerate(xy)]
    for v in data["vehicles"]:
        v["station"] = "dock1"
    if duration_s is not None:
        data["duration_s"] = float(duration_s)
    if n_vehicles is not None:
        place_fleet(data, int(n_vehicles))
    pos = np.array([v["position"] for v in data["vehicles"]], dtype=float)
    cap = math.ceil(len(pos) / len(xy))
    dist = np.linalg.norm(pos[:, None, :] - xy[None, :, :], axis=2)
    load = np.zeros(len(xy), dtype=int)
    for flat in np.argsort(dist, axis=None):
        i, k = divmod(int(flat), len(xy))
        v = data["vehicles"][i]
        if v.get("_done") or load[k] >= cap:
            continue
        v["station"], v["_done"] = f"dock{k + 1}", True
        load[k] += 1
    for v in data["vehicles"]:
        v.pop("_done", None)
    return Scenario.model_validate(data)


@dataclass
class DockObjective:
    """The function DE minimises (picklable: it travels to the workers). x = [x1, y1, ..., xK, yK, (N)] in [0, 1]."""

    base_json: str
    k: int
    objective: str
    fleet: tuple[int, int] | None = None
    duration_s: float | None = None

    def scenario(self, x: Sequence[float]) -> Scenario:
        base = Scenario.model_validate_json(self.base_json)
        x0, y0, x1, y1 = _water(base).bounds
        u = np.asarray(x[: 2 * self.k], dtype=float).reshape(self.k, 2)
        xy = np.column_stack((x0 + u[:, 0] * (x1 - x0), y0 + u[:, 1] * (y1 - y0)))
        n = int(round(x[2 * self.k])) if self.fleet is not None else None
        return layout_scenario(base, xy, n_vehicles=n, duration_s=self.duration_s)

    def __call__(self, x: Sequence[float] | None) -> float:
        try:
            scenario = self.incumbent() if x is None else self.scenario(x)
        except Exception:  # an invalid layout is the worst there is
            return SURVIVAL_PENALTY * 10
        return evaluate(scenario, self.objective)

    def incumbent(self) -> Scenario:
        """The base scenario itself (its docks and boat assignment), cut to `duration_s`."""
        base = Scenario.model_validate_json(self.base_json)
        return base if self.duration_s is None else base.model_copy(update={"duration_s": float(self.duration_s)})


def evaluate(scenario: Scenario, objective: str) -> float:
    """Simulate `scenario`; the DE value of its `objective` metric (+ SURVIVAL_PENALTY if the fleet failed)."""
    from rsv_engine.sim.simulation import Simulation

    try:
        summary = Simulation(scenario).run()
    except Exception:  # a numerically failing layout is the worst there is
        return SURVIVAL_PENALTY * 10
    m = summary["metrics"]
    value = m.get(objective)
    if value is None:
        return SURVIVAL_PENALTY * 10
    return OBJECTIVES[objective] * float(value) + (0.0 if m.get("survived") else SURVIVAL_PENALTY)


def unit_coords(base: Scenario, docks_xy: np.ndarray) -> np.ndarray:
    """The DE coordinates in [0, 1] of dock positions (K, 2) (the inverse of the objective's mapping)."""
    x0, y0, x1, y1 = _water(base).bounds
    xy = np.asarray(docks_xy, dtype=float).reshape(-1, 2)
    u = np.column_stack(((xy[:, 0] - x0) / max(x1 - x0, 1e-9), (xy[:, 1] - y0) / max(y1 - y0, 1e-9)))
    return np.clip(u, 0.0, 1.0).ravel()


@dataclass
class DockPlan:
    """The result: the best scenario, its objective value, the incumbent's, and the best per generation."""

    scenario: Scenario
    value: float
    baseline_value: float | None
    objective: str
    history: list[dict[str, float]] = field(default_factory=list)
    n_evaluations: int = 0
    wall_s: float = 0.0

    def metric(self, value: float | None) -> float | None:
        """An objective value back in the metric's units (None for a penalised layout)."""
        if value is None or value >= SURVIVAL_PENALTY:
            return None
        return OBJECTIVES[self.objective] * value

    def to_dict(self) -> dict[str, Any]:
        return {
            "objective": self.objective, "best": self.metric(self.value), "baseline": self.metric(self.baseline_value),
            "best_value": self.value, "baseline_value": self.baseline_value, "history": self.history,
            "n_evaluations": self.n_evaluations, "wall_s": round(self.wall_s, 3),
            "docks": [list(s.position) for s in self.scenario.stations], "n_vehicles": len(self.scenario.vehicles),
        }


def plan_docks(
    base: Scenario, *, k: int, objective: Objective = "availability", fleet: tuple[int, int] | None = None,
    duration_s: float | None = None, maxiter: int = 10, popsize: int = 5, seed: int = 0,
    workers: Callable[[Callable[[Any], float], Iterable[Any]], Iterable[float]] | int = 1,
    on_generation: Callable[[dict[str, float]], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> DockPlan:
    """Search K dock positions (and the fleet size in `fleet`, inclusive) with differential evolution.

    `workers` is DE's: a map-like callable evaluating a generation in parallel (e.g. `dask_map(client)`), or an
    int for a local process pool. Budget: (maxiter + 1) * popsize * n_parameters simulations of `duration_s`.
    """
    from scipy.optimize import differential_evolution

    if objective not in OBJECTIVES:
        raise ValueError(f"objective: one of {', '.join(OBJECTIVES)}")
    if k < 1:
        raise ValueError("docks: at least 1")
    t0 = time.perf_counter()
    fn = DockObjective(base.model_dump_json(), k, objective, fleet, duration_s)
    bounds = [(0.0, 1.0)] * (2 * k)
    integrality = [False] * (2 * k)
    if fleet is not None:
        bounds.append((float(fleet[0]), float(fleet[1])))
        integrality.append(True)
    # The incumbent (the base's own docks, when it has K of them) seeds the population.
    x0 = None
    if len(base.stations) == k:
        x0 = unit_coords(base, np.array([s.position for s in base.stations]))
        if fleet is not None:
            x0 = np.append(x0, float(min(max(len(base.vehicles), fleet[0]), fleet[1])))
    history: list[dict[str, float]] = []
    n_eval = [0]

    def counted(f, xs):
        xs = list(xs)
        n_eval[0] += len(xs)
        return list(workers(f, xs)) if callable(workers) else [f(x) for x in xs]

    def callback(intermediate_result: Any) -> bool:
        entry = {"generation": len(history), "best_value": float(intermediate_result.fun),
                 "evaluations": n_eval[0], "wall_s": round(time.perf_counter() - t0, 3)}
        history.append(entry)
        if on_generation is not None:
            on_generation(entry)
        return bool(should_stop is not None and should_stop())  # True halts DE

    res = differential_evolution(
        fn, bounds, maxiter=maxiter, popsize=popsize, seed=seed, polish=False, updating="deferred",
        workers=counted if callable(workers) else workers, x0=x0, init="latinhypercube",
        integrality=integrality if fleet is not None else None, callback=callback, tol=0.0,
    )
    # The base scenario as it is (its own boat assignment) is the baseline, and the answer if nothing beat it.
    baseline = float(counted(fn, [None])[0]) if len(base.stations) == k else None
    best, best_v = fn.scenario(res.x), float(res.fun)
    if baseline is not None and baseline <= best_v:
        best, best_v = fn.incumbent(), baseline
    return DockPlan(scenario=best.model_copy(update={"duration_s": base.duration_s}),
                    value=best_v, baseline_value=baseline, objective=objective, history=history,
                    n_evaluations=n_eval[0], wall_s=time.perf_counter() - t0)


def dask_map(client: Any) -> Callable[[Callable[[Any], float], Iterable[Any]], list[float]]:
    """DE's `workers=` map on a Dask cluster."""

    def map_(f: Callable[[Any], float], xs: Iterable[Any]) -> list[float]:
        futures = client.map(f, [None if x is None else np.asarray(x) for x in xs], pure=False)
        return [float(v) for v in client.gather(futures)]

    return map_


def plot_convergence(plan: DockPlan, path: Path) -> Path:
    """Best objective per generation (in the metric's units), with the incumbent's as a line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    gens = [h["generation"] for h in plan.history]
    vals = [plan.metric(h["best_value"]) for h in plan.history]
    ax.plot(gens, [np.nan if v is None else v for v in vals], "-o", label="best layout so far")
    base = plan.metric(plan.baseline_value)
    if base is not None:
        ax.axhline(base, color="C3", ls="--", label="the base scenario's docks")
    ax.set_xlabel("generation")
    ax.set_ylabel(plan.objective)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
