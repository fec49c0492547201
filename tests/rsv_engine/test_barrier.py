"""Energy barrier functions and the QP of eq. (5)."""

import numpy as np
import pytest

from rsv_engine.barrier import EnergyBarrier, EnergyQP, project_single_constraint

BARRIER = EnergyBarrier(e_min_mv=3000, e_max_mv=4200, reserve_mv=524, discharge_mv_per_s=0.2,
                        return_speed_m_per_s=0.5)


def test_h_en_is_energy_minus_reserve_and_trip_home():
    p = np.array([[2.0, 85.0], [32.0, 45.0]])
    station = np.array([[2.0, 85.0], [2.0, 5.0]])
    h_en, n, h = BARRIER.evaluate(p, np.array([3600.0, 3600.0]), station, np.array([1.0, 1.0]))
    assert h_en[0] == pytest.approx(3600 - 3000 - 524)  # at the station: only the reserve
    assert h_en[1] == pytest.approx(3600 - 3000 - 524 - 0.4 * (50.0 - 1.0))
    np.testing.assert_allclose(n[0], 0.0)
    np.testing.assert_allclose(n[1], 0.4 * np.array([30.0, 40.0]) / 50.0)
    np.testing.assert_allclose(h, np.minimum(h_en, 4200 - 3600))


def test_gradient_of_eps_matches_finite_differences():
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 100, (20, 2))
    st = rng.uniform(0, 100, (20, 2))
    rad = np.full(20, 1.0)
    e = np.full(20, 3700.0)
    _, n, _ = BARRIER.evaluate(p, e, st, rad)
    for k in range(2):
        dp = np.zeros(2)
        dp[k] = 1e-6
        hp, _, _ = BARRIER.evaluate(p + dp, e, st, rad)
        hm, _, _ = BARRIER.evaluate(p - dp, e, st, rad)
        np.testing.assert_allclose(-(hp - hm) / 2e-6, n[:, k], atol=1e-6)


def test_closed_form_qp_equals_osqp():
    rng = np.random.default_rng(3)
    n_veh = 40
    q_c = rng.normal(size=(n_veh, 2))
    n = rng.normal(size=(n_veh, 2))
    n[:5] = 0.0  # inside the charging disk: unconstrained
    bound = rng.normal(size=n_veh)
    closed = project_single_constraint(q_c, n, bound)
    osqp_sol = EnergyQP(n_veh, method="osqp").solve(q_c, n, bound)
    np.testing.assert_allclose(closed, osqp_sol, atol=1e-6)
    active = np.einsum("ij,ij->i", n, q_c) > bound
    assert active.any() and (~active).any()  # both cases are exercised
    np.testing.assert_allclose(closed[~active], q_c[~active])
    constrained = np.abs(n).sum(axis=1) > 0
    assert np.all(np.einsum("ij,ij->i", n, closed)[constrained] <= bound[constrained] + 1e-12)


def test_osqp_with_speed_limit_satisfies_every_constraint():
    rng = np.random.default_rng(4)
    q_c = rng.normal(scale=2.0, size=(10, 2))
    n = rng.normal(size=(10, 2))
    bound = rng.uniform(-0.5, 1.0, size=10) * np.abs(n).sum(axis=1)  # feasible inside the box
    qp = EnergyQP(10, speed_limit_m_per_s=1.0)
    for _ in range(3):  # set up once, updated per call
        q = qp.solve(q_c, n, bound)
        assert np.all(np.abs(q) <= 1.0 + 1e-5)
        assert np.all(np.einsum("ij,ij->i", n, q) <= bound + 1e-5)
        bound = bound + 0.1


def test_infeasible_qp_warns_and_falls_back_to_the_energy_projection():
    q_c, n, bound = np.array([[2.0, 0.0]]), np.array([[1.0, 0.0]]), np.array([-5.0])  # needs q_x <= -5
    with pytest.warns(UserWarning, match="falling back"):
        q = EnergyQP(1, speed_limit_m_per_s=1.0).solve(q_c, n, bound)
    np.testing.assert_allclose(q, project_single_constraint(q_c, n, bound))
