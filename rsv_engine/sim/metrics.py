"""Persistence metrics of a run (docs/METHOD.md, "Persistence metrics"): is the area kept covered, at what cost.

The accumulator is fed at the CVT rate (one `on_partition` call per partition update, ~10 Hz) and reads the
rest from what the simulation already keeps (coverage intervals, mode events, invariant monitors) when the
summary is built, so the control step itself pays nothing.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from rsv_engine.control.modes import MODE_NAMES

if TYPE_CHECKING:
    from rsv_engine.sim.simulation import Simulation

__all__ = ["HIST_BINS_PER_DECADE", "OUTSIDE_TOLERANCE_M", "PersistenceMetrics", "weighted_quantile"]

# H / H(0) is binned on a log scale for the time-weighted percentile: memory stays O(1) for week-long runs
# and the relative error of a percentile is below 10**(1/HIST_BINS_PER_DECADE) - 1 = 0.23 %.
HIST_BINS_PER_DECADE = 1000
HIST_DECADES = (-4, 4)  # H / H(0) in [1e-4, 1e4]; values outside are clamped to the end bins
OUTSIDE_TOLERANCE_M = 0.1  # a boat more than this outside the water counts as on land
COVERING_MODES = ("COVER",)  # boat-time counted as available (LEAVE is still inside its charging disk)


def weighted_quantile(values: Sequence[float] | np.ndarray, weights: Sequence[float] | np.ndarray, q: float) -> float:
    """The q-quantile (0..1) of `values` (M,) weighted by `weights` (M,): smallest v with F(v) >= q."""
    v = np.asarray(values, dtype=float)
    w = np.asarray(weights, dtype=float)
    order = np.argsort(v)
    cw = np.cumsum(w[order])
    k = int(np.searchsorted(cw, q * cw[-1] - 1e-12 * cw[-1]))
    return float(v[order][min(k, v.size - 1)])


class PersistenceMetrics:
    """Time-weighted statistics of the coverage cost H (piecewise constant between partition updates)."""

    def __init__(self) -> None:
        lo, hi = HIST_DECADES
        self._n_bins = (hi - lo) * HIST_BINS_PER_DECADE
        self._hist = np.zeros(self._n_bins)
        self.h0: float | None = None
        self._t_last: float | None = None
        self._h_last = 0.0
        self._integral = 0.0  # of H dt
        self._t_first = 0.0

    def _bin(self, ratio: float) -> int:
        lo, _ = HIST_DECADES
        if not ratio > 0:
            return 0
        k = int(math.floor((math.log10(ratio) - lo) * HIST_BINS_PER_DECADE))
        return min(max(k, 0), self._n_bins - 1)

    def _close(self, t_s: float) -> None:
        if self._t_last is None or t_s <= self._t_last:
            return
        dt = t_s - self._t_last
        self._integral += self._h_last * dt
        if self.h0:
            self._hist[self._bin(self._h_last / self.h0)] += dt

    def on_partition(self, t_s: float, H: float) -> None:
        """A partition update at `t_s` with cost `H` (held until the next update)."""
        if not math.isfinite(H):
            return
        if self.h0 is None:
            self.h0, self._t_first = float(H), t_s
        self._close(t_s)
        self._t_last, self._h_last = t_s, float(H)

    def h_stats(self, t_end_s: float) -> tuple[float | None, float | None]:
        """(time-average of H / H0, time-weighted 95th percentile of H / H0) up to `t_end_s`."""
        if self.h0 is None or self._t_last is None or not self.h0 > 0:
            return None, None
        integral, hist = self._integral, self._hist.copy()
        if t_end_s > self._t_last:  # the interval still open
            dt = t_end_s - self._t_last
            integral += self._h_last * dt
            hist[self._bin(self._h_last / self.h0)] += dt
        span = max(t_end_s, self._t_last) - self._t_first
        if span <= 0:
            return 1.0, 1.0
        lo, _ = HIST_DECADES
        centres = 10.0 ** (lo + (np.arange(self._n_bins) + 0.5) / HIST_BINS_PER_DECADE)
        used = hist > 0
        p95 = weighted_quantile(centres[used], hist[used], 0.95)
        return integral / span / self.h0, p95

    # -------------------------------------------------------------------------------------------------

    def summary(self, sim: Simulation) -> dict[str, Any]:
        """The metrics of `sim` so far (JSON-ready; None where undefined)."""
        t_end = sim.t_s
        sc = sim.scenario
        n = sim.n
        mean_h, p95_h = self.h_stats(t_end)
        # Time in optimal coverage from the achieved/lost intervals.
        starts, ends = list(sim._coverage_starts), list(sim._coverage_ends)
        covered = sum(e - s for s, e in zip(starts, ends, strict=False))
        if len(starts) > len(ends):
            covered += t_end - starts[-1]
        # Boat-time per mode from the mode events (every boat starts in COVER).
        mode = ["COVER"] * n
        since = [0.0] * n
        time_in: dict[str, float] = {}
        cycles = [0] * n
        index = {vid: i for i, vid in enumerate(sim.ids)}
        for ev in sim.events:
            if ev.kind != "mode" or ev.vehicle not in index:
                continue
            i = index[ev.vehicle]
            time_in[mode[i]] = time_in.get(mode[i], 0.0) + ev.t_s - since[i]
            mode[i], since[i] = ev.to_mode or mode[i], ev.t_s
            if mode[i] == "CHARGE":
                cycles[i] += 1
        for i in range(n):
            time_in[mode[i]] = time_in.get(mode[i], 0.0) + t_end - since[i]
        boat_time = n * t_end
        inv = sim._inv
        e_min = sc.battery.e_min_mv
        min_energy = float(inv["min_energy_mv"])
        min_sep = inv.get("min_separation_m")  # monitored once the water work adds it
        outside = float(inv.get("max_outside_m", 0.0))
        d_safe = float(getattr(sc, "d_safe_m", 0.0))
        reasons = []
        if not min_energy >= e_min:
            reasons.append("energy")
        if not outside <= OUTSIDE_TOLERANCE_M:
            reasons.append("land")
        if min_sep is not None and not float(min_sep) >= d_safe:
            reasons.append("separation")
        min_h = inv.get("min_h_mv")
        return {
            "coverage_fraction": _r(covered / t_end) if t_end > 0 else None,
            "h_mean_rel": _r(mean_h),
            "h_p95_rel": _r(p95_h),
            "h0": _r(self.h0),
            "availability": _r(sum(time_in.get(m, 0.0) for m in COVERING_MODES) / boat_time) if boat_time else None,
            "mode_fractions": {m: _r(time_in.get(m, 0.0) / boat_time) if boat_time else None
                               for m in MODE_NAMES},
            "charge_cycles": dict(zip(sim.ids, cycles, strict=True)),
            "charge_cycles_per_boat": _r(sum(cycles) / n) if n else None,
            "min_energy_mv": _r(min_energy),
            "energy_margin_mv": _r(min_energy - e_min),
            "min_barrier_h_mv": _r(min_h if min_h is None or math.isfinite(min_h) else None),
            "time_to_first_coverage_s": _r(starts[0]) if starts else None,
            "survived": not reasons,
            "failed_by": reasons,
            "min_separation_m": _r(None if min_sep is None else float(min_sep)),
            "max_outside_m": _r(outside),
            # Per boat: seconds queued at its dock, blocked outside a one-way narrow, yielding one (backing out);
            # and the share of boat-time spent so.
            **_waiting(sim, boat_time),
        }


def _waiting(sim: Simulation, boat_time: float) -> dict[str, Any]:
    per = sim.traffic_summary()["per_vehicle"]
    out: dict[str, Any] = {k: {vid: v[k] for vid, v in per.items()} for k in ("queued_s", "blocked_s", "yielding_s")}
    total = sum(v["queued_s"] + v["blocked_s"] + v["yielding_s"] for v in per.values())
    out["waiting_fraction"] = _r(total / boat_time) if boat_time else None
    return out


def _r(x: float | None, nd: int = 6) -> float | None:
    if x is None or not math.isfinite(x):
        return None
    return round(float(x), nd)
