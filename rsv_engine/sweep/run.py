"""Sweeps: a base scenario + axes over scenario fields -> validated runs, executed on a pool, one tidy table.

A sweep file (JSON) is a `SweepSpec`:

    {"name": "fleet-vs-gain", "base": {"preset": "paper"}, "set": {"duration_s": 120.0},
     "axes": [{"path": "vehicles.count", "values": [4, 6, 8]},
              {"path": "gains.barrier.alpha_per_s", "low": 0.2, "high": 1.0, "num": 3}],
     "mode": "grid"}

Paths are dotted with list indices (`stations.0.position`, `disturbance.surge_n.terms.0.amplitude`) and `*`
for every element (`vehicles.*.energy_mv`); `vehicles.count` resizes the fleet, placing added boats in the
water. Every generated scenario is validated before anything runs (`SweepError` names the axis). A run is keyed
by a hash of its scenario and the engine version, so a sweep re-started on the same directory skips the runs
already finished.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import itertools
import json
import math
import os
import queue
import tempfile
import time
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from rsv_engine.mission.scenario import Scenario
from rsv_engine.sim.fingerprint import engine_version

__all__ = [
    "MAX_AXES",
    "MAX_RUNS",
    "METRIC_COLUMNS",
    "AxisSpec",
    "BaseSpec",
    "SweepError",
    "SweepPoint",
    "SweepSpec",
    "apply_path",
    "engine_version",
    "expand",
    "load_sweep",
    "place_fleet",
    "resolve_base",
    "result_rows",
    "run_key",
    "run_point",
    "run_sweep",
    "write_table",
]

MAX_AXES = 8
MAX_RUNS = 10_000
COUNT_PATH = "vehicles.count"
FLEET_MARGIN_M = 1.0  # added boats start this far inside the clearance line
LogPolicy = Literal["none", "failed", "all"]
# Scalar metrics (summary["metrics"]) that become table columns, in this order.
METRIC_COLUMNS = (
    "availability", "coverage_fraction", "h_mean_rel", "h_p95_rel", "charge_cycles_per_boat", "min_energy_mv",
    "energy_margin_mv", "min_barrier_h_mv", "time_to_first_coverage_s", "survived", "min_separation_m",
    "max_outside_m",
)

class SweepError(ValueError):
    """An invalid sweep: `field` is the dotted location (e.g. `axes.1.values`) and `message` says why."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}" if field else message)
        self.field = field
        self.message = message


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class BaseSpec(_Model):
    """Where the base scenario comes from: exactly one of a preset, a file, a saved plan, an inline scenario."""

    preset: str | None = None
    file: str | None = Field(None, description="scenario JSON path (relative to the sweep file)")
    plan: str | None = Field(None, description="id of a plan saved in the service (/api/scenarios/{id})")
    scenario: dict[str, Any] | None = None

    @model_validator(mode="after")
    def _exactly_one(self) -> BaseSpec:
        given = [k for k in ("preset", "file", "plan", "scenario") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError("give exactly one of preset, file, plan, scenario")
        return self


class AxisSpec(_Model):
    """One swept quantity: explicit `values`, or a range `low`..`high` (`num` points on a grid)."""

    path: Annotated[str, Field(min_length=1, max_length=200, pattern=r"^[A-Za-z0-9_*]+(\.[A-Za-z0-9_*]+)*$")]
    name: Annotated[str, Field(min_length=1, max_length=64)] | None = Field(None, description="column name")
    values: list[Any] | None = Field(None, min_length=1, max_length=MAX_RUNS)
    low: float | None = None
    high: float | None = None
    num: Annotated[int, Field(ge=1, le=MAX_RUNS)] | None = Field(None, description="grid points over low..high")
    scale: Literal["linear", "log"] = "linear"
    integer: bool = Field(False, description="round range values to integers (fleet size, seeds)")

    @model_validator(mode="after")
    def _values_or_range(self) -> AxisSpec:
        if (self.values is None) == (self.low is None or self.high is None):
            raise ValueError("give either values or both low and high")
        if self.values is None:
            assert self.low is not None and self.high is not None
            if self.high < self.low:
                raise ValueError("high must be >= low")
            if self.scale == "log" and self.low <= 0:
                raise ValueError("a log scale needs low > 0")
        if self.path == COUNT_PATH or self.path.startswith(COUNT_PATH + "."):
            vals = self.values if self.values is not None else [self.low, self.high]
            if any(isinstance(v, bool) or not isinstance(v, int | float) or v < 1 or v != int(v) for v in vals):
                raise ValueError("vehicles.count takes whole numbers >= 1")
        return self

    @property
    def column(self) -> str:
        return self.name or self.path

    def grid(self) -> list[Any]:
        """The values of this axis on a full grid."""
        if self.values is not None:
            return list(self.values)
        if self.num is None:
            raise SweepError("num", "a range axis needs num on a grid (or use values)")
        return [self._from_unit(u) for u in (np.linspace(0.0, 1.0, self.num) if self.num > 1 else [0.0])]

    def sample(self, u: float) -> Any:
        """The value at u in [0, 1) (a quantile of the axis)."""
        if self.values is not None:
            return self.values[min(int(u * len(self.values)), len(self.values) - 1)]
        return self._from_unit(u)

    def _from_unit(self, u: float) -> Any:
        lo, hi = float(self.low), float(self.high)  # type: ignore[arg-type]
        x = lo * (hi / lo) ** u if self.scale == "log" else lo + u * (hi - lo)
        # 12 significant digits: linspace's 0.9000000000000001 is 0.9 in the table and in the run key.
        return int(round(x)) if self.integer or self.path == COUNT_PATH else float(f"{x:.12g}")


class SweepSpec(_Model):
    """A sweep: the base scenario, fixed overrides, the axes and how to combine them."""

    name: Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_. -]+$")] = "sweep"
    base: BaseSpec
    set: dict[str, Any] = Field(default_factory=dict, description="path -> value applied to every run")
    axes: list[AxisSpec] = Field(min_length=1, max_length=MAX_AXES)
    mode: Literal["grid", "random", "lhs"] = "grid"
    samples: Annotated[int, Field(ge=1, le=MAX_RUNS)] | None = Field(None, description="runs (random / lhs)")
    seed: Annotated[int, Field(ge=0, lt=2**32)] = 0

    @model_validator(mode="after")
    def _mode_fits(self) -> SweepSpec:
        if self.mode != "grid" and self.samples is None:
            raise ValueError("samples: needed for mode random / lhs")
        if self.mode == "grid" and self.samples is not None:
            raise ValueError("samples: only for mode random / lhs (a grid has the product of the axes)")
        cols = [a.column for a in self.axes]
        if len(set(cols)) != len(cols):
            raise ValueError("axes: two axes have the same column name (set name)")
        return self


@dataclass(frozen=True)
class SweepPoint:
    """One run of a sweep: its index, axis values (by column), scenario and key."""

    index: int
    values: dict[str, Any]
    scenario: Scenario
    key: str

    @property
    def scenario_json(self) -> str:
        return self.scenario.model_dump_json()


# --- loading and resolving ------------------------------------------------------------------------------


def load_sweep(path: str | Path) -> SweepSpec:
    """A sweep file; SweepError naming the field."""
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise SweepError("", f"{path}: cannot read ({exc.strerror})") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SweepError("", f"{path}: not a JSON file ({exc})") from None
    return parse_sweep(data)


def parse_sweep(data: Any) -> SweepSpec:
    """Validate a sweep dict; SweepError naming the first invalid field."""
    try:
        return SweepSpec.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(p) for p in err["loc"])
        raise SweepError(loc, err["msg"].removeprefix("Value error, ")) from None


def resolve_base(
    spec: SweepSpec, *, base_dir: Path | None = None, plan_loader: Callable[[str], dict[str, Any]] | None = None
) -> Scenario:
    """The base scenario of `spec` (a saved plan needs `plan_loader`, which the service or --server provides)."""
    from rsv_engine.mission.presets import get_preset

    b = spec.base
    try:
        if b.preset is not None:
            try:
                return get_preset(b.preset)
            except KeyError as exc:
                raise SweepError("base.preset", str(exc.args[0])) from None
        if b.file is not None:
            p = Path(b.file)
            if not p.is_absolute() and base_dir is not None:
                p = base_dir / p
            try:
                return Scenario.model_validate_json(p.read_bytes())
            except OSError as exc:
                raise SweepError("base.file", f"{b.file}: cannot read ({exc.strerror})") from None
        if b.plan is not None:
            if plan_loader is None:
                raise SweepError("base.plan", "a saved plan is only known to the service (use --server URL)")
            return Scenario.model_validate(plan_loader(b.plan))
        return Scenario.model_validate(b.scenario)
    except ValidationError as exc:
        where = next(k for k in ("preset", "file", "plan", "scenario") if getattr(b, k) is not None)
        raise SweepError(f"base.{where}", f"invalid scenario: {_first_error(exc)}") from None


def _first_error(exc: ValidationError) -> str:
    err = exc.errors()[0]
    loc = ".".join(str(p) for p in err["loc"])
    msg = err["msg"].removeprefix("Value error, ")
    return f"{loc}: {msg}" if loc else msg


# --- paths ----------------------------------------------------------------------------------------------


def apply_path(data: dict[str, Any], path: str, value: Any) -> None:
    """Set `value` at dotted `path` in the scenario dict `data` (in place); `*` sets every list element."""
    parts = path.split(".")

    def walk(node: Any, k: int, where: str) -> None:
        part = parts[k]
        last = k == len(parts) - 1
        if isinstance(node, list):
            if part == "*":
                idxs = range(len(node))
            elif part.isdigit() and int(part) < len(node):
                idxs = range(int(part), int(part) + 1)
            else:
                raise KeyError(f"{where}: no element {part} (the list has {len(node)})")
            for i in idxs:
                if last:
                    node[i] = copy.deepcopy(value)
                else:
                    walk(node[i], k + 1, f"{where}.{i}")
        elif isinstance(node, dict):
            if part == "*":
                raise KeyError(f"{where}: '*' applies to lists only")
            if last:
                node[part] = copy.deepcopy(value)
            else:
                if part not in node or node[part] is None:
                    raise KeyError(f"{where}.{part}: no such field")
                walk(node[part], k + 1, f"{where}.{part}" if where else part)
        else:
            raise KeyError(f"{where}: is a value, not an object or list")

    walk(data, 0, "")


def place_fleet(data: dict[str, Any], count: int) -> None:
    """Resize the fleet of the scenario dict `data` to `count` boats (in place).

    The first boats keep their specification; added boats copy boat (j mod N0) (heading, energy), charge at
    station (j mod S) and start in the water at least the clearance + 1 m from land, each as far as possible
    from the boats already placed (greedy farthest point over a seeded Halton set: deterministic).
    """
    import shapely
    from scipy.stats import qmc

    base = data["vehicles"]
    if count <= len(base):
        data["vehicles"] = base[:count]
        return
    sc = Scenario.model_validate(data)
    water = sc.polygon().buffer(-(sc.clearance_m + FLEET_MARGIN_M))
    if water.is_empty:
        raise ValueError("vehicles.count: no water left inside the clearance to place boats")
    x0, y0, x1, y1 = water.bounds
    cand = qmc.Halton(d=2, scramble=True, seed=0).random(max(1024, 8 * count))
    cand = np.column_stack((x0 + cand[:, 0] * (x1 - x0), y0 + cand[:, 1] * (y1 - y0)))
    cand = cand[shapely.contains_xy(water, cand[:, 0], cand[:, 1])]
    placed = np.array([v["position"] for v in base], dtype=float)
    d = np.min(np.linalg.norm(cand[:, None, :] - placed[None, :, :], axis=2), axis=1)
    ids = {v["id"] for v in base}
    stations = [s["id"] for s in data["stations"]]
    vehicles = list(base)
    for j in range(len(base), count):
        if cand.shape[0] == 0:
            raise ValueError("vehicles.count: no candidate position in the water")
        k = int(np.argmax(d))
        p = cand[k]
        d = np.minimum(d, np.linalg.norm(cand - p, axis=1))
        vid = f"v{j + 1}"
        while vid in ids:
            vid += "_"
        ids.add(vid)
        t = base[j % len(base)]
        vehicles.append({**copy.deepcopy(t), "id": vid, "position": [float(p[0]), float(p[1])],
                         "station": stations[j % len(stations)]})
    data["vehicles"] = vehicles


# --- keys -----------------------------------------------------------------------------------------------


def run_key(scenario: Scenario) -> str:
    """Hash of the scenario (canonical JSON) and the engine version: a run's identity for resuming."""
    text = json.dumps(scenario.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(f"{engine_version()}\n{text}".encode()).hexdigest()[:20]


# --- expansion ------------------------------------------------------------------------------------------


def _combos(spec: SweepSpec) -> list[list[Any]]:
    if spec.mode == "grid":
        grids = []
        for i, a in enumerate(spec.axes):
            try:
                grids.append(a.grid())
            except SweepError as exc:
                raise SweepError(f"axes.{i}.{exc.field}", exc.message) from None
        n = math.prod(len(g) for g in grids)
        if n > MAX_RUNS:
            raise SweepError("axes", f"the grid has {n} runs, at most {MAX_RUNS}")
        return [list(c) for c in itertools.product(*grids)]
    from scipy.stats import qmc

    assert spec.samples is not None
    d = len(spec.axes)
    if spec.mode == "lhs":
        u = qmc.LatinHypercube(d=d, seed=spec.seed).random(spec.samples)
    else:
        u = np.random.default_rng(spec.seed).random((spec.samples, d))
    return [[a.sample(float(u[k, i])) for i, a in enumerate(spec.axes)] for k in range(spec.samples)]


def _apply(data: dict[str, Any], axis_path: str, value: Any) -> None:
    if axis_path == COUNT_PATH:
        place_fleet(data, int(value))
    else:
        apply_path(data, axis_path, value)


def _build(base: dict[str, Any], fixed: list[tuple[str, str, Any]], axes: list[tuple[str, str, Any]]) -> Scenario:
    """Apply overrides then axes (fleet size first: later axes may address the new boats); validate."""
    data = copy.deepcopy(base)
    ordered = [*fixed, *sorted(axes, key=lambda t: t[1] != COUNT_PATH)]
    for where, path, value in ordered:
        try:
            _apply(data, path, value)
        except (KeyError, ValueError) as exc:
            msg = exc.args[0] if exc.args else str(exc)
            raise SweepError(where, f"{path} = {json.dumps(value)}: {msg}") from None
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        # Blame the axis that introduced the error: re-validate after each one in turn.
        blamed = ordered[-1]
        trial = copy.deepcopy(base)
        for entry in ordered:
            _apply(trial, entry[1], entry[2])
            try:
                Scenario.model_validate(trial)
            except ValidationError:
                blamed = entry
                break
        where, path, value = blamed
        msg = f"{path} = {json.dumps(value)} gives an invalid scenario: {_first_error(exc)}"
        raise SweepError(where, msg) from None


def expand(spec: SweepSpec, base: Scenario, *, check: Callable[[Scenario], None] | None = None) -> list[SweepPoint]:
    """Every run of `spec` over `base`, validated (SweepError naming the axis); `check` adds limits."""
    base_data = base.model_dump(mode="json")
    fixed = [(f"set.{p}", p, v) for p, v in spec.set.items()]
    seed_axes = [i for i, a in enumerate(spec.axes) if a.path == "seed"]
    points: list[SweepPoint] = []
    for k, combo in enumerate(_combos(spec)):
        axes = [(f"axes.{i}", a.path, v) for i, (a, v) in enumerate(zip(spec.axes, combo, strict=True))]
        sc = _build(base_data, fixed, axes)
        if seed_axes and not sc.disturbance.random_phase:  # as `rsv run --seed` refuses it
            raise SweepError(f"axes.{seed_axes[0]}.path", "seed changes nothing: this scenario has nothing random "
                             "(set disturbance.random_phase to true, the only random element of a run)")
        if check is not None:
            try:
                check(sc)
            except ValueError as exc:
                raise SweepError(axes[-1][0] if axes else "base", str(exc)) from None
        values = {a.column: v for a, v in zip(spec.axes, combo, strict=True)}
        points.append(SweepPoint(index=k, values=values, scenario=sc, key=run_key(sc)))
    return points


# --- one run (on a worker) ------------------------------------------------------------------------------


def _simulate(scenario: Scenario, *, record: bool) -> tuple[dict[str, Any] | None, str | None, bytes | None]:
    """(summary, error traceback or None, MCAP bytes if recorded)."""
    from rsv_engine.sim.simulation import Simulation

    with tempfile.TemporaryDirectory(prefix="rsv-sweep-") as tmp:
        recorder = None
        if record:
            from rsv_engine.log.recorder import McapRecorder

            recorder = McapRecorder(Path(tmp) / "run.mcap")
        sim = Simulation(scenario, observers=[] if recorder is None else [recorder])
        error = None
        summary = None
        try:
            sim.run()
            summary = sim.finish()
        except Exception:
            error = traceback.format_exc(limit=8)
            with contextlib.suppress(Exception):
                summary = sim.summary()  # the metrics over the time reached
        finally:
            if recorder is not None:
                with contextlib.suppress(Exception):
                    recorder.close()
        log = (Path(tmp) / "run.mcap").read_bytes() if record and (Path(tmp) / "run.mcap").exists() else None
    return summary, error, log


def run_point(scenario_json: str, logs: LogPolicy = "failed") -> dict[str, Any]:
    """Worker entry point: simulate one scenario. A failed run with logs='failed' is run again with the
    recorder (the engine is deterministic), so successful runs pay nothing for their log."""
    t0 = time.perf_counter()
    scenario = Scenario.model_validate_json(scenario_json)
    summary, error, log = _simulate(scenario, record=logs == "all")
    if error is not None and logs == "failed":
        _, _, log = _simulate(scenario, record=True)
    return {
        "status": "failed" if error else "ok",
        "summary": summary,
        "error": error,
        "wall_s": time.perf_counter() - t0,
        "sim_wall_s": None if summary is None else summary.get("wall_time_s"),
        "log": log,
        "worker": f"{os.uname().nodename}:{os.getpid()}",
    }


# --- the sweep loop -------------------------------------------------------------------------------------


def _write_json(path: Path, obj: Any) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def run_dir(out: Path, point: SweepPoint) -> Path:
    return out / "runs" / point.key


def _store(out: Path, point: SweepPoint, res: dict[str, Any], logs: LogPolicy) -> dict[str, Any]:
    d = run_dir(out, point)
    d.mkdir(parents=True, exist_ok=True)
    _write_json(d / "scenario.json", point.scenario.model_dump(mode="json"))
    if res.get("summary") is not None:
        _write_json(d / "summary.json", res["summary"])
    if res.get("error"):
        (d / "error.txt").write_text(res["error"], encoding="utf-8")
    if res.get("log") is not None and (logs == "all" or (logs == "failed" and res["status"] != "ok")):
        tmp = d / "run.mcap.tmp"
        tmp.write_bytes(res["log"])
        os.replace(tmp, d / "run.mcap")
    record = {k: v for k, v in res.items() if k not in ("summary", "log")}
    record |= {"key": point.key, "index": point.index, "values": point.values,
               "metrics": (res.get("summary") or {}).get("metrics")}
    _write_json(d / "result.json", record)  # last: its presence means the run is finished
    return record


def finished(out: Path, point: SweepPoint) -> dict[str, Any] | None:
    """The stored result of `point` if it finished before (ok or failed), else None."""
    try:
        return json.loads((run_dir(out, point) / "result.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _submit(pool: Any, fn: Callable[..., Any], *args: Any, key: str) -> Any:
    try:
        from distributed import Client
    except ImportError:  # pragma: no cover - a dependency
        Client = ()  # type: ignore[misc,assignment]  # noqa: N806 - isinstance(x, ()) is False: no dask pool
    if isinstance(pool, Client):
        return pool.submit(fn, *args, key=key, pure=False)
    return pool.submit(fn, *args)


@dataclass
class SweepProgress:
    total: int
    done: int = 0
    failed: int = 0
    skipped: int = 0
    started_s: float = field(default_factory=time.monotonic)

    def eta_s(self) -> float | None:
        ran = self.done - self.skipped
        if ran <= 0:
            return None
        rate = ran / max(time.monotonic() - self.started_s, 1e-9)
        return (self.total - self.done) / rate


def run_sweep(
    points: list[SweepPoint], out: Path, *, pool: Any, logs: LogPolicy = "failed",
    on_result: Callable[[SweepProgress, dict[str, Any]], None] | None = None,
    should_stop: Callable[[], bool] | None = None, poll_s: float = 0.2,
) -> list[dict[str, Any]]:
    """Run the points not finished in `out` on `pool` (a dask Client or a concurrent.futures executor).

    Results are stored as they arrive (runs/KEY/result.json last), so killing the sweep loses only the runs in
    flight. Returns the result records of every point, in point order (None-status 'cancelled' if stopped).
    """
    out.mkdir(parents=True, exist_ok=True)
    prog = SweepProgress(total=len(points))
    records: dict[int, dict[str, Any]] = {}
    todo = []
    for p in points:
        rec = finished(out, p)
        if rec is not None:
            records[p.index] = rec
            prog.done += 1
            prog.skipped += 1
            prog.failed += rec.get("status") != "ok"
        else:
            todo.append(p)
    if on_result is not None and prog.skipped:
        on_result(prog, {})
    done_q: queue.Queue[tuple[SweepPoint, Any]] = queue.Queue()
    futures: dict[int, Any] = {}
    for p in todo:
        fut = _submit(pool, run_point, p.scenario_json, logs, key=f"rsv-run-{p.key}-{p.index}")
        futures[p.index] = fut
        fut.add_done_callback(lambda f, p=p: done_q.put((p, f)))
    by_index = {p.index: p for p in points}
    try:
        while futures:
            if should_stop is not None and should_stop():
                break
            try:
                p, fut = done_q.get(timeout=poll_s)
            except queue.Empty:
                continue
            if futures.pop(p.index, None) is None:
                continue
            try:
                res = fut.result()
            except Exception as exc:  # the worker died or the task could not run
                if getattr(fut, "cancelled", lambda: False)():
                    continue
                res = {"status": "failed", "summary": None, "log": None, "wall_s": None,
                       "error": f"{type(exc).__name__}: {exc}"}
            rec = _store(out, p, res, logs)
            records[p.index] = rec
            prog.done += 1
            prog.failed += rec["status"] != "ok"
            if on_result is not None:
                on_result(prog, rec)
    finally:
        for fut in futures.values():
            with contextlib.suppress(Exception):
                fut.cancel()
    return [records.get(i) or {"key": by_index[i].key, "index": i, "values": by_index[i].values,
                               "status": "cancelled", "metrics": None}
            for i in sorted(by_index)]


# --- the table ------------------------------------------------------------------------------------------


def _cell(v: Any) -> Any:
    return v if v is None or isinstance(v, bool | int | float | str) else json.dumps(v)


def result_rows(points: Iterable[SweepPoint], records: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """The tidy table: a row per run with the axis values, the scalar metrics and the status."""
    rows = []
    for p, rec in zip(points, records, strict=True):
        m = rec.get("metrics") or {}
        row: dict[str, Any] = {"index": p.index, "key": p.key, "status": rec.get("status", "pending")}
        row |= {col: _cell(v) for col, v in p.values.items()}
        row["n_vehicles"] = len(p.scenario.vehicles)
        row["n_stations"] = len(p.scenario.stations)
        row |= {k: m.get(k) for k in METRIC_COLUMNS}
        row["wall_s"] = None if rec.get("wall_s") is None else round(float(rec["wall_s"]), 4)
        err = rec.get("error")
        row["error"] = None if not err else err.strip().splitlines()[-1][:300]
        rows.append(row)
    return rows


def write_table(rows: list[dict[str, Any]], out: Path) -> tuple[Path, Path]:
    """results.parquet and results.csv in `out`."""
    import pyarrow as pa
    import pyarrow.csv as pcsv
    import pyarrow.parquet as pq

    cols: dict[str, list[Any]] = {k: [r.get(k) for r in rows] for k in (rows[0] if rows else {})}
    # A column of mixed numbers (ints and floats) is float; anything else mixed becomes text.
    arrays = {}
    for k, vals in cols.items():
        kinds = {type(v) for v in vals if v is not None}
        if kinds <= {int, float} and float in kinds:
            vals = [None if v is None else float(v) for v in vals]
        elif len(kinds) > 1:
            vals = [None if v is None else str(v) for v in vals]
        arrays[k] = pa.array(vals)
    table = pa.table(arrays)
    pq.write_table(table, out / "results.parquet")
    pcsv.write_csv(table, out / "results.csv")
    return out / "results.parquet", out / "results.csv"
