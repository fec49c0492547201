"""Each phase of the compiled step against the numpy function it mirrors, on its own (the end-to-end oracle,
test_compiled.py, holds the whole step to the numpy step; these say which phase departs when it fails).

In this process numpy's SIMD loops are on: where a phase calls an elementary function that numpy may take from
its own SIMD loop (hypot, sin, cos) and the kernel from the C library, the two may differ in the last bit, so
those phases are held within a few ulps (the oracle, with the SIMD dispatch off, checks bit for bit). Phases of
plain arithmetic, sqrt and comparisons are held exactly.
"""

from __future__ import annotations

import numpy as np
import pytest

from rsv_engine.control.barrier import surge_cap
from rsv_engine.sim import compiled, state

pytestmark = pytest.mark.skipif(not compiled.available(), reason="numba is not installed")

RTOL = 1e-13  # a few ulps, for the phases with elementary functions (see the module's docstring)


@pytest.fixture(scope="module")
def sim():
    from rsv_engine.mission.presets import get_preset
    from rsv_engine.sim.simulation import Simulation

    sc = get_preset("paper").model_copy(update={"engine": "numpy", "duration_s": 1.0})
    s = Simulation(sc)
    s.run(until_s=0.2)  # filters and observers away from their initial values
    return s


def test_the_kernel_was_compiled_with_the_layout_of_state_py():
    """numba's cache keys on compiled.py's source only: a stale kernel would index z with old row numbers."""
    assert compiled._layout() == compiled._layout.py_func()


def test_the_fleet_rows_follow_the_log_format():
    from rsv_engine.log.logfile import FLEET_SCALARS

    names = {
        "x": state.F_X, "y": state.F_Y, "psi_b": state.F_PSI_B, "psi": state.F_PSI, "beta": state.F_BETA,
        "u": state.F_U, "v": state.F_V, "r": state.F_R, "U": state.F_SPEED, "E": state.F_E, "h_en": state.F_H_EN,
        "h": state.F_H, "tau_u": state.F_TAU_U, "tau_r": state.F_TAU_R, "U_c": state.F_UC, "r_c": state.F_RC,
        "U_c_hat": state.F_UC_HAT, "r_c_hat": state.F_RC_HAT, "U_hat": state.F_U_HAT, "g_u_hat": state.F_GU_HAT,
        "r_hat": state.F_R_HAT, "g_r_hat": state.F_GR_HAT,
    }  # fmt: skip
    assert [names[n] for n in FLEET_SCALARS] == list(range(state.N_FLEET_SCALARS))
    z_rows = {"x": state.X, "y": state.Y, "psi_b": state.PSI_B, "u": state.SURGE, "v": state.SWAY,
              "r": state.YAW_RATE, "E": state.ENERGY, "U_c_hat": state.UC_HAT, "r_c_hat": state.RC_HAT,
              "U_hat": state.U_HAT, "g_u_hat": state.GU_HAT, "r_hat": state.R_HAT, "g_r_hat": state.GR_HAT}
    assert state.FLEET_Z_ROWS.tolist() == [z_rows.get(n, -1) for n in FLEET_SCALARS]


def test_energy_barriers_mirror_the_battery_and_the_energy_barrier():
    from rsv_engine.control.barrier import EnergyBarrier
    from rsv_engine.plant.battery import energy_rate, inside_station

    rng = np.random.default_rng(1)
    n = 300
    z = np.zeros((state.N_STATES, n))
    z[[state.X, state.Y]] = rng.uniform(-50.0, 50.0, (2, n))
    z[state.ENERGY] = rng.uniform(3300.0, 4200.0, n)
    z[state.ENERGY, :10] = 4100.0  # exactly full
    station = rng.uniform(-50.0, 50.0, (n, 2))
    station[:40] = z[[state.X, state.Y], :40].T + rng.uniform(-3.0, 3.0, (40, 2))  # some inside their disk
    radius = rng.uniform(2.0, 5.0, n)
    may = rng.random(n) < 0.8
    anchor = np.where(rng.random((n, 1)) < 0.5, station, rng.uniform(-50.0, 50.0, (n, 2)))
    anchor[:5] = z[[state.X, state.Y], :5].T  # at the anchor: |d| = 0
    offset = np.where(rng.random(n) < 0.5, 0.0, rng.uniform(0.0, 80.0, n))
    wait = np.where(rng.random(n) < 0.8, 0.0, rng.uniform(0.0, 200.0, n))
    bar = EnergyBarrier(e_min_mv=3200.0, e_max_mv=4100.0, reserve_mv=200.0, discharge_mv_per_s=0.4,
                        return_speed_m_per_s=0.5)
    prm = np.zeros(state.N_PRM)
    prm[state.P_EMIN], prm[state.P_EMAX], prm[state.P_RES] = bar.e_min_mv, bar.e_max_mv, bar.reserve_mv
    prm[state.P_KDIS], prm[state.P_KCHG] = bar.discharge_mv_per_s, 2.5
    prm[state.P_SLOPE] = bar.discharge_mv_per_s / bar.return_speed_m_per_s

    inside, e_dot, h_en, h, n0, n1 = (np.empty(n, dtype=bool), *(np.empty(n) for _ in range(5)))
    unused_b, unused_f, unused_p = np.zeros(n, dtype=bool), np.zeros(n), np.zeros((n, 2))
    plan = compiled.Plan(modes=np.zeros(n, dtype=np.int8), active=unused_b, direct=unused_b, may_charge=may,
                         alerted=unused_b, targets=unused_p, goal=unused_p, anchor=anchor, offset=offset,
                         station=station, radius=radius, wait_mv=wait, row_mv=unused_f, target_now=unused_p)
    compiled._energy_barriers(z, plan, prm, inside, e_dot, h_en, h, n0, n1)

    p, energy = z[[state.X, state.Y]].T, z[state.ENERGY]
    ref_inside = inside_station(p, station, radius) & may
    ref_e_dot = energy_rate(energy, ref_inside, e_max_mv=bar.e_max_mv, discharge_mv_per_s=0.4, charge_mv_per_s=2.5)
    h_trip, grad, _ = bar.evaluate(p, energy, anchor, radius, offset)
    ref_h_en = h_trip - wait
    assert np.array_equal(inside, ref_inside) and ref_inside.any() and not ref_inside.all()
    assert np.array_equal(e_dot, ref_e_dot)
    np.testing.assert_allclose(h_en, ref_h_en, rtol=RTOL, atol=1e-10)
    np.testing.assert_allclose(h, np.minimum(ref_h_en, bar.e_max_mv - energy), rtol=RTOL, atol=1e-10)
    np.testing.assert_allclose(np.stack([n0, n1], axis=1), grad, rtol=RTOL, atol=1e-15)


def test_next_mode_mirrors_next_modes():
    from rsv_engine.control.modes import next_modes

    trig, full = 150.0, 4050.0
    grid = [(m, he, e, ins) for m in range(4) for he in (100.0, 150.0, 151.0) for e in (4000.0, 4050.0, 4100.0)
            for ins in (False, True)]
    modes = np.array([g[0] for g in grid], dtype=np.int8)
    h_en = np.array([g[1] for g in grid])
    energy = np.array([g[2] for g in grid])
    inside = np.array([g[3] for g in grid])
    ref = next_modes(modes, h_en, energy, inside, trigger_mv=trig, full_mv=full)
    got = [compiled._next_mode(int(m), float(a), float(e), bool(i), trig, full)
           for m, a, e, i in zip(modes, h_en, energy, inside, strict=True)]
    assert got == ref.tolist()
    assert set(ref.tolist()) == {0, 1, 2, 3} and (ref != modes).any() and (ref == modes).any()


def test_covered_mirrors_the_coverage_check_with_its_hysteresis():
    rng = np.random.default_rng(2)
    z = np.zeros((state.N_STATES, 20))
    prm = np.zeros(state.N_PRM)
    prm[state.P_COV_TOL], prm[state.P_COV_TOL_LOST] = 1.0, 1.25
    for trial in range(200):
        targets = rng.uniform(0.0, 10.0, (20, 2))
        z[[state.X, state.Y]] = (targets + rng.uniform(-1.0, 1.0, (20, 2)) * rng.choice([0.5, 0.8, 1.0])).T
        covered = bool(trial % 2)
        tol = 1.25 if covered else 1.0  # scenario tolerance x (1 + COVERAGE_LOST_MARGIN) once achieved
        ref = bool(np.hypot(*(z[[state.X, state.Y]] - targets.T)).max() <= tol)
        assert compiled._covered(z, targets, covered, prm) == ref


def test_guidance_helpers_mirror_guidance_and_the_energy_qp():
    from rsv_engine.control.barrier import project_single_constraint
    from rsv_engine.control.guidance import DirtyDerivative, nominal_velocity, saturate_norm

    rng = np.random.default_rng(3)
    n, dt, tau = 200, 0.01, 0.3
    p, goal, target = (rng.uniform(-20.0, 20.0, (n, 2)) for _ in range(3))
    use = rng.random(n) < 0.6
    filt = DirtyDerivative(rng.uniform(-20.0, 20.0, (n, 2)), tau)
    xi0 = filt.xi.copy()
    factor = 1.0 - np.exp(-dt / tau)
    rate = filt.update(target, dt)
    got = np.array([[compiled._dirty_derivative(target[i, c], xi0[i, c], tau, factor) for c in range(2)]
                    for i in range(n)])  # (n, 2, [rate, xi])
    assert np.array_equal(got[..., 0], rate) and np.array_equal(got[..., 1], filt.xi)
    for limit in (0.0, 0.3, 5.0):
        ref = saturate_norm(rate, limit)
        sat = np.array([compiled._saturate_norm(rate[i, 0], rate[i, 1], limit) for i in range(n)])
        np.testing.assert_allclose(sat, ref, rtol=RTOL, atol=0.0)
        if limit == 0.0:
            assert not sat.any()
    ff = saturate_norm(rate, 0.3)
    q_c = nominal_velocity(p, goal, ff, use, k_q=0.7, delta_q=2.0)
    got_q = np.array([compiled._nominal_velocity(p[i, 0], p[i, 1], goal[i, 0], goal[i, 1], ff[i, 0], ff[i, 1],
                                                 bool(use[i]), 0.7, 2.0) for i in range(n)])
    assert np.array_equal(got_q, q_c)
    normal = rng.normal(size=(n, 2)) * (rng.random((n, 1)) < 0.8)  # some rows unconstrained (n = 0)
    bound = rng.normal(size=n)
    ref_q = project_single_constraint(q_c, normal, bound)
    got_p = np.array([compiled._project_single_constraint(q_c[i, 0], q_c[i, 1], normal[i, 0], normal[i, 1],
                                                          bound[i]) for i in range(n)])
    assert np.array_equal(got_p, ref_q) and not np.array_equal(ref_q, q_c)


def test_yaw_helpers_mirror_the_yaw_guidance():
    from rsv_engine.control.guidance import DirtyDerivative
    from rsv_engine.control.yaw import course_command, yaw_rate_command

    rng = np.random.default_rng(4)
    n, dt, tau = 300, 0.01, 0.2
    q = rng.normal(size=(n, 2)) * rng.choice([0.01, 1.0], (n, 1))
    previous = rng.uniform(-np.pi, np.pi, n)
    ref_psi_c = course_command(q, previous, hold_speed_m_per_s=0.05)
    sat = np.zeros((3, n))
    sat[0:2] = q.T
    psi_c = previous.copy()
    compiled._course_command(sat, psi_c, 0.05, compiled._ATAN2_LOOP, np.empty(7, dtype=np.int64))
    assert np.array_equal(psi_c, ref_psi_c) and (psi_c == previous).any() and (psi_c != previous).any()

    filt = DirtyDerivative(rng.uniform(-4.0, 4.0, n), tau, angular=True)
    xi0 = filt.xi.copy()
    rate = filt.update(ref_psi_c, dt)
    factor = 1.0 - np.exp(-dt / tau)
    got = np.array([compiled._dirty_derivative_angular(ref_psi_c[i], xi0[i], tau, factor) for i in range(n)])
    assert np.array_equal(got[:, 0], rate) and np.array_equal(got[:, 1], filt.xi)

    psi = rng.uniform(-7.0, 7.0, n)
    beta_rate = rng.normal(size=n)
    ref_r = yaw_rate_command(psi, ref_psi_c, beta_rate, rate, k_r=0.8, delta_r=0.3, r_max=0.5)
    got_r = np.array([compiled._yaw_rate_command(psi[i], ref_psi_c[i], beta_rate[i], rate[i], 0.8, 0.3, 0.5)
                      for i in range(n)])
    assert np.array_equal(got_r, ref_r) and (np.abs(ref_r) == 0.5).any()


def test_course_mirrors_the_vessels_course():
    from rsv_engine.plant.vessel import course

    rng = np.random.default_rng(5)
    n = 500
    u = rng.choice([-0.1, 0.0, 0.04, 0.1, 0.3, 2.0], n) * rng.random(n)
    v = rng.normal(scale=0.3, size=n)
    beta, U, x, a = (np.empty(n) for _ in range(4))
    compiled._course(u, v, beta, U, x, a, compiled._ATAN2_LOOP, np.empty(7, dtype=np.int64))
    ref_beta, ref_U = course(u, v)
    assert np.array_equal(beta, ref_beta)
    np.testing.assert_allclose(U, ref_U, rtol=RTOL, atol=1e-300)


def test_disturbance_mirrors_disturbance_at_times(sim):
    d = sim.disturbance
    params = compiled.CompiledStep(sim).params
    assert params.d_amp.size > 0  # the paper's disturbance has terms
    tw = np.empty((3, sim.n))
    for t in (0.0, 0.37, 12.5, 1234.56):
        compiled._disturbance(t, params, tw)
        np.testing.assert_allclose(tw, d.at_times(np.array([t]))[0], rtol=RTOL, atol=1e-15)


def test_rates_mirror_the_simulations_rates(sim):
    rng = np.random.default_rng(6)
    n = sim.n
    step = compiled.CompiledStep(sim)
    z = sim._z + rng.normal(scale=0.05, size=sim._z.shape)
    tw = rng.normal(scale=0.5, size=(3, n))
    cmd = rng.normal(scale=0.5, size=(2, n))
    e_dot = rng.normal(size=n)
    ref_dz, ref_tau = sim._rates(z, tw, cmd, e_dot)
    dz, tau = np.empty_like(z), np.empty((2, n))
    scratch = (np.empty((2, 3, 2, n)), np.empty((state.N_EXPONENTS, 2, n)), np.empty(7, dtype=np.int64),
               np.empty((4, n)), np.empty((state.N_TERMS + state.N_LAWS, n)))
    compiled._rates(z[None], 0, dz, tw, cmd[0].copy(), cmd[1].copy(), e_dot, step.params, tau, np.zeros(n), False,
                    scratch)
    np.testing.assert_allclose(tau, ref_tau, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(dz, ref_dz, rtol=1e-12, atol=1e-12)


def test_planned_rows_violated_flags_the_boats_whose_rows_q_violates():
    """_planned_rows_violated against barrier.SafetyFilter.rows and its solve's viol > 1e-9 test, on a crowded
    fleet near the coast (keep-in and keep-apart rows planned)."""
    from rsv_engine.mission.presets import random_fleet
    from rsv_engine.sim.simulation import Simulation

    sc = random_fleet(40, seed=3, size_m=80.0).model_copy(update={"engine": "numpy", "duration_s": 2.0})
    s = Simulation(sc)
    rng = np.random.default_rng(7)
    checked = flagged = 0
    while not s.done and checked < 400:
        s.advance(5)
        if not s._extra_constraints_near:
            continue
        saf = s.safety
        p = s._z[[state.X, state.Y]].T
        A, b = saf.rows(p, s._keep_clear, s._on_land)
        segs = np.ascontiguousarray(saf.segments if saf.segments.shape[0] else compiled._NO_SEGMENTS, dtype=float)
        prm = compiled.CompiledStep(s).params.prm
        safety = compiled.Safety(seg=saf._seg, nb=saf._nb, segments=segs,
                                 keep_clear=np.ascontiguousarray(s._keep_clear, dtype=float), on_land=s._on_land)
        q = rng.normal(scale=1.0, size=(s.n, 2))
        psi = rng.uniform(-np.pi, np.pi, s.n)
        viol = (np.einsum("nkd,nd->nk", A, q) - b).max(axis=1)
        # ... or the surge along the heading (barrier.surge_cap) would break a row
        u_pred = np.maximum(0.0, q[:, 0] * np.cos(psi) + q[:, 1] * np.sin(psi))
        over = u_pred - surge_cap(np.cos(psi), np.sin(psi), A, b)
        for i in range(s.n):
            got = compiled._planned_rows_violated(i, q[i, 0], q[i, 1], psi[i], s._z, safety, prm)
            # away from the thresholds, where the last bits cannot decide
            if abs(viol[i] - 1e-9) > 1e-6 and not (np.isfinite(over[i]) and abs(over[i]) < 1e-6):
                assert got == (viol[i] > 1e-9 or over[i] > 0), (i, viol[i], over[i])
            checked += 1
            flagged += got
    assert checked >= 100 and 0 < flagged < checked
