"""Persistence metrics: analytic cases for the accumulator, and a short run checked against per-step oracles."""

from __future__ import annotations

import numpy as np
import pytest

from rsv_engine.mission.presets import get_preset
from rsv_engine.sim.metrics import PersistenceMetrics, weighted_quantile
from rsv_engine.sim.simulation import SimObserver, Simulation


def test_weighted_quantile_is_the_smallest_value_reaching_q():
    assert weighted_quantile([3.0, 1.0, 2.0], [1.0, 1.0, 1.0], 0.5) == 2.0
    assert weighted_quantile([1.0, 2.0], [0.9, 0.1], 0.9) == 1.0
    assert weighted_quantile([1.0, 2.0], [0.9, 0.1], 0.95) == 2.0


def test_h_statistics_are_time_weighted_and_relative_to_the_first_value():
    m = PersistenceMetrics()
    m.on_partition(0.0, 10.0)  # held 1 s
    m.on_partition(1.0, 20.0)  # held 2 s
    m.on_partition(3.0, 10.0)  # held until t = 4 s
    mean, p95 = m.h_stats(4.0)
    assert mean == pytest.approx((10 * 1 + 20 * 2 + 10 * 1) / 4 / 10)
    assert p95 == pytest.approx(2.0, rel=3e-3)  # half the time at 2 H0: the 95th percentile is 2 H0
    m.on_partition(4.0, float("nan"))  # ignored
    assert m.h_stats(4.0)[0] == pytest.approx(1.5)


class _Oracle(SimObserver):
    """Per-step record of modes and coverage, and every H (independent of the accumulator's bookkeeping)."""

    def __init__(self) -> None:
        self.modes: list[np.ndarray] = []
        self.covered: list[bool] = []
        self.h: list[tuple[float, float]] = []

    def on_step(self, sim):
        self.modes.append(sim.modes.copy())
        self.covered.append(sim._covered)

    def on_coverage(self, sim, part):
        self.h.append((sim.t_s, float(part.H)))


def _low_energy_paper(duration_s: float):
    sc = get_preset("paper")
    vehicles = list(sc.vehicles)
    # rsv4 starts 3 m from base4's disk edge barely above its reserve: it returns at once and charges.
    st = sc.stations[3].position
    vehicles[3] = vehicles[3].model_copy(update={"position": (st[0] + 4.0, st[1]), "energy_mv": 3526.0})
    return sc.model_copy(update={"vehicles": vehicles, "duration_s": duration_s})


def test_metrics_of_a_run_match_per_step_oracles():
    oracle = _Oracle()
    sim = Simulation(_low_energy_paper(20.0), observers=[oracle])
    summary = sim.run()
    m = summary["metrics"]
    modes = np.array(oracle.modes)  # (steps, N): the mode used during each step
    # Availability: the fraction of boat-steps in COVER (boat-time at a fixed dt).
    assert m["availability"] == pytest.approx(float(np.mean(modes == 0)), abs=2e-3)
    assert 0.5 < m["availability"] < 1.0  # rsv4 spent most of the run returning and charging
    assert m["charge_cycles"]["rsv4"] == 1 and m["charge_cycles_per_boat"] == pytest.approx(1 / 6, abs=1e-6)
    assert m["coverage_fraction"] == pytest.approx(float(np.mean(oracle.covered)), abs=2e-3)
    assert m["coverage_fraction"] == 0.0  # a boat away from the partition: never optimal coverage
    assert m["time_to_first_coverage_s"] is None
    inv = summary["invariants"]
    assert m["min_energy_mv"] == pytest.approx(inv["min_energy_mv"])
    assert m["energy_margin_mv"] == pytest.approx(inv["min_energy_mv"] - 3000.0)
    assert m["survived"] is True and m["failed_by"] == []
    t, h = np.array(oracle.h).T
    w = np.diff(np.append(t, 20.0))
    assert m["h0"] == pytest.approx(h[0], rel=1e-6)
    assert m["h_mean_rel"] == pytest.approx(float(np.sum(h * w) / 20.0 / h[0]), rel=1e-5)
    assert m["h_p95_rel"] == pytest.approx(weighted_quantile(h / h[0], w, 0.95), rel=3e-3)


def test_time_to_first_coverage_and_survival_on_the_paper_start():
    summary = Simulation(get_preset("paper").model_copy(update={"duration_s": 30.0})).run()
    m = summary["metrics"]
    if summary["coverage_achieved_s"]:
        assert m["time_to_first_coverage_s"] == summary["coverage_achieved_s"][0]
    assert m["availability"] == 1.0 and m["charge_cycles_per_boat"] == 0.0
    assert m["h_mean_rel"] < 1.0  # the fleet spreads out: H falls from its initial value
    assert m["survived"] is True
