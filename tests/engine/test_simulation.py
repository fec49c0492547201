"""Closed-loop behaviour of the Simulation: the energy cycle, determinism, live edits, invariants."""

import numpy as np
import pytest

from rsv_engine.control.modes import Mode
from rsv_engine.mission.edits import EditError, ParamEdit
from rsv_engine.mission.presets import get_preset
from rsv_engine.mission.scenario import BatterySpec, Scenario, StationSpec, VehicleSpec
from rsv_engine.sim.simulation import SimObserverBase, Simulation

SQUARE = [(0.0, 0.0), (100.0, 0.0), (100.0, 100.0), (0.0, 100.0)]


def lone_vehicle(energy_mv: float = 3545.0, duration_s: float = 200.0) -> Scenario:
    """One boat 28 m from home with ~10 mV of margin; fast charging keeps the test short."""
    return Scenario(
        name="lone", region=SQUARE, duration_s=duration_s,
        battery=BatterySpec(charge_mv_per_s=10.0),
        stations=[StationSpec(id="home", position=(10.0, 10.0))],
        vehicles=[VehicleSpec(id="boat", position=(30.0, 30.0), energy_mv=energy_mv, station="home")],
    )


class Collector(SimObserverBase):
    def __init__(self):
        self.events, self.edits, self.coverage, self.finished = [], [], 0, None

    def on_event(self, sim, event):
        self.events.append(event)

    def on_edit(self, sim, record):
        self.edits.append(record)

    def on_coverage(self, sim, partition):
        self.coverage += 1

    def on_finish(self, sim, summary):
        self.finished = summary


def test_low_battery_vehicle_returns_charges_leaves_and_never_breaks_e_min():
    obs = Collector()
    sim = Simulation(lone_vehicle(), observers=[obs])
    summary = sim.run()
    modes = [e.to_mode for e in obs.events if e.kind == "mode"]
    assert modes == ["RETURN", "CHARGE", "LEAVE", "COVER"]
    inv = summary["invariants"]
    assert inv["min_energy_mv"] > 3000.0
    assert inv["max_energy_mv"] <= 4200.0
    assert inv["min_h_mv"] >= -1.0
    charge = next(e for e in obs.events if e.to_mode == "CHARGE")
    leave = next(e for e in obs.events if e.to_mode == "LEAVE")
    assert leave.energy_mv >= 4200.0 - 10.0 / 0.5 - 1e-6  # full (SPEC 6 hysteresis)
    assert charge.energy_mv >= 3000.0 + 524.0 - 5.0  # arrives with (about) its reserve
    assert obs.finished == summary


def test_same_seed_gives_bit_identical_trajectory_and_another_seed_another_one():
    sc = get_preset("paper").model_copy(update={"duration_s": 5.0})
    random = sc.disturbance.model_copy(update={"random_phase": True})

    def final(seed):
        sim = Simulation(sc.model_copy(update={"seed": seed, "disturbance": random}))
        sim.run()
        return sim._z

    a = final(5)
    assert np.array_equal(a, final(5))  # the seed is the only source of randomness
    assert not np.array_equal(a, final(6))  # and it is used: another seed, other phases, other trajectory


def test_first_coverage_of_the_paper_fleet_comes_early():
    sim = Simulation(get_preset("paper").model_copy(update={"duration_s": 60.0}))
    s = sim.run()
    assert s["coverage_achieved_s"] and 25.0 < s["coverage_achieved_s"][0] < 60.0
    assert s["invariants"]["max_outside_m"] <= 0.5
    # The ESO has settled after 20 s: its RMS error on the lumped unknowns is small.
    assert s["invariants"]["eso_error"]["g_u"] < 0.1
    assert s["invariants"]["eso_error"]["g_r"] < 0.3


def test_live_edit_moves_targets_and_is_recorded_at_the_next_step():
    obs = Collector()
    sim = Simulation(get_preset("paper").model_copy(update={"duration_s": 30.0}), observers=[obs])
    sim.run(until_s=10.0)
    before = sim.state().target.copy()
    step = sim.step_index
    sim.submit_edit(ParamEdit.model_validate(
        {"add_gaussians": [{"mean": [80, 80], "sigma": [6, 6], "weight": 50.0}]}))
    assert sim.scenario.density.kind == "uniform"  # not applied before the next step
    sim.step()
    assert obs.edits and obs.edits[0]["step"] == step
    assert sim.scenario.density.kind == "gaussian_mixture"
    after = sim.state().target
    moved = np.hypot(*(after - before).T)
    assert moved.max() > 1.0  # the hotspot pulls at least one centroid


def test_invalid_edit_is_refused_and_changes_nothing():
    sim = Simulation(get_preset("paper").model_copy(update={"duration_s": 5.0}))
    with pytest.raises(EditError) as info:
        sim.submit_edit(ParamEdit.model_validate({"stations": [{"id": "base1", "position": [500, 0]}]}))
    assert info.value.field == "stations.0.position"
    sim.run()
    assert sim.edits == [] and sim.scenario == get_preset("paper").model_copy(update={"duration_s": 5.0})


def test_replay_of_scheduled_edits_is_deterministic():
    sc = get_preset("paper").model_copy(update={"duration_s": 12.0})
    edit = ParamEdit.model_validate({"stations": [{"id": "base2", "position": [30, 30]}],
                                     "gains": {"guidance": {"k_q_m_per_s": 1.5}}})
    live = Simulation(sc)
    live.run(until_s=5.0)
    live.submit_edit(edit)
    live.run()
    replay = Simulation(sc)
    replay.schedule_edit(live.edits[0]["step"], ParamEdit.model_validate(live.edits[0]["edit"]))
    replay.run()
    assert np.array_equal(live._z, replay._z)


@pytest.mark.parametrize("saturated", [False, True])
def test_fused_rates_equal_the_modules_laws(saturated):
    """The hot loop's one-product form of (8), (10), (13) equals calling the modules directly."""
    from rsv_engine.control.differentiator import td_rates
    from rsv_engine.control.kinetics import kinetic_law
    from rsv_engine.control.observer import eso_rates
    from rsv_engine.plant.vessel import course

    sc = get_preset("paper")
    if saturated:
        sc = sc.model_copy(update={"vessel": sc.vessel.model_copy(update={"tau_u_max_n": 2.0, "tau_r_max_nm": 0.1})})
    sim = Simulation(sc)
    rng = np.random.default_rng(7)
    z = rng.normal(size=sim._z.shape)
    z[3] = np.abs(z[3]) + 0.3  # cruising surge
    cmd = rng.normal(size=(2, sim.n))
    tw = sim.disturbance(3.0)
    dz, tau = sim._rates(z, tw, cmd, np.zeros(sim.n))
    gn, vp = sc.gains, sim.vessel
    o, c, d = gn.observer, gn.control, gn.differentiator
    _, U = course(z[3], z[4])
    meas = np.stack([U, z[5]])
    lim = None if not saturated else np.array([[2.0], [0.1]])
    tau_ref = np.stack([
        kinetic_law(U, z[7], z[9], z[13], mass=vp.m_u, k1=c.k1, k2=c.k2, a=c.a, b=c.b,
                    limit=None if lim is None else 2.0),
        kinetic_law(z[5], z[8], z[10], z[14], mass=vp.m_r, k1=c.k3, k2=c.k4, a=c.a, b=c.b,
                    limit=None if lim is None else 0.1),
    ])
    np.testing.assert_allclose(tau, tau_ref, rtol=1e-12, atol=1e-12)
    td = td_rates(z[7:9], z[9:11], cmd, k1=d.k1, k2=d.k2, k3=d.k3)
    eso = eso_rates(z[11:13], z[13:15], meas, tau_ref / np.array([[vp.m_u], [vp.m_r]]), k1=o.k1, k2=o.k2,
                    k3=o.k3, k4=o.k4, k0=o.k0, a=o.a, b=o.b)
    np.testing.assert_allclose(dz[7:9], td[0], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(dz[9:11], td[1], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(dz[11:13], eso[0], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(dz[13:15], eso[1], rtol=1e-10, atol=1e-12)
    if saturated:
        assert np.any(np.abs(tau_ref) >= np.array([[2.0], [0.1]]) - 1e-12)  # saturation really engaged


def test_fleet_in_a_non_convex_harbour_stays_inside_and_reaches_its_targets():
    sim = Simulation(get_preset("harbour").model_copy(update={"duration_s": 90.0}))
    s = sim.run()
    assert s["invariants"]["max_outside_m"] <= 0.5
    d = np.hypot(*(sim.positions - sim.state().target).T)
    assert np.median(d) < 3.0  # most boats sit at their (possibly projected) centroids
    assert sim.partition is not None and np.isclose(sim.partition.masses.sum(), sim._region.area, rtol=1e-9)


def test_vehicle_far_below_its_reserve_heads_home_at_a_bounded_speed():
    """Started outside the safe set (h_en ~ -300 mV), the QP alone would ask for ~375 m/s; the run stays finite."""
    sc = lone_vehicle(energy_mv=3300.0, duration_s=60.0).model_copy(
        update={"vehicles": [VehicleSpec(id="boat", position=(90.0, 90.0), energy_mv=3300.0, station="home")]})
    sim = Simulation(sc)
    s = sim.run()
    assert np.isfinite(sim._z).all()
    assert s["events"][0]["to"] == "RETURN" and s["events"][0]["t_s"] < 0.1
    assert s["alerts"] and "energy margin" in s["alerts"][0]["message"]
    assert np.hypot(*(sim.positions[0] - (10.0, 10.0))) < np.hypot(80.0, 80.0) - 30.0  # well on its way home
    assert sim.state().U.max() <= 2.0 + 0.2


def test_fleet_columns_hold_what_state_holds_and_batches_complete_the_same():
    """The recorder's snapshot: fleet_columns() rows are state()'s FLEET_SCALARS and target, exactly; raw rows
    completed as a (K, 24, N) batch (complete_fleet_columns) equal each sample completed alone."""
    from rsv_engine.log.logfile import FLEET_SCALARS
    from rsv_engine.sim.simulation import complete_fleet_columns

    sim = Simulation(get_preset("paper").model_copy(update={"duration_s": 3.0}))
    raws, full = [], []
    while not sim.done:
        sim.advance(7)
        cols, modes = sim.fleet_columns()
        st = sim.state()
        for k, name in enumerate(FLEET_SCALARS):
            assert np.array_equal(cols[k], getattr(st, name)), name
        assert np.array_equal(cols[22:24].T, st.target)
        assert [m.name for m in map(Mode, modes)] == list(st.modes)
        raws.append(sim.fleet_columns(derived=False)[0])
        full.append(cols)
    assert np.array_equal(complete_fleet_columns(np.stack(raws)), np.stack(full))
