"""Time estimates of a fleet card: to the forced return, to the dock, to a full battery.

They come from the battery model and the energy barrier, never from a drain rate observed on the stream (a boat
heading home has an h_en that hardly moves, and dividing by that gave estimates of a day for a forced return at
most 42 minutes away). With eps(p) = E_res + (K_dis / v_ret) max(dist - d_ch, 0):

- covering (COVER, LEAVE): h_en falls at K_dis plus (K_dis / v_ret) times the speed away from home, so the
  drain at the current speed is K_dis (1 + max(w_away, 0) / v_ret), never below K_dis (the model's minimum
  discharge: a boat that stops still drains), and the forced return comes when h_en reaches h_trig;
- returning (RETURN): the distance left to the charging disk along the guidance law's speed profile
  (K_q s / sqrt(s^2 + Delta_q^2)), or at the boat's own speed home when it is faster;
- charging (CHARGE): (E_max - E) / K_chg.

A queued boat (waiting at a holding point for a busy dock) has no estimate to the dock: it waits its turn.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from rsv_engine.mission.scenario import Scenario
    from rsv_engine.sim.simulation import FleetState, Simulation

__all__ = ["Estimates", "as_json", "estimates", "fleet_estimates"]

TRIP_SPEED_MIN_M_PER_S = 0.25  # a boat at rest with a target away is about to go: its trip is not endless

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Estimates:
    """Per boat, in seconds; NaN where the estimate does not apply to the boat's mode."""

    forced_return_s: FloatArray  # COVER, LEAVE: until h_en reaches the trigger (0: due now)
    dock_s: FloatArray  # until inside the charging disk (0 inside; NaN while queued)
    full_s: FloatArray  # CHARGE: until E_max
    drain_mv_per_s: FloatArray  # the h_en drain used for forced_return_s (K_dis at least)


def estimates(sim: Simulation, st: FleetState | None = None) -> Estimates:
    """The estimates of every boat of `sim` at its current state (`st`: its `state()`, if already taken)."""
    st = st or sim.state()
    n = len(st.ids)
    # World velocity: the body velocity (u, v) turned by the heading psi_b (the kinematics of eq. (1)).
    c, s = np.cos(st.psi_b), np.sin(st.psi_b)
    queued = getattr(getattr(sim, "docks", None), "queued", None)
    return fleet_estimates(
        st.modes, np.stack([st.x, st.y], axis=1), np.stack([st.u * c - st.v * s, st.u * s + st.v * c], axis=1),
        st.E, st.h_en, st.station_radius, sim.scenario,
        anchor=np.asarray(getattr(sim, "_eps_anchor", st.station), dtype=float),
        offset_m=np.asarray(getattr(sim, "_eps_offset_m", np.zeros(n)), dtype=float),
        queued=None if queued is None else np.asarray(queued, dtype=bool), target=np.asarray(st.target, dtype=float),
    )


def fleet_estimates(
    modes: Sequence[str], p: FloatArray, velocity: FloatArray, energy_mv: FloatArray, h_en: FloatArray,
    radius_m: FloatArray, scenario: Scenario, *, anchor: FloatArray, offset_m: FloatArray | None = None,
    queued: npt.NDArray[np.bool_] | None = None, to_disk_m: FloatArray | None = None,
    target: FloatArray | None = None,
) -> Estimates:
    """The estimates from arrays: positions and world velocities (N, 2), the anchor of the distance home (N, 2:
    the dock in open water, the first bend of the path round the coast) and the path beyond it `offset_m`;
    `to_disk_m` replaces the distance left to the charging disk when it is known otherwise."""
    b = scenario.battery
    trigger = scenario.gains.barrier.trigger_mv
    d = p - anchor
    straight = np.hypot(d[:, 0], d[:, 1])
    offset = np.zeros(len(straight)) if offset_m is None else offset_m
    to_disk = np.maximum(straight + offset - radius_m, 0.0) if to_disk_m is None else np.maximum(to_disk_m, 0.0)
    radial = velocity[:, 0] * d[:, 0] + velocity[:, 1] * d[:, 1]
    away = np.where(straight > 1e-9, radial / np.maximum(straight, 1e-9), 0.0)  # speed away from home
    slope = b.discharge_mv_per_s / b.return_speed_m_per_s
    drain = b.discharge_mv_per_s + slope * np.maximum(away, 0.0) * (to_disk > 0.0)
    m = np.asarray(modes)
    covering = (m == "COVER") | (m == "LEAVE")
    charging = m == "CHARGE"
    forced = np.maximum(h_en - trigger, 0.0) / drain
    if target is not None:
        # A covering boat heads for its cell's centroid and waits there: the trip changes its distance home
        # once (slope per metre), then only K_dis drains. If the trigger comes first, the current drain holds.
        to_target = np.hypot(*(target - p).T)
        trip_s = to_target / np.maximum(np.hypot(*velocity.T), TRIP_SPEED_MIN_M_PER_S)
        home_then = np.hypot(*(target - anchor).T) + offset
        h_there = h_en - slope * (np.maximum(home_then - radius_m, 0.0) - to_disk) - b.discharge_mv_per_s * trip_s
        forced = np.where(h_there > trigger, trip_s + (h_there - trigger) / b.discharge_mv_per_s, forced)
    forced = np.where(covering, forced, np.nan)
    # Returning: the guidance law (4) takes it home at K_q s / sqrt(s^2 + Delta_q^2) (s: distance to the dock,
    # K_q capped by the speed limit); its time from s0 to the disk edge d_ch, integrated in closed form. A boat
    # already going home faster (the barrier may push it) is taken at its speed.
    g = scenario.gains.guidance
    k_q = min(g.k_q_m_per_s, g.max_speed_m_per_s)
    dq = g.delta_q_m

    def along(s_m: FloatArray) -> FloatArray:
        s_m = np.maximum(s_m, 1e-9)
        return (np.sqrt(s_m * s_m + dq * dq) - dq * np.arcsinh(dq / s_m)) / k_q

    s0 = to_disk + radius_m
    guided = np.maximum(along(s0) - along(radius_m), 0.0)
    toward = np.maximum(-away, 0.0)
    at_speed = np.where(toward > k_q, to_disk / np.maximum(toward, 1e-9), guided)
    dock = np.where(covering, to_disk / b.return_speed_m_per_s, at_speed)
    if queued is not None:
        dock = np.where(queued & ~covering, np.nan, dock)
    dock = np.where(charging, 0.0, dock)
    full = np.where(charging, np.maximum(b.e_max_mv - energy_mv, 0.0) / b.charge_mv_per_s, np.nan)
    return Estimates(forced_return_s=forced, dock_s=dock, full_s=full, drain_mv_per_s=drain)


def as_json(e: Estimates, i: int) -> dict[str, float | None]:
    """Boat i's estimates for a frame (seconds to 0.1 s; None where they do not apply)."""
    def one(a: FloatArray) -> float | None:
        v = float(a[i])
        return round(v, 1) if np.isfinite(v) else None

    return {"forced_return_s": one(e.forced_return_s), "dock_s": one(e.dock_s), "full_s": one(e.full_s)}


def frame_estimates(vehicles: Sequence[dict[str, Any]], scenario: Scenario) -> list[dict[str, float | None]]:
    """The estimates of a frame read back from a log (review): boats as dicts with mode, x, y, psi (course), U,
    E, h_en and station. The distance home is the barrier's own, (E - E_min - E_res - h_en) / (K_dis / v_ret),
    so it follows the path round the coast as the run did; the heading home is the straight line to the dock."""
    keep = [i for i, v in enumerate(vehicles) if None not in (v.get(k) for k in ("x", "y", "psi", "U", "E", "h_en"))
            and v.get("station") is not None]
    out: list[dict[str, float | None]] = [{"forced_return_s": None, "dock_s": None, "full_s": None}] * len(vehicles)
    if not keep:
        return out
    vs = [vehicles[i] for i in keep]
    b = scenario.battery
    f = lambda k: np.array([float(v[k]) for v in vs])  # noqa: E731
    E, h_en, psi, U = f("E"), f("h_en"), f("psi"), f("U")
    radius = {s.id: s.radius_m for s in scenario.stations}
    pos = {tuple(s.position): s.radius_m for s in scenario.stations}
    r = np.array([pos.get(tuple(v["station"]), next(iter(radius.values()), 0.0)) for v in vs])
    est = fleet_estimates(
        [v["mode"] for v in vs], np.stack([f("x"), f("y")], axis=1),
        np.stack([U * np.cos(psi), U * np.sin(psi)], axis=1),
        E, h_en, r, scenario, anchor=np.array([v["station"] for v in vs], dtype=float),
        to_disk_m=(E - b.e_min_mv - b.reserve_mv - h_en) * (b.return_speed_m_per_s / b.discharge_mv_per_s),
        target=np.array([v["target"] if v.get("target") is not None else [v["x"], v["y"]] for v in vs], dtype=float),
    )
    for k, i in enumerate(keep):
        out[i] = as_json(est, k)
    return out
