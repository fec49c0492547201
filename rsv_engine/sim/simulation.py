"""Simulation: steps the whole controller stack and the plant for all vehicles, records events and invariants."""

from __future__ import annotations

import bisect
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple

import numpy as np
import numpy.typing as npt
import shapely
from scipy.spatial import cKDTree

from rsv_engine._math import rownorm, sig, wrap
from rsv_engine.control import barrier as _barrier
from rsv_engine.control.differentiator import td_exponents, td_rates
from rsv_engine.control.guidance import DirtyDerivative, nominal_velocity, saturate_norm
from rsv_engine.control.kinetics import control_exponents, kinetic_law
from rsv_engine.control.modes import Mode, next_modes
from rsv_engine.control.observer import eso_exponents, eso_rates
from rsv_engine.control.yaw import course_command, yaw_rate_command
from rsv_engine.coverage.cvt import Partition, partition
from rsv_engine.mission.edits import ParamEdit, apply_edit
from rsv_engine.mission.scenario import Scenario
from rsv_engine.plant.battery import energy_rate, inside_station
from rsv_engine.plant.disturbance import Disturbance
from rsv_engine.plant.vessel import VesselParams, course, hidden_forces
from rsv_engine.sim.metrics import PersistenceMetrics
from rsv_engine.sim.state import (
    CMD_DOT,
    CMD_HAT,
    ENERGY,
    ERR_ESO,
    ERR_TD,
    ERR_TRACK,
    F_BETA,
    F_H,
    F_H_EN,
    F_PSI,
    F_PSI_B,
    F_RC,
    F_SPEED,
    F_TARGET_X,
    F_TARGET_Y,
    F_TAU_R,
    F_TAU_U,
    F_U,
    F_UC,
    F_V,
    FLEET_Z_ROWS,
    G_HAT,
    GR_HAT,
    GU_HAT,
    H_B_CAP,
    H_E_DOT,
    H_H,
    H_H_EN,
    H_PSI,
    H_SURGE_CAP,
    MEAS_HAT,
    N_FLEET_ROWS,
    N_STATES,
    O_H,
    O_H_EN,
    O_RC,
    O_TAU_R,
    O_TAU_U,
    O_UC,
    PSI_B,
    R_HAT,
    RC_HAT,
    SURGE,
    SWAY,
    U_HAT,
    UC_HAT,
    YAW_RATE,
    X,
    Y,
)
from rsv_engine.world.density import build_density
from rsv_engine.world.docks import Docks
from rsv_engine.world.traffic import Traffic, clear_lanes
from rsv_engine.world.water import Water

__all__ = ["Event", "FleetState", "SimObserver", "SimObserverBase", "Simulation", "SimulationError"]

FloatArray = npt.NDArray[np.float64]


ESO_SETTLE_S = 20.0  # ESO error is monitored after this time (fixed-time bound of Lemma 2, with margin)
MONITOR_EVERY_STEPS = 10  # ESO truth and distance-outside checks run at 10 Hz of sim time
# Invariant tolerances (summary `violations`): depth on land, separation below d_safe, energy margin.
MAX_OUTSIDE_TOL_M = 0.1
SEPARATION_TOL_M = 0.1
MIN_H_EN_TOL_MV = -1.0
MAX_VIOLATIONS = 1000  # entries kept in the summary (one per episode of a (vehicle, kind))
# Hysteresis of the "optimal coverage" events: achieved when every |p - target| <= tolerance, lost only when
# one exceeds (1 + margin) x tolerance (or the active set changes). Each CVT update moves the targets by a few
# cm, which made the event toggle every 0.1 s near the threshold; 25 % is ~10x the jumps of the paper run.
COVERAGE_LOST_MARGIN = 0.25


def _finite_or_none(a: FloatArray) -> list[Any]:
    return np.where(np.isfinite(a), a, None).tolist()  # type: ignore[call-overload]  # None: an object array


class _Pre(NamedTuple):
    """What the discrete part of a step hands to its continuous part; arrays (N,) unless noted."""

    p: FloatArray  # (N, 2)
    energy: FloatArray
    beta: FloatArray
    psi: FloatArray
    e_dot: FloatArray
    h_en: FloatArray
    n_grad: FloatArray  # (N, 2)
    h: FloatArray


def complete_fleet_columns(cols: FloatArray) -> FloatArray:
    """Fill rows psi_b (wrapped), psi, beta and U of `Simulation.fleet_columns(derived=False)` arrays
    (..., 24, N) in place, from the raw psi_b, u and v rows (as `state()` computes them)."""
    beta, U = course(cols[..., F_U, :], cols[..., F_V, :])
    cols[..., F_PSI, :] = wrap(cols[..., F_PSI_B, :] + beta)
    cols[..., F_PSI_B, :] = wrap(cols[..., F_PSI_B, :])
    cols[..., F_BETA, :] = beta
    cols[..., F_SPEED, :] = U
    return cols


class SimulationError(RuntimeError):
    """The closed loop failed numerically (a non-finite state); the run cannot continue."""


@dataclass(frozen=True)
class Event:
    """A mode transition, a coverage change or an alert."""

    t_s: float
    kind: Literal["mode", "coverage_achieved", "coverage_lost", "alert", "queued", "dequeued", "called", "blocked",
                  "yield", "clear"]
    vehicle: str | None = None
    from_mode: str | None = None
    to_mode: str | None = None
    energy_mv: float | None = None
    message: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {
            "t_s": self.t_s, "kind": self.kind, "vehicle": self.vehicle, "from": self.from_mode,
            "to": self.to_mode, "energy_mv": self.energy_mv, "message": self.message,
        }


@dataclass(frozen=True)
class FleetState:
    """Snapshot of every vehicle; all arrays have shape (N,) unless noted."""

    t_s: float
    ids: tuple[str, ...]
    modes: tuple[str, ...]
    x: FloatArray
    y: FloatArray
    psi_b: FloatArray  # body heading, wrapped [rad]
    psi: FloatArray  # course angle psi_b + beta [rad]
    beta: FloatArray
    u: FloatArray
    v: FloatArray
    r: FloatArray
    U: FloatArray  # total speed [m/s]
    E: FloatArray  # battery [mV]
    h_en: FloatArray  # energy barrier [mV]
    h: FloatArray  # min(h_en, h_cn) [mV]
    target: FloatArray  # (N, 2)
    station: FloatArray  # (N, 2)
    station_radius: FloatArray
    tau_u: FloatArray  # [N]
    tau_r: FloatArray  # [N m]
    U_c: FloatArray
    r_c: FloatArray
    U_c_hat: FloatArray
    r_c_hat: FloatArray
    U_hat: FloatArray
    g_u_hat: FloatArray
    r_hat: FloatArray
    g_r_hat: FloatArray

    def to_records(self) -> list[dict[str, Any]]:
        """JSON-ready list of per-vehicle dicts."""
        cols = {
            k: getattr(self, k).tolist()
            for k in ("x", "y", "psi_b", "psi", "u", "v", "r", "U", "E", "h_en", "tau_u", "tau_r", "U_c",
                      "r_c", "U_hat", "g_u_hat", "r_hat", "g_r_hat")
        }
        target = self.target.tolist()
        return [
            {"id": vid, "mode": self.modes[i], "target": target[i], **{k: c[i] for k, c in cols.items()}}
            for i, vid in enumerate(self.ids)
        ]


class SimObserver:
    """Protocol of simulation observers (recorder, stream publisher); every hook runs on the sim thread."""

    def on_start(self, sim: Simulation) -> None: ...
    def on_step(self, sim: Simulation) -> None: ...
    def on_coverage(self, sim: Simulation, partition: Partition) -> None: ...
    def on_event(self, sim: Simulation, event: Event) -> None: ...
    def on_edit(self, sim: Simulation, record: dict[str, Any]) -> None: ...
    def on_finish(self, sim: Simulation, summary: dict[str, Any]) -> None: ...

    def steps_until_due(self, sim: Simulation) -> int:
        """Steps the compiled engine may take before this observer's next `on_step` (>= 1; 1: every step).

        `on_step` is then called once, after the last of them. Observers that sample at a rate override it.
        """
        return 1

    # Fleet samples without stopping the compiled kernel. An observer that defines `sample_steps` gets, before
    # each `on_step`, the `fleet_columns(derived=False)` of every step it asked for that was done:
    #   sample_steps(sim, until: int) -> Sequence[int]: the step indices in (sim.step_index, until] it wants,
    #       ascending; a pure function of its state (steps the engine did not reach are asked again later);
    #   on_samples(sim, steps: list[int], cols (K, 24, N), modes (N,)): those done, in order. Modes, targets,
    #       the partition and the scenario do not change between the samples of one call.
    # With the numpy engine the samples are the same arrays, taken after each step.


SimObserverBase = SimObserver


class Simulation:
    """The closed loop of the paper for N vehicles: CVT -> energy-aware guidance + QP -> yaw guidance ->
    tracking differentiators -> fixed-time ESOs -> fixed-time kinetic laws -> RK4 plant.

    Deterministic for a given scenario (and seed). Live edits are validated on submission and applied at the
    start of the next step, so a replay that applies them at the same step indices reproduces the run.
    """

    def __init__(self, scenario: Scenario, *, observers: Sequence[SimObserver] = ()) -> None:
        self.scenario = scenario
        self.observers: list[SimObserver] = list(observers)
        self.ids = tuple(v.id for v in scenario.vehicles)
        n = self.n = len(self.ids)
        self.dt_s = scenario.dt_s
        self.step_index = 0
        self.events: list[Event] = []
        self.edits: list[dict[str, Any]] = []
        self.partition: Partition | None = None
        self.partition_ids: tuple[str, ...] = ()
        self._lock = threading.Lock()
        self._queued: list[tuple[ParamEdit, Scenario]] = []
        self._head = scenario  # the scenario after every edit submitted so far, applied or queued (under _lock)
        self._scheduled: dict[int, list[ParamEdit]] = {}
        self._started = False
        self._finished: dict[str, Any] | None = None
        self._failure: str | None = None
        # The run is a whole number of steps: Scenario validates duration_s as a multiple of dt_s, so the CLI
        # (`run`) and the service (loops on `step()` / `done`) both take exactly `steps_total` steps.
        self.steps_total = round(scenario.duration_s / scenario.dt_s)
        self._wall_s = 0.0
        self._cvt_every = max(1, round(1.0 / (scenario.cvt_rate_hz * scenario.dt_s)))
        self._rk_offsets = np.array([0.0, 0.5, 1.0]) * scenario.dt_s

        z = np.zeros((N_STATES, n))
        z[X] = [v.position[0] for v in scenario.vehicles]
        z[Y] = [v.position[1] for v in scenario.vehicles]
        z[PSI_B] = [v.heading_rad for v in scenario.vehicles]
        z[ENERGY] = [v.energy_mv for v in scenario.vehicles]
        self._z = z
        self._t_steps = 0
        self.modes = np.full(n, Mode.COVER, dtype=np.int8)
        self.active = np.ones(n, dtype=bool)
        self._region = scenario.polygon()
        shapely.prepare(self._region)
        self._geometry: tuple[object, ...] = ()
        self.disturbance = Disturbance.from_spec(scenario.disturbance, n, seed=scenario.seed)
        self.vessel = VesselParams.from_spec(scenario.vessel)
        self._configure(scenario)

        g = scenario.gains.guidance
        p0 = z[[X, Y]].T.copy()
        self._targets = p0.copy()
        self._pc_filter = DirtyDerivative(p0, g.centroid_tau_s)
        self._beta_filter = DirtyDerivative(np.zeros(n), g.derivative_tau_s, angular=True)
        self._psi_c = z[PSI_B].copy()
        self._psic_filter = DirtyDerivative(self._psi_c, g.derivative_tau_s, angular=True)
        self._covered = False
        self._coverage_starts: list[float] = []
        self._coverage_ends: list[float] = []
        self._alerted = np.zeros(n, dtype=bool)
        # Last guidance / control quantities, for snapshots.
        self._U_c = np.zeros(n)
        self._r_c = np.zeros(n)
        self._tau_u = np.zeros(n)
        self._tau_r = np.zeros(n)
        self._h_en = np.zeros(n)
        self._h = np.zeros(n)
        self._target_now = p0.copy()
        # Per-interval guidance inputs, refreshed at each CVT update / mode change (10 Hz) [reading]: the point
        # steered to, the anchor and offset of the energy reserve eps(p) = E_res + K_dis / v_ret max(|p - anchor|
        # + offset - d_ch, 0), and whether any vehicle may need a constraint beyond the energy one this interval
        # (the compiled step then hands the boats whose velocity violates one to SafetyFilter's QPs, or, for
        # a dock queue, defers to the numpy step); see _refresh_guidance. Convex water: anchor = station,
        # offset = 0, no extra constraint (the paper's step).
        self._goal = p0.copy()
        self._direct = np.ones(n, dtype=bool)
        self._eps_anchor = self._station.copy()
        self._eps_offset_m = np.zeros(n)
        self._extra_constraints_near = False
        self._dock_fallback = False  # a dock queue / full dock within reach: rows stay planned
        self._clear_until = -np.inf  # sim time before which the constraint plan needs no refresh
        self._q0 = np.zeros((n, 2))
        self._keep_clear = np.full(n, scenario.clearance_m)
        self._on_land = np.zeros(n, dtype=bool)
        self._safety_alerted: set[tuple[int, tuple[str, ...]]] = set()
        self._numpy_steps = 0  # steps taken by _continuous_phase (with engine "compiled": its fallbacks)
        self.paths: tuple[FloatArray, ...] = ()
        if not self.water.convex:
            home = self.water.route(p0, self._station)
            self._eps_anchor, self._eps_offset_m = home.anchor, home.offset_m
        # [reading] The queue-aware reserve: h_en = E - E_min - eps(p) - K_dis W, W the wait a boat may have at
        # its dock and in narrows (docks.wait_s, traffic.crossing_wait_s; 0 where a dock has room for all its
        # boats: the paper). `_wait_mv` = K_dis W. The energy CBF row keeps h_en + `_row_mv`: the wait is
        # spent by time, not by where the boat goes (dW/dt = -1 cancels the drain), so the row is the trip's
        # (row_mv = wait_mv), and a boat queued at its dock also waits on E_res (row_mv + E_res) so the row
        # never pushes it into the busy disk. Both refreshed with the guidance interval.
        self._wait_mv = np.zeros(n)
        self._row_mv = np.zeros(n)
        self._wait_s = np.zeros(n)
        self._queued_s = np.zeros(n)
        self._t_accounted = 0.0
        self._update_reserve(p0)
        # The barrier at the initial state, so the first sample (on_start) carries the computed h.
        h_trip, _, _ = self.barrier.evaluate(p0, z[ENERGY], self._eps_anchor, self._radius, self._eps_offset_m)
        self._h_en = h_trip - self._wait_mv
        self._h = np.minimum(self._h_en, self.battery.e_max_mv - z[ENERGY])
        # Invariant monitors.
        self._inv = {
            "min_energy_mv": float(z[ENERGY].min()), "max_energy_mv": float(z[ENERGY].max()),
            "min_h_mv": np.inf, "min_h_en_mv": np.inf, "max_outside_m": 0.0, "min_separation_m": np.inf,
        }
        self._violations: list[dict[str, Any]] = []
        self._violating: set[tuple[int, str]] = set()
        self._eso_sq = np.zeros(2)
        self._eso_max = np.zeros(2)
        self._eso_count = 0
        self._metrics = PersistenceMetrics()  # fed at the CVT rate (rsv_engine/metrics.py)
        self._compiled_stepper()  # loads the compiled kernel now (about a second, once per process), not mid-run

    # ----------------------------------------------------------------------------------- configuration

    def _configure(self, sc: Scenario) -> None:
        """(Re)derive every parameter array from the scenario; runs at start and after each live edit."""
        self._clear_until = -np.inf  # an edit may move docks or change gains: plan the constraints anew
        idx = sc.station_index()
        self._station: FloatArray = np.array([sc.stations[idx[v.station]].position for v in sc.vehicles], dtype=float)
        self._radius: FloatArray = np.array([sc.stations[idx[v.station]].radius_m for v in sc.vehicles], dtype=float)
        geometry = (tuple(sc.exterior()), tuple(tuple(h) for h in sc.holes()), sc.clearance_m)
        if geometry != self._geometry:  # the visibility graph is built once per geometry
            self._geometry = geometry
            self.water: Water = Water(self._region, clearance_m=sc.clearance_m)
            self.traffic = Traffic(self.water, sc.d_safe_m, len(sc.vehicles))
        home = np.array([idx[v.station] for v in sc.vehicles], dtype=np.intp)
        st_xy = np.array([s.position for s in sc.stations], dtype=float)
        st_r = np.array([s.radius_m for s in sc.stations], dtype=float)
        if not hasattr(self, "docks"):
            self.docks = Docks(st_xy, st_r, np.array([s.capacity for s in sc.stations]), home, water=self.water,
                               d_safe_m=sc.d_safe_m, avoid=self.traffic.keep_out)
        else:
            for k in np.flatnonzero((st_xy != self.docks.station_xy).any(axis=1) | (st_r != self.docks.radius)):
                self.docks.move_station(int(k), st_xy[k], float(st_r[k]), self.water, sc.d_safe_m)
        self.safety = _barrier.SafetyFilter(
            self.n, land_alpha_per_s=sc.gains.barrier.land_alpha_per_s,
            collision_alpha_per_s=sc.gains.barrier.collision_alpha_per_s, d_safe_m=sc.d_safe_m,
        )
        self.density = build_density(sc.density)
        b, gn = sc.battery, sc.gains
        self.battery = b
        self.barrier: _barrier.EnergyBarrier = _barrier.EnergyBarrier(
            b.e_min_mv, b.e_max_mv, b.reserve_mv, b.discharge_mv_per_s, b.return_speed_m_per_s
        )
        self.qp = _barrier.EnergyQP(self.n)
        self._full_mv = b.e_max_mv - b.charge_mv_per_s / gn.barrier.alpha_per_s
        o, c, d = gn.observer, gn.control, gn.differentiator
        # Exponents of the stacked sig() over the (9, 2, N) error array built in _rates.
        self._exps = np.concatenate(
            [eso_exponents(o.a, o.b), control_exponents(c.a, c.b), td_exponents(d.k3)]
        )[:, None, None]
        self._err = np.empty((9, 2, self.n))
        self._meas = np.empty((2, self.n))
        vp = VesselParams.from_spec(sc.vessel)
        col = np.array  # gains that differ between the U and r channels are (2, 1) columns
        self._k: dict[str, Any] = {  # gains: (2, 1) columns, scalars, and the limit (2, 1) or None
            "mass": col([[vp.m_u], [vp.m_r]]), "c1": col([[c.k1], [c.k3]]), "c2": col([[c.k2], [c.k4]]),
            "ca": c.a, "cb": c.b,
            "limit": None if vp.tau_u_max is None and vp.tau_r_max is None else col(
                [[vp.tau_u_max or np.inf], [vp.tau_r_max or np.inf]]),
            "d1": d.k1, "d2": d.k2, "d3": d.k3,
            "o1": o.k1, "o2": o.k2, "o3": o.k3, "o4": o.k4, "o0": o.k0, "oa": o.a, "ob": o.b,
        }
        self._inv_mass2 = 1.0 / self._k["mass"]
        self._laws = self._linear_laws()
        self._inv_mass3 = 1.0 / np.array([[vp.m_u], [vp.m_v], [vp.m_r]])
        self._stepper = None  # the compiled step's packed parameters, rebuilt on next use
        if hasattr(self, "_pc_filter"):
            gg = gn.guidance
            self._pc_filter.tau_s = gg.centroid_tau_s
            self._beta_filter.tau_s = gg.derivative_tau_s
            self._psic_filter.tau_s = gg.derivative_tau_s

    # ----------------------------------------------------------------------------------- public API

    @property
    def t_s(self) -> float:
        return self.step_index * self.dt_s

    @property
    def done(self) -> bool:
        """True once the run has taken its `steps_total` steps (it then ends exactly at duration_s)."""
        return self.step_index >= self.steps_total

    @property
    def failure(self) -> str | None:
        """Why the run failed numerically (the SimulationError message), or None."""
        return self._failure

    @property
    def positions(self) -> FloatArray:
        """(N, 2) current positions."""
        return self._z[[X, Y]].T.copy()

    @property
    def stations_xy(self) -> FloatArray:
        """(N, 2) the charging station of each vehicle."""
        return self._station.copy()

    def add_observer(self, observer: SimObserver) -> None:
        self.observers.append(observer)

    # Most fleet samples one _advance takes inside the kernel (it then stops at the last one's step).
    MAX_SAMPLES_PER_CALL = 64
    SAMPLE_HORIZON_STEPS = 512  # steps of the samplers' schedules asked for at a time (_plan_samples)
    _sample_plan: tuple[int, tuple[SimObserver, ...], list[int], list[list[int]]] | None = None
    _samplers_of: tuple[list[SimObserver], list[SimObserver]] = ([], [])  # (observers, their samplers)

    def _samplers(self) -> list[SimObserver]:
        known, samplers = self._samplers_of
        if known != self.observers:  # (elements compared by identity first: ~0.1 us a step)
            samplers = [ob for ob in self.observers if getattr(ob, "sample_steps", None) is not None]
            self._samplers_of = (list(self.observers), samplers)
        return samplers

    def _plan_samples(self, samplers: list[SimObserver], until: int) -> tuple[list[int], list[list[int]]]:
        """The union of the samplers' steps in (step_index, until] (at most MAX_SAMPLES_PER_CALL), and each's.

        Their schedules are asked for SAMPLE_HORIZON_STEPS ahead and kept: each is a pure function of its
        observer's state, which only on_samples advances, along it (the numpy engine would otherwise ask at
        every step)."""
        key = tuple(samplers)
        plan = self._sample_plan
        if plan is not None and plan[1] == key and plan[0] >= until and (not plan[2] or plan[2][0] > until):
            return [], plan[3]  # nothing due by `until` (the numpy engine's usual step)
        if (plan is None or plan[0] < until or plan[1] != key
                or (plan[2] and plan[2][0] <= self.step_index)):
            horizon = max(until, self.step_index + self.SAMPLE_HORIZON_STEPS)
            own = [list(ob.sample_steps(self, horizon)) for ob in samplers]  # type: ignore[attr-defined]
            steps = own[0] if len(own) == 1 else sorted({int(s) for mine in own for s in mine})
            plan = self._sample_plan = (horizon, key, steps, own)
        steps = plan[2]
        n = bisect.bisect_right(steps, until, hi=min(len(steps), self.MAX_SAMPLES_PER_CALL))
        return steps[:n], plan[3]

    def _drop_planned(self, n_done: int) -> None:
        plan = self._sample_plan
        if plan is not None:
            self._sample_plan = (plan[0], plan[1], plan[2][n_done:], plan[3])

    def _deliver_samples(self, samplers: list[SimObserver], own: list[list[int]], steps: list[int],
                         cols: FloatArray) -> None:
        modes = self.modes.copy()
        if len(samplers) == 1:
            samplers[0].on_samples(self, steps, cols, modes)  # type: ignore[attr-defined]
            return
        for ob, mine in zip(samplers, own, strict=True):
            wanted = set(mine)
            keep = [k for k, s in enumerate(steps) if s in wanted]
            if keep:
                ob.on_samples(self, [steps[k] for k in keep], cols[keep], modes)  # type: ignore[attr-defined]

    def submit_edit(self, edit: ParamEdit, *, check: Callable[[Scenario], None] | None = None) -> Scenario:
        """Validate `edit` now (raises EditError naming the field) and apply it at the next step.

        Thread-safe: each edit is built on the scenario left by every edit submitted before it (applied or
        still queued), so concurrent submissions are neither lost nor reordered. `check` (e.g. the service's
        limits) sees the resulting scenario and may raise to refuse the edit.
        """
        with self._lock:
            new = apply_edit(self._head, edit)
            if check is not None:
                check(new)
            self._queued.append((edit, new))
            self._head = new
            return new

    def schedule_edit(self, step_index: int, edit: ParamEdit) -> None:
        """Apply `edit` just before step `step_index` (used by replay)."""
        self._scheduled.setdefault(step_index, []).append(edit)

    def state(self) -> FleetState:
        z = self._z
        beta, U = course(z[SURGE], z[SWAY])
        return FleetState(
            t_s=self.t_s, ids=self.ids, modes=tuple(Mode(m).name for m in self.modes),  # type: ignore[arg-type]  # an int8 code is a Mode value
            x=z[X].copy(), y=z[Y].copy(), psi_b=wrap(z[PSI_B]), psi=wrap(z[PSI_B] + beta), beta=beta,
            u=z[SURGE].copy(), v=z[SWAY].copy(), r=z[YAW_RATE].copy(), U=U, E=z[ENERGY].copy(),
            h_en=self._h_en.copy(), h=self._h.copy(), target=self._target_now.copy(),
            station=self._station.copy(), station_radius=self._radius.copy(),
            tau_u=self._tau_u.copy(), tau_r=self._tau_r.copy(), U_c=self._U_c.copy(), r_c=self._r_c.copy(),
            U_c_hat=z[UC_HAT].copy(), r_c_hat=z[RC_HAT].copy(), U_hat=z[U_HAT].copy(),
            g_u_hat=z[GU_HAT].copy(), r_hat=z[R_HAT].copy(), g_r_hat=z[GR_HAT].copy(),
        )

    # Rows of z in FLEET_SCALARS order (logfile.FLEET_SCALARS); -1 marks a row computed in fleet_columns.
    _FLEET_Z_ROWS = FLEET_Z_ROWS
    _FLEET_FROM_Z = np.flatnonzero(_FLEET_Z_ROWS >= 0)  # the rows of fleet_columns copied from z ...
    _FLEET_Z_TAKEN = _FLEET_Z_ROWS[_FLEET_FROM_Z]  # ... and the rows of z they are

    def fleet_columns(self, *, derived: bool = True) -> tuple[FloatArray, npt.NDArray[np.int8]]:
        """What `state()` holds for the log, in a few us instead of ~40: (24, N) rows FLEET_SCALARS then the
        target's x and y, and the mode codes (N,). With `derived=False` the rows psi_b, psi, beta and U are
        left for `complete_fleet_columns` (the recorder completes a whole batch of samples at once)."""
        z = self._z
        out = np.empty((N_FLEET_ROWS, self.n))
        out[self._FLEET_FROM_Z] = z[self._FLEET_Z_TAKEN]
        out[F_H_EN], out[F_H] = self._h_en, self._h
        out[F_TAU_U], out[F_TAU_R], out[F_UC], out[F_RC] = self._tau_u, self._tau_r, self._U_c, self._r_c
        out[F_TARGET_X:F_TARGET_Y + 1] = self._target_now.T
        if derived:
            complete_fleet_columns(out)
        return out, self.modes.copy()

    def run(
        self, *, until_s: float | None = None, progress: Callable[[float], None] | None = None,
        progress_every_s: float = 1.0,
    ) -> dict[str, Any]:
        """Step to `until_s` (default: the scenario's duration); finish the run if its end is reached."""
        end_step = self.steps_total if until_s is None else min(round(until_s / self.dt_s), self.steps_total)
        n_steps = max(0, end_step - self.step_index)
        report_every = max(1, round(progress_every_s / self.dt_s))
        # A blow-up is caught by the every-step finiteness check (SimulationError), not by numpy warnings.
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            done = 0
            while done < n_steps:
                # Progress after the 1st, (report_every + 1)th, ... and the last step: chunks end there.
                nxt = min(n_steps, (done - 1) // report_every * report_every + report_every + 1 if done else 1)
                done += self._advance(nxt - done)
                if progress is not None and done == nxt:
                    progress(self.t_s)
        if self.done:
            return self.finish()
        return self.summary()

    # ----------------------------------------------------------------------------------- the step

    def step(self) -> None:
        """Advance one control step dt (with the scenario's engine)."""
        self._advance(1)

    def advance(self, max_steps: int) -> int:
        """Advance 1 ... `max_steps` steps (fewer when something discrete is next, see `_advance`); returns how
        many. A loop on `advance` instead of `step` lets the compiled engine take several steps per call."""
        left = self.steps_total - self.step_index
        return self._advance(max(1, min(int(max_steps), left))) if left > 0 else 0

    def _advance(self, k_max: int) -> int:
        """Advance 1 ... `k_max` steps, then call the observers' `on_step` once; returns the steps done.

        The numpy engine always does one step. The compiled one (rsv_engine/compiled.py) does up to `k_max`,
        bounded by the observers' `steps_until_due` and the next scheduled edit, and stops before any step in
        which something discrete happens; that step's discrete part then runs here with the numpy modules.
        """
        stepper = self._compiled_stepper()  # before on_start: loading the compiled kernel takes a moment
        t0 = time.perf_counter()
        if not self._started:
            self._started = True
            for ob in self.observers:
                ob.on_start(self)
        if self._apply_edits():
            self._need_pre = True
            stepper = self._compiled_stepper()  # rebuilt for the new parameters
        samplers = self._samplers()
        plan: list[int] = []
        if stepper is None:
            if samplers:
                plan, own = self._plan_samples(samplers, self.step_index + 1)
            self._continuous_phase(self._discrete_phase())
            self._need_pre = True
            n, filled = 1, 0
        else:
            k_max = min(k_max, self._observers_due_in())
            if samplers:
                plan, own = self._plan_samples(samplers, self.step_index + k_max)
                if len(plan) == self.MAX_SAMPLES_PER_CALL:
                    k_max = min(k_max, plan[-1] - self.step_index)
            if plan or stepper.smp_steps.shape[0]:
                stepper.plan_samples(plan)
            n = self._compiled_steps(stepper, k_max)
            filled = int(stepper.smp_n[0]) if plan else 0
        self._wall_s += time.perf_counter() - t0
        if plan:
            # The kernel's samples, then (a step Python took: numpy engine, dock fallback) this step's own.
            parts = [stepper.smp_buf[:filled].copy()] if filled else []
            if filled < len(plan) and plan[filled] == self.step_index:
                parts.append(self.fleet_columns(derived=False)[0][None])
            if parts:
                cols = parts[0] if len(parts) == 1 else np.concatenate(parts)
                self._drop_planned(cols.shape[0])
                self._deliver_samples(samplers, own, plan[: cols.shape[0]], cols)
        for ob in self.observers:
            ob.on_step(self)
        return n

    def _discrete_phase(self) -> _Pre:
        """The discrete part of a step (numpy): barriers, modes and their events, docks, the CVT update and
        the guidance interval's goals, the coverage check and the 10 Hz invariant monitors."""
        z, sc = self._z, self.scenario
        bg = sc.gains.barrier
        p = z[[X, Y]].T
        energy = z[ENERGY]
        beta, _ = course(z[SURGE], z[SWAY])
        psi = z[PSI_B] + beta
        # A boat queued at a busy dock, or passing through a full one, neither charges nor switches to CHARGE.
        inside = inside_station(p, self._station, self._radius) & self.docks.may_charge()
        e_dot = energy_rate(
            energy, inside, e_max_mv=self.battery.e_max_mv, discharge_mv_per_s=self.battery.discharge_mv_per_s,
            charge_mv_per_s=self.battery.charge_mv_per_s,
        )
        # [reading] Geodesic eps: the distance home is |p - anchor| + offset (water.py, barrier.py).
        h_trip, n_grad, _ = self.barrier.evaluate(p, energy, self._eps_anchor, self._radius, self._eps_offset_m)
        h_en = h_trip - self._wait_mv  # (h_trip itself where no boat waits: x - 0.0 is x)
        h = np.minimum(h_en, self.battery.e_max_mv - energy)
        self._h_en, self._h = h_en, h

        # Modes (SPEC 6) and the active set of the partition (SPEC 3).
        modes = next_modes(self.modes, h_en, energy, inside, trigger_mv=bg.trigger_mv, full_mv=self._full_mv)
        repartition = self.step_index % self._cvt_every == 0 or self._edit_forces_cvt
        self._edit_forces_cvt = False
        modes_changed = bool(np.any(modes != self.modes))
        if modes_changed:
            for i in np.flatnonzero(modes != self.modes):
                self._emit(Event(self.t_s, "mode", self.ids[i], Mode(self.modes[i]).name, Mode(modes[i]).name,
                                 float(energy[i]), f"{self.ids[i]}: {Mode(self.modes[i]).name} -> "
                                 f"{Mode(modes[i]).name} at E = {energy[i]:.1f} mV"))
            self._dock_transitions(self.modes, modes, h_en, energy)
            self.modes = modes
            # [reading] the active set (METHOD M3): the paper partitions among all vehicles; a boat going
            # home or charging (RETURN, CHARGE) leaves its cell to the others.
            active = (modes == Mode.COVER) | (modes == Mode.LEAVE)
            if np.any(active != self.active):
                self.active = active
                repartition = True
                self._pc_reset = True
        if repartition:
            self._update_partition(p)
        if modes_changed:
            self._clear_until = -np.inf  # new goals, berths, queues: plan the constraints now
        if repartition or modes_changed:
            self._refresh_guidance(p)
        self._check_coverage(p)
        if self.step_index % MONITOR_EVERY_STEPS == 0:
            self._monitor_invariants(z)
        return _Pre(p, energy, beta, psi, e_dot, h_en, n_grad, h)

    def _continuous_phase(self, pre: _Pre) -> None:
        """The rest of a step with the numpy modules: guidance, QPs, yaw guidance, RK4, monitors, invariants."""
        p, energy, beta, psi, e_dot, h_en, n_grad, h = pre
        z, dt, sc = self._z, self.dt_s, self.scenario
        self._numpy_steps += 1
        g, bg = sc.gains.guidance, sc.gains.barrier
        # Position guidance (4) toward the centroid, or the station in RETURN / CHARGE; in non-convex water
        # toward the next vertex of the shortest path (then without the centroid's feed-forward).
        active = self.active
        # centroid_rate_max = 0 switches the feed-forward off (saturate_norm gives exact zeros).
        ff = saturate_norm(self._pc_filter.update(self._targets, dt), g.centroid_rate_max_m_per_s)
        q_c = nominal_velocity(p, self._goal, ff, active & self._direct, k_q=g.k_q_m_per_s, delta_q=g.delta_q_m)
        # Energy CBF QP (5): n . q* <= E' + alpha h_en.
        b_en = e_dot + bg.alpha_per_s * (h_en + self._row_mv)  # the trip's row (see _row_mv)
        q_star = self.qp.solve(q_c, n_grad, b_en)
        self._q0 = q_star
        if self._extra_constraints_near:
            # Keep-in and keep-apart CBFs (barrier.SafetyFilter); only planned rows, only boats that need them.
            # The energy row asks for at most max_speed toward home (what the saturation below would leave of
            # a larger demand), so a boat far below its reserve is not declared infeasible next to the coast.
            b_cap = np.maximum(b_en, -rownorm(n_grad) * g.max_speed_m_per_s)
            q0 = _barrier.project_single_constraint(q_c, n_grad, b_cap)
            A, b_rows = self.safety.rows(p, self._keep_clear, self._on_land)
            q_star, alerts = self.safety.solve(q0, q_c, n_grad, b_cap, A, b_rows)
            self._safety_alerts(alerts)
        cpsi, spsi = np.cos(psi), np.sin(psi)
        # Not in the paper: with h_en far below 0 (a vehicle started below its reserve) the QP asks for
        # (K_dis + alpha |h_en|) / |grad eps| m/s; bound it by what a boat can do. Inactive in the paper run.
        q_star = saturate_norm(q_star, g.max_speed_m_per_s)
        # [reading] U_c of (5) clamped at 0 (METHOD M5): a boat facing away from q* stops and turns, never reverses.
        U_c = np.maximum(0.0, q_star[:, 0] * cpsi + q_star[:, 1] * spsi)
        if self._extra_constraints_near:
            U_c = np.minimum(U_c, _barrier.surge_cap(cpsi, spsi, A, b_rows))  # the rows on the real motion
        # Yaw guidance (6).
        self._psi_c = course_command(q_star, self._psi_c, hold_speed_m_per_s=g.heading_hold_speed_m_per_s)
        psi_c_rate = self._psic_filter.update(self._psi_c, dt)
        beta_rate = self._beta_filter.update(beta, dt)
        r_c = yaw_rate_command(psi, self._psi_c, beta_rate, psi_c_rate, k_r=g.k_r_rad_per_s,
                               delta_r=g.delta_r_rad, r_max=g.r_max_rad_per_s)
        self._U_c, self._r_c = U_c, r_c

        # RK4 over the plant, differentiators and observers, guidance held over the step (SPEC 11).
        t = self.t_s
        tw0, tw1, tw2 = self.disturbance.at_times(t + self._rk_offsets)
        cmd = np.stack((U_c, r_c))
        k1, tau = self._rates(z, tw0, cmd, e_dot)
        k2, _ = self._rates(z + (0.5 * dt) * k1, tw1, cmd, e_dot)
        k3, _ = self._rates(z + (0.5 * dt) * k2, tw1, cmd, e_dot)
        k4, _ = self._rates(z + dt * k3, tw2, cmd, e_dot)
        z_new = z + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
        np.minimum(z_new[ENERGY], self.battery.e_max_mv, out=z_new[ENERGY])
        # Every step, before anything is committed, so observers never see a non-finite state (~2-4 us of a
        # ~700 us paper step).
        if not (np.isfinite(z_new).all() and np.isfinite(tau).all()):
            self._fail_non_finite(z_new, tau)
        self._tau_u, self._tau_r = tau[0], tau[1]
        if self.step_index % MONITOR_EVERY_STEPS == 0:
            self._monitor_eso(z, k1, tau[0], tau[1])
        self._z = z_new
        self.step_index += 1

        inv = self._inv
        inv["min_energy_mv"] = min(inv["min_energy_mv"], float(z_new[ENERGY].min()))
        inv["max_energy_mv"] = max(inv["max_energy_mv"], float(z_new[ENERGY].max()))
        hmin = float(h.min())
        if hmin < inv["min_h_mv"]:
            inv["min_h_mv"] = hmin
        if hmin < inv["min_h_en_mv"]:  # h <= h_en, so only then can the minimum of h_en fall
            inv["min_h_en_mv"] = min(inv["min_h_en_mv"], float(h_en.min()))
        if hmin < -1.0:
            self._alert_negative_margin(h)

    # ----------------------------------------------------------------------------------- compiled engine

    _need_pre = True  # the next step's discrete part must run in Python before the kernel takes it
    _need_cvt = False  # ... its short form (_cvt_phase): the kernel stopped before it with NEED_CVT
    _stepper: Any = None  # compiled.CompiledStep for the current parameters (rebuilt after an edit)

    def _compiled_stepper(self) -> Any:
        """The kernel's parameters, or None for a numpy step (engine "numpy", numba missing or still compiling)."""
        if self.scenario.engine != "compiled":
            return None
        if self._stepper is None:
            from rsv_engine.sim import compiled

            if not compiled.ensure_ready():
                return None  # being compiled in the background (no cache yet): numpy steps meanwhile
            self._stepper = compiled.CompiledStep(self)
        return self._stepper

    def _observers_due_in(self) -> int:
        due = 1 << 30
        for ob in self.observers:
            fn = getattr(ob, "steps_until_due", None)
            due = min(due, 1 if fn is None else max(1, int(fn(self))))
        return due

    def _compiled_steps(self, stepper: Any, k_max: int) -> int:
        # (k_max is already bounded by the observers' steps_until_due: _advance)
        from rsv_engine.sim.compiled import NEED_CVT, NEED_PRE, NEED_QP, NON_FINITE

        if self._scheduled:
            later = [s for s in self._scheduled if s > self.step_index]
            if later:
                k_max = min(k_max, min(later) - self.step_index)
        pre = None
        for _attempt in range(2):
            if self._need_pre:
                pre = self._discrete_phase()
                self._need_pre = self._need_cvt = False
            elif self._need_cvt:
                pre = self._cvt_phase(stepper)
                self._need_cvt = False
            if pre is not None and np.any((pre.h < -1.0) & ~self._alerted):
                k_max = 1  # the alert is raised after exactly this step, as in the numpy path
            done, code = stepper.call(self, k_max=k_max, pre=pre, rows_on=self._extra_constraints_near)
            if done > 0 or code not in (NEED_PRE, NEED_CVT):
                break
            self._need_pre, self._need_cvt = code == NEED_PRE, code == NEED_CVT
        total = 0
        given = False  # the call's first step was a NEED_QP step continued with Python's q*
        while True:
            self.step_index += done
            total += done
            out = stepper.out
            if done > 0:
                self._h_en, self._h, self._U_c, self._r_c = out[O_H_EN], out[O_H], out[O_UC], out[O_RC]
                self._tau_u, self._tau_r = out[O_TAU_U], out[O_TAU_R]
                self._q0 = stepper.q0
                if self._extra_constraints_near and done > int(given):
                    self._safety_alerted = set()  # (the numpy step's _safety_alerts([]) on a step without QPs)
            if code != NEED_QP:
                break
            # Inside step `step_index`: the flagged boats' QPs, as the numpy step solves them, then the rest.
            self._compiled_qp(stepper)
            done, code = stepper.call(self, k_max=k_max - total, rows_on=True, qstar_given=True)
            given = True
        if code == NON_FINITE:
            self._fail_non_finite(stepper.work[1], out[O_TAU_U:O_TAU_R + 1])
        self._need_pre, self._need_cvt = code == NEED_PRE, code == NEED_CVT
        if pre is not None and total > 0 and float(pre.h.min()) < -1.0:
            self._alert_negative_margin(pre.h)
        return total

    def _cvt_phase(self, stepper: Any) -> _Pre:
        """_discrete_phase for a step the kernel stopped before with NEED_CVT: a CVT update and/or the 10 Hz
        monitors, with no mode change and no new alert (the kernel checked next_modes' and the margin alert's
        conditions). The barrier values are the kernel's for this step (stepper.hold, hold_n); the rest is
        _discrete_phase's order: partition, guidance interval, coverage check, monitors. [deviation] Skips
        recomputing the barrier and the modes in numpy (as every other kernel step does)."""
        z = self._z
        p = z[[X, Y]].T
        hold = stepper.hold
        h_en, h = hold[H_H_EN].copy(), hold[H_H].copy()
        self._h_en, self._h = h_en, h
        repartition = self.step_index % self._cvt_every == 0 or self._edit_forces_cvt
        self._edit_forces_cvt = False
        if repartition:
            self._update_partition(p)
            self._refresh_guidance(p)
        self._check_coverage(p)
        if self.step_index % MONITOR_EVERY_STEPS == 0:
            self._monitor_invariants(z)
        # beta and psi as _discrete_phase computes them (the _Pre of this step)
        beta, _ = course(z[SURGE], z[SWAY])
        return _Pre(p, z[ENERGY], beta, z[PSI_B] + beta, hold[H_E_DOT].copy(), h_en, stepper.hold_n.copy(), h)

    def _compiled_qp(self, stepper: Any) -> None:
        """The keep-in / keep-apart QPs of the step the kernel stopped in (NEED_QP): the rows of the boats it
        flagged, evaluated as SafetyFilter.rows does (compiled.safety_rows: the same operations, numpy's own
        hypot), and SafetyFilter.solve on them: the same boats get the same OSQP calls on the same inputs as in
        _continuous_phase (its viol > 1e-9 test decides; the kernel's flags are a superset). q* goes back into
        stepper.qs. The positions are the step's start (the kernel has not committed it)."""
        from rsv_engine.sim.compiled import safety_rows

        idx = np.flatnonzero(stepper.cand)
        A, b_rows = safety_rows(self, idx)
        q_star, alerts = self.safety.solve(stepper.qs, stepper.qc, stepper.hold_n, stepper.hold[H_B_CAP], A, b_rows,
                                           idx=idx)
        self._safety_alerts(alerts)
        if q_star is not stepper.qs:
            stepper.qs[:] = q_star
        # the surge caps of those boats (their heading is the step's psi); the others' do not bind
        psi = stepper.hold[H_PSI, idx]
        stepper.hold[H_SURGE_CAP, idx] = _barrier.surge_cap(np.cos(psi), np.sin(psi), A, b_rows)

    def _rates(
        self, z: FloatArray, tw: FloatArray, cmd: FloatArray, e_dot: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """dz/dt (15, N) and the control inputs tau = (tau_u, tau_r) (2, N) at state z; cmd = (U_c, r_c).

        Both channels (U and r) of the differentiators, observers and kinetic laws run as one (2, N) array
        and every sig() term of the stage is one stacked call: numpy's per-call cost dominates at small N.
        """
        vp, n = self.vessel, self.n
        w = z[SURGE:YAW_RATE + 1]  # (3, N) body velocities u, v, r
        _, U = course(w[0], w[1])
        meas = self._meas
        meas[0] = U
        meas[1] = w[2]
        err = self._err  # (9, 2, N): ESO error x 5 exponents, tracking error x 2, TD error x 2
        err[ERR_ESO] = z[MEAS_HAT] - meas
        err[ERR_TRACK] = meas - z[CMD_HAT]
        err[ERR_TD] = z[CMD_HAT] - cmd
        s = sig(err, self._exps)
        # (13), (8), (10) in one product: rows tau (2), TD rates (4), ESO rates (4). einsum sums in column
        # order with plain multiply-adds, which the compiled step repeats exactly; BLAS's FMA kernels (matmul)
        # sum in an order that depends on N and the CPU, and the TD's |e|^(1 - 2/k3) amplifies such ulps.
        terms = np.concatenate((s.reshape(18, n), z[G_HAT], z[CMD_DOT]))
        if n == 1:  # one column: einsum would reduce over k in SIMD lanes; two keep the column-order sum
            out = np.einsum("rk,kn->rn", self._laws, np.concatenate((terms, terms), axis=1))[:, :1]
        else:
            out = np.einsum("rk,kn->rn", self._laws, terms)
        tau = out[0:2]
        limit = self._k["limit"]
        if limit is not None:
            # Actuator saturation; the ESO is fed the applied input (its rate is linear in tau).
            applied = np.minimum(np.maximum(tau, -limit), limit)
            out[6:8] += (applied - tau) * self._inv_mass2
            tau = applied
        dz = np.empty_like(z)
        cps, sps = np.cos(z[PSI_B]), np.sin(z[PSI_B])
        dz[X] = w[0] * cps - w[1] * sps
        dz[Y] = w[0] * sps + w[1] * cps
        dz[PSI_B] = w[2]
        forces = hidden_forces(w, vp) + tw  # the plant's, never seen by the controller
        forces[0] += tau[0]
        forces[2] += tau[1]
        dz[SURGE:YAW_RATE + 1] = forces * self._inv_mass3
        dz[ENERGY] = e_dot
        dz[UC_HAT:] = out[2:10]
        return dz, tau

    def _linear_laws(self) -> FloatArray:
        """The map (10, 22) from [sig terms (18), g_hat (2), cmd_dot (2)] to [tau (2), TD rates (4), ESO rates (4)].

        Given their sig() terms, the kinetic laws (13), differentiators (8) and observers (10) are linear; the
        matrix is obtained by evaluating the modules' own functions on unit vectors (once per gain edit), so
        the hot loop pays for one product instead of ~30 small numpy calls and the laws live in one place.
        """
        k = self._k
        basis = np.eye(22)
        s, g_hat, cmd_dot, zero = basis[:18].reshape(9, 2, 22), basis[18:20], basis[20:22], np.zeros((2, 22))
        tau = kinetic_law(zero, zero, cmd_dot, g_hat, mass=k["mass"], k1=k["c1"], k2=k["c2"], a=k["ca"], b=k["cb"],
                          sig_terms=s[ERR_TRACK])
        td_hat, td_dot = td_rates(zero, cmd_dot, zero, k1=k["d1"], k2=k["d2"], k3=k["d3"], sig_terms=s[ERR_TD])
        eso_hat, eso_g = eso_rates(zero, g_hat, zero, tau * self._inv_mass2, k1=k["o1"], k2=k["o2"], k3=k["o3"],
                                   k4=k["o4"], k0=k["o0"], a=k["oa"], b=k["ob"], sig_terms=s[ERR_ESO])
        return np.concatenate([tau, td_hat, td_dot, eso_hat, eso_g])

    # ----------------------------------------------------------------------------------- helpers

    _edit_forces_cvt = False
    _pc_reset = False

    def _fail_non_finite(self, z_new: FloatArray, tau: FloatArray) -> None:
        ok = np.isfinite(z_new).all(axis=0) & np.isfinite(tau).all(axis=0)
        bad = [self.ids[i] for i in np.flatnonzero(~ok)]
        shown = ", ".join(bad[:5]) + (f" and {len(bad) - 5} more" if len(bad) > 5 else "")
        self._failure = f"t = {self.t_s:.2f} s: non-finite state for {shown} (the closed loop blew up)"
        raise SimulationError(self._failure)

    def _apply_edits(self) -> bool:
        scheduled = self._scheduled.pop(self.step_index, []) if self._scheduled else []
        if not scheduled and not self._queued:
            return False
        edits: list[tuple[ParamEdit, Scenario]] = []
        with self._lock:  # a concurrent submit_edit either lands in this batch or builds on its result
            base = self.scenario
            for e in scheduled:  # replay's edits; queued live edits (if any) are rebuilt on top of them
                base = apply_edit(base, e)
                edits.append((e, base))
            for e, new in self._queued:
                if scheduled:
                    new = base = apply_edit(base, e)
                edits.append((e, new))
            self._queued = []
            self._head = edits[-1][1]
        for edit, new in edits:
            self.scenario = new
            self._configure(new)
            self._edit_forces_cvt = True
            record = {"t_s": self.t_s, "step": self.step_index,
                      "edit": edit.model_dump(mode="json", exclude_defaults=True)}
            self.edits.append(record)
            for ob in self.observers:
                ob.on_edit(self, record)
        return True

    def _update_partition(self, p: FloatArray) -> None:
        idx = np.flatnonzero(self.active)
        if idx.size == 0:
            return
        part = partition(p[idx], self._region, self.density, clearance_m=self.scenario.clearance_m)
        self._targets = p.copy()
        # [reading] A centroid in a one-way narrow (or at its mouth) is moved out of it: a covering boat never
        # parks where others must pass (world/traffic.py).
        targets = self.traffic.out_of_narrows(self.water, part.targets, p[idx]) if self.traffic.active \
            else part.targets
        # ... and out of shared docks, where boats charge and come and go (world/docks.Docks.clear_of_docks)
        self._targets[idx] = self.docks.clear_of_docks(targets, self.water)
        self.partition = part
        self.partition_ids = tuple(self.ids[i] for i in idx)
        self._metrics.on_partition(self.t_s, float(part.H))
        if self._pc_reset:
            # [reading] SPEC 4: reset the centroid derivative when the active set changes (else 8-10 m/s).
            self._pc_filter.reset(self._targets)
            self._pc_reset = False
        for ob in self.observers:
            ob.on_coverage(self, part)

    def _dock_transitions(self, old: npt.NDArray[np.int8], new: npt.NDArray[np.int8], h_en: FloatArray,
                          energy: FloatArray) -> None:
        """Dock places: released on leaving (LEAVE -> COVER), requested on turning home (COVER -> RETURN); a
        covering boat at the front of its dock's line is called in (COVER -> RETURN in `new`) once another
        queues behind it (world/docks.Docks.fill)."""
        dequeued: list[int] = []
        called: list[int] = []
        for i in np.flatnonzero((old == Mode.LEAVE) & (new == Mode.COVER)):
            d, c = self.docks.release(int(i), energy)
            dequeued += d
            called += c
        for i in np.flatnonzero((old == Mode.COVER) & (new == Mode.RETURN)):
            if not self.docks.request(int(i), energy):
                self._emit(Event(self.t_s, "queued", self.ids[i], energy_mv=float(energy[i]),
                                 message=f"{self.ids[i]}: dock {self.scenario.vehicles[i].station} busy, "
                                 "waiting at its holding point"))
                d, c = self.docks.fill(int(self.docks.home[i]), energy)
                dequeued += d
                called += c
        for j in dequeued:
            self._emit(Event(self.t_s, "dequeued", self.ids[j], energy_mv=float(energy[j]),
                             message=f"{self.ids[j]}: dock {self.scenario.vehicles[j].station} free, "
                             f"heading in (h_en = {h_en[j]:.1f} mV)"))
        for j in called:
            if new[j] == Mode.COVER:
                new[j] = Mode.RETURN
                self._emit(Event(self.t_s, "mode", self.ids[j], "COVER", "RETURN", float(energy[j]),
                                 f"{self.ids[j]}: COVER -> RETURN at E = {energy[j]:.1f} mV"))
            self._emit(Event(self.t_s, "called", self.ids[j], energy_mv=float(energy[j]),
                             message=f"{self.ids[j]}: its place at dock {self.scenario.vehicles[j].station} is "
                             f"free and boats wait behind it: called in (h_en = {h_en[j]:.1f} mV)"))

    def _refresh_guidance(self, p: FloatArray) -> None:
        """Goals, geodesic eps anchors and the extra-constraint flag for the next guidance interval.

        [reading] Computed at each CVT update and mode change (10 Hz) and held over the interval: the goal is
        the target (COVER / LEAVE) or the dock / holding point (RETURN / CHARGE), replaced by the next vertex
        of the shortest path in the shrunk water when the straight segment leaves it; anchor and offset give
        eps's distance home. In convex water: goal = target, anchor = station, offset = 0 (the paper).
        """
        self._account_time()
        home_goal = self.docks.goals(p)
        target = np.where(self.active[:, None], self._targets, home_goal)
        self._target_now = target
        if self.water.convex:
            self._goal, self._direct = target, np.ones(self.n, dtype=bool)
            self._eps_anchor, self._eps_offset_m = self._station, np.zeros(self.n)
        else:
            # Covering boats keep out of the routes home (world/traffic.clear_lanes), planned last interval.
            going = (self.modes == Mode.RETURN) & ~inside_station(p, self._station, self._radius)
            moved = np.zeros(self.n, dtype=bool)
            if going.any() and self.active.any() and len(self.paths) == self.n:
                target, moved = clear_lanes(self.water, target, self.active & ~going,
                                            [self.paths[i] for i in np.flatnonzero(going)], self.scenario.d_safe_m)
                self._target_now = target
            r = self.water.route(p, target, with_paths=True)
            self._goal, self._direct, self.paths = r.next_xy, r.direct & ~moved, r.paths
            if self.traffic.active:
                self._reserve_narrows(p, r.paths)
            home = self.water.route(p, self._station)
            self._eps_anchor, self._eps_offset_m = home.anchor, home.offset_m
        self._update_reserve(p)
        self._plan_constraints(p)

    def _reserve_narrows(self, p: FloatArray, paths: tuple[FloatArray, ...]) -> None:
        """One-way narrows (world/traffic.py): a boat blocked by traffic the other way steers for its waiting
        place instead (without the centroid's feed-forward); `blocked`, `yield` and `clear` events."""
        self._account_time()
        margin = self._h_en + self._wait_mv
        waits, events = self.traffic.update(self.t_s, p, paths, margin)
        if waits:
            idx = np.array(sorted(waits), dtype=np.intp)
            r = self.water.route(p[idx], np.array([waits[int(i)] for i in idx]))
            self._goal = self._goal.copy()
            self._direct = self._direct.copy()
            self._goal[idx] = r.next_xy
            self._direct[idx] = False
        for ev in events:
            vid = self.ids[ev.vehicle]
            self._emit(Event(self.t_s, ev.kind, vid, energy_mv=float(self._z[ENERGY, ev.vehicle]),  # type: ignore[arg-type]
                             message=f"{vid}: {ev.message}"))

    def _account_time(self) -> None:
        """Per-boat time queued at a dock, accumulated between guidance intervals (the state is held)."""
        t = self.t_s
        if t > self._t_accounted:
            self._queued_s += (t - self._t_accounted) * self.docks.queued
        self._t_accounted = t

    def _update_reserve(self, p: FloatArray) -> None:
        """The queue-aware reserve: K_dis x (docks.wait_s + traffic.crossing_wait_s), the wait at the dock were
        a boat to arrive now and in the narrows on its way [reading]. Zero for docks with room for all their
        boats in water without narrows (the paper's eps)."""
        b = self.battery
        if not ((self.docks._n_homed > self.docks.capacity).any() or self.traffic.active):
            return
        dist = rownorm(p - self._eps_anchor) + self._eps_offset_m
        over = np.maximum(dist - self._radius, 0.0)
        travel = over / b.return_speed_m_per_s
        energy = self._z[ENERGY]
        inside = inside_station(p, self._station, self._radius)
        wait = self.docks.wait_s(travel, energy, (self.modes == Mode.CHARGE) & inside, self.modes == Mode.LEAVE,
                                 full_mv=self._full_mv, charge_mv_per_s=b.charge_mv_per_s,
                                 discharge_mv_per_s=b.discharge_mv_per_s,
                                 return_speed_m_per_s=b.return_speed_m_per_s)
        if self.traffic.active:
            wait = wait + self.traffic.crossing_wait_s(self.water, p, self._station, b.return_speed_m_per_s)
        self._wait_s = wait
        self._wait_mv = b.discharge_mv_per_s * wait
        self._row_mv = np.where(self.docks.queued, self._wait_mv + b.reserve_mv, self._wait_mv)

    def _plan_constraints(self, p: FloatArray) -> None:
        """Set `_extra_constraints_near`: may any land or collision row become active this interval?

        A row of h can be active only while h < |q| / alpha; over the interval a boat moves at most
        (U + 0.2 m/s) * interval, and |q| is bounded by 1.2 |q0| + 0.2 m/s (q0 = its last closed-form
        velocity). True also while a boat is queued at a dock (boats gather there). Open water far from
        land and other boats gives False: the step is then exactly the paper's single-constraint step.

        Also sets `_dock_fallback` (a boat queued at a dock, or one that may reach a full dock): the rows stay
        planned then. The kernel takes those steps too: the wait reserve (`_wait_mv`, `_row_mv`) and the
        charging mask (docks.may_charge) are arrays it reads, changed only by a mode change (Python's step).
        """
        sc = self.scenario
        if self.t_s < self._clear_until:
            # nothing can come within reach before then (see below)
            self._extra_constraints_near = self._dock_fallback = False
            return
        U = np.hypot(self._z[SURGE], self._z[SWAY])
        interval = self._cvt_every * self.dt_s
        g = sc.gains.guidance
        e = rownorm(p - self._goal)
        nominal = g.k_q_m_per_s * e / np.sqrt(e * e + g.delta_q_m**2) + g.centroid_rate_max_m_per_s
        speed = np.minimum(np.maximum(1.2 * rownorm(self._q0), nominal), g.max_speed_m_per_s) + 0.2
        reach = (np.abs(U) + 0.2) * interval
        # [reading] A boat berthed in its own dock's disk keeps max(0, clearance - d_ch) from land: the dock
        # (validated >= clearance from land) is where it may come alongside.
        berthed = (self.modes != Mode.COVER) & inside_station(p, self._station, self._radius) & ~self.docks.queued
        self._keep_clear = np.where(berthed, np.maximum(0.0, sc.clearance_m - self._radius), sc.clearance_m)
        # The k nearest coast segments of the boats that may be near one (the others: none within reach).
        thr = self._keep_clear + speed / sc.gains.barrier.land_alpha_per_s + reach + _barrier.PLAN_MARGIN_M
        line_d = self.water.line_distances(p)  # (N, S) lower bounds of the distance to each segment
        cand = (line_d <= thr[:, None]).any(axis=1)
        dist = np.full((self.n, _barrier.K_LAND), np.inf)
        idx = np.zeros((self.n, _barrier.K_LAND), dtype=np.intp)
        self._on_land = np.zeros(self.n, dtype=bool)
        if cand.any():
            _, dist[cand], idx[cand] = self.water.nearest_land(p[cand], k=_barrier.K_LAND)
            # Which side of the coast each boat is on, held over the interval (it moves < reach).
            self._on_land[cand] = ~shapely.intersects_xy(self._region, p[cand, 0], p[cand, 1])
        near = self.safety.plan(p, (dist, idx), self._keep_clear, speed, reach, land_segments=self.water.segments)
        # A boat that may reach the disk of its dock while the dock is full (it would not charge there).
        at_full_dock = ~self.docks.may_charge() & (rownorm(p - self._station) < self._radius + reach + 0.5)
        self._dock_fallback = bool(self.docks.queued.any() or at_full_dock.any())
        self._extra_constraints_near = bool(near or self._dock_fallback)
        if not self._extra_constraints_near:
            self._clear_until = self.t_s + self._clear_horizon(p, line_d, interval)

    def _clear_horizon(self, p: FloatArray, line_d: FloatArray, interval: float) -> float:
        """How long, at worst, no land or collision row can become active and no boat reach a full dock: every
        boat at v = max_speed + 0.5 m/s straight for land, for each other and for its dock, its command at
        the speed bound. Planning resumes after that (or at once on a mode change or an edit); open water
        far from everything is planned every few seconds instead of at 10 Hz."""
        sc = self.scenario
        bg, g = sc.gains.barrier, sc.gains.guidance
        v = g.max_speed_m_per_s + 0.5
        q = g.max_speed_m_per_s + 0.2
        t_land = (float((line_d.min(axis=1) - self._keep_clear).min()) - q / bg.land_alpha_per_s
                  - _barrier.PLAN_MARGIN_M) / v if line_d.size else np.inf
        t = t_land
        if self.n > 1 and self.safety.d_safe > 0:
            d_min = float(cKDTree(p).query(p, k=2)[0][:, 1].min())
            t = min(t, (d_min - self.safety.d_safe - 2.0 * q / bg.collision_alpha_per_s - _barrier.PLAN_MARGIN_M)
                    / (2.0 * v))
        full = ~self.docks.may_charge()
        if full.any():
            t = min(t, float((rownorm(p[full] - self._station[full]) - self._radius[full] - 0.5).min()) / v)
        return max(0.0, t - interval)

    def _safety_alerts(self, alerts: list[_barrier.SafetyAlert]) -> None:
        now = set()
        for a in alerts:
            key = (a.vehicle, a.kinds)
            now.add(key)
            if key in self._safety_alerted:
                continue
            what = "slowing to the least-norm velocity that keeps off land and other boats" \
                if a.fallback == "safe_least_norm" else "stopping"
            self._emit(Event(self.t_s, "alert", self.ids[a.vehicle], energy_mv=float(self._z[ENERGY, a.vehicle]),
                             message=f"{self.ids[a.vehicle]}: constraints {', '.join(a.kinds)} cannot all be met; "
                             f"{what}"))
        self._safety_alerted = now

    def _check_coverage(self, p: FloatArray) -> None:
        if self.active.all():
            # Against the targets: they are the centroids, except in a non-convex region where a centroid
            # outside it is replaced by the nearest point inside, which a vehicle can actually reach.
            # Hysteresis (COVERAGE_LOST_MARGIN): once achieved, lost only beyond (1 + margin) x tolerance.
            tol = self.scenario.coverage_tolerance_m * (1.0 + COVERAGE_LOST_MARGIN if self._covered else 1.0)
            covered = bool(rownorm(p - self._targets).max() <= tol)
        else:
            covered = False  # a vehicle out of the partition (RETURN / CHARGE): lost at once
        if covered != self._covered:
            self._covered = covered
            if covered:
                self._coverage_starts.append(self.t_s)
                self._emit(Event(self.t_s, "coverage_achieved", message="optimal coverage achieved"))
            else:
                self._coverage_ends.append(self.t_s)
                self._emit(Event(self.t_s, "coverage_lost", message="optimal coverage lost"))

    def _monitor_invariants(self, z: FloatArray) -> None:
        # Distance outside the region (vectorised shapely; cheap at 10 Hz).
        px, py = z[X], z[Y]
        outside = ~shapely.contains_xy(self._region, px, py)
        depth = np.zeros(self.n)
        if outside.any():
            pts = shapely.points(px[outside], py[outside])
            depth[outside] = shapely.distance(pts, self._region)
            self._inv["max_outside_m"] = max(self._inv["max_outside_m"], float(depth.max()))
        sep = np.full(self.n, np.inf)
        if self.n > 1:
            if self._stepper is not None:  # the compiled engine: the same distances, without building a k-d tree
                from rsv_engine.sim.compiled import nearest_distances

                sep = nearest_distances(px, py)
            else:
                dd, _ = cKDTree(np.column_stack([px, py])).query(np.column_stack([px, py]), k=2)
                sep = dd[:, 1]
            self._inv["min_separation_m"] = min(self._inv["min_separation_m"], float(sep.min()))
        self._record_violations(depth, sep)

    def _monitor_eso(self, z: FloatArray, dz: FloatArray, tau_u: FloatArray, tau_r: FloatArray) -> None:
        if self.t_s < ESO_SETTLE_S:
            return
        # Truth for the ESO monitor only: g_u = U' - tau_u/m_u with U' by a directional difference of U(u, v)
        # along (u', v'); g_r = (f_r + tau_wr)/m_r. Never fed back to the controller.
        vp = self.vessel
        h = 1e-6
        _, U0 = course(z[SURGE], z[SWAY])
        _, U1 = course(z[SURGE] + h * dz[SURGE], z[SWAY] + h * dz[SWAY])
        g_u = (U1 - U0) / h - tau_u / vp.m_u
        g_r = dz[YAW_RATE] - tau_r / vp.m_r
        err = np.abs(np.stack([z[GU_HAT] - g_u, z[GR_HAT] - g_r]))
        self._eso_sq += np.sum(err * err, axis=1)
        self._eso_max = np.maximum(self._eso_max, err.max(axis=1))
        self._eso_count += self.n

    def _record_violations(self, depth: FloatArray, sep: FloatArray) -> None:
        """Episodes of a broken invariant (on land, too close, energy margin), one entry when each starts."""
        if not self._violating and not ((depth > MAX_OUTSIDE_TOL_M).any() or (self._h_en < MIN_H_EN_TOL_MV).any()
                                        or (sep < self.scenario.d_safe_m - SEPARATION_TOL_M).any()):
            return  # nothing broken and no episode open (the common case; the loop below would do nothing)
        checks = {
            "on_land": (depth > MAX_OUTSIDE_TOL_M, depth),
            "separation": (sep < self.scenario.d_safe_m - SEPARATION_TOL_M, sep),
            "energy": (self._h_en < MIN_H_EN_TOL_MV, self._h_en),
        }
        for kind, (bad, value) in checks.items():
            self._violating -= {key for key in self._violating if key[1] == kind and not bad[key[0]]}
            for i in np.flatnonzero(bad):
                key = (int(i), kind)
                if key not in self._violating:
                    self._violating.add(key)
                    if len(self._violations) < MAX_VIOLATIONS:
                        self._violations.append({"t_s": round(self.t_s, 3), "vehicle": self.ids[i], "kind": kind,
                                                 "value": float(value[i])})
                    if kind != "energy":  # (the energy margin has its own alert)
                        what = f"{value[i]:.2f} m on land" if kind == "on_land" else \
                            f"{value[i]:.2f} m from another boat (d_safe {self.scenario.d_safe_m:g} m)"
                        self._emit(Event(self.t_s, "alert", self.ids[i], message=f"{self.ids[i]}: {what}"))

    def _alert_negative_margin(self, h: FloatArray) -> None:
        bad = (h < -1.0) & ~self._alerted
        for i in np.flatnonzero(bad):
            self._emit(Event(self.t_s, "alert", self.ids[i], energy_mv=float(self._z[ENERGY, i]),
                             message=f"{self.ids[i]}: energy margin h = {h[i]:.2f} mV below -1 mV"))
        self._alerted |= bad

    def _emit(self, event: Event) -> None:
        self.events.append(event)
        for ob in self.observers:
            ob.on_event(self, event)

    # ----------------------------------------------------------------------------------- results

    def summary(self) -> dict[str, Any]:
        """The run's summary (summary.json): events, coverage intervals, invariants, final state."""
        inv: dict[str, Any] = dict(self._inv)  # the float monitors, then lists, dicts and None
        inv["violations"] = list(self._violations)
        for key in ("min_h_mv", "min_h_en_mv", "min_separation_m"):
            if not np.isfinite(inv[key]):
                inv[key] = None
        cnt = max(self._eso_count, 1)
        inv["eso_error"] = {"g_u": float(np.sqrt(self._eso_sq[0] / cnt)), "g_r": float(np.sqrt(self._eso_sq[1] / cnt))}
        inv["eso_error_max"] = {"g_u": float(self._eso_max[0]), "g_r": float(self._eso_max[1])}
        z = self._z
        return {
            "scenario": self.scenario.name,
            # "failed": the closed loop blew up (reason says when and which vehicles); "stopped": ended early.
            "status": "failed" if self._failure else ("finished" if self.done else "stopped"),
            "reason": self._failure,
            "n_vehicles": self.n,
            "sim_time_s": round(self.t_s, 9),
            "wall_time_s": round(self._wall_s, 4),
            "real_time_factor": round(self.t_s / self._wall_s, 2) if self._wall_s > 0 else None,
            "coverage_achieved_s": [round(t, 3) for t in self._coverage_starts],
            "coverage_lost_s": [round(t, 3) for t in self._coverage_ends],
            "events": [e.to_dict() for e in self.events if e.kind == "mode"],
            "alerts": [e.to_dict() for e in self.events if e.kind == "alert"],
            "dock_events": [e.to_dict() for e in self.events if e.kind in ("queued", "dequeued", "called")],
            "traffic_events": [e.to_dict() for e in self.events if e.kind in ("blocked", "yield", "clear")],
            "traffic": self.traffic_summary(),
            "n_edits": len(self.edits),
            "invariants": inv,
            "metrics": self._metrics.summary(self),
            "final": {
                "ids": list(self.ids),
                # None for a non-finite value (a run that failed numerically), so the summary stays valid JSON.
                "positions": _finite_or_none(z[[X, Y]].T),
                "energies_mv": _finite_or_none(z[ENERGY]),
                "modes": [Mode(m).name for m in self.modes],  # type: ignore[arg-type]  # int8 codes are Mode values
                "H": None if self.partition is None else float(self.partition.H),
            },
        }

    def waiting_times(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Per boat (N,) each: seconds queued at its dock, blocked outside a one-way narrow and yielding one
        (backing out), up to now (the state between guidance updates is held, so the spans extrapolate)."""
        span = max(0.0, self.t_s - self._t_accounted)
        queued = self._queued_s + span * self.docks.queued
        tr = self.traffic
        span_t = max(0.0, self.t_s - tr._t_last) if tr._t_last is not None else 0.0
        blocked = tr.blocked_s + span_t * ((tr.blocked >= 0) & ~tr.yielding)
        yielding = tr.yielding_s + span_t * tr.yielding
        return queued, blocked, yielding

    def traffic_summary(self) -> dict[str, Any]:
        """Per boat: seconds queued at its dock, blocked at a narrow and yielding one (up to now); the narrows."""
        queued, blocked, yielding = self.waiting_times()
        tr = self.traffic
        return {
            "per_vehicle": {vid: {"queued_s": round(float(queued[i]), 3), "blocked_s": round(float(blocked[i]), 3),
                                  "yielding_s": round(float(yielding[i]), 3)} for i, vid in enumerate(self.ids)},
            "narrows": tr.summary(),
        }

    def finish(self) -> dict[str, Any]:
        """End the run: compute the summary and tell the observers (idempotent)."""
        if self._finished is None:
            self._finished = self.summary()
            for ob in self.observers:
                ob.on_finish(self, self._finished)
        return self._finished
