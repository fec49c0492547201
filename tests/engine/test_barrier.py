"""Energy barrier functions and the QP of eq. (5)."""

import numpy as np
import pytest

from rsv_engine.control.barrier import (
    K_LAND,
    EnergyBarrier,
    EnergyQP,
    SafetyFilter,
    project_single_constraint,
    surge_cap,
)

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


def _crowded_filter(rng, n=60):
    """A SafetyFilter planned for n boats in a 30 m square with its four sides as coast."""
    p = rng.uniform(0.5, 29.5, (n, 2))
    corners = np.array([[0.0, 0.0], [30.0, 0.0], [30.0, 30.0], [0.0, 30.0]])
    segments = np.stack([corners, np.roll(corners, -1, axis=0)], axis=1)  # (4, 2, 2)
    dist = np.stack([p[:, 1], 30.0 - p[:, 0], 30.0 - p[:, 1], p[:, 0]], axis=1)[:, :K_LAND]
    idx = np.tile(np.arange(K_LAND), (n, 1))
    f = SafetyFilter(n, land_alpha_per_s=2.0, collision_alpha_per_s=1.0, d_safe_m=2.0)
    assert f.plan(p, (dist, idx), np.full(n, 2.0), np.full(n, 1.5), np.full(n, 0.3), land_segments=segments)
    return f, p


def test_rows_and_solve_of_a_subset_are_those_of_the_whole_fleet():
    """The compiled engine evaluates only the flagged boats' rows (idx): the same values and the same QPs."""
    rng = np.random.default_rng(7)
    full, p = _crowded_filter(rng)
    sub, _ = _crowded_filter(np.random.default_rng(7))
    clearance, on_land = np.full(len(p), 2.0), np.zeros(len(p), dtype=bool)
    q_c = rng.normal(scale=1.5, size=p.shape)
    n_en = rng.normal(scale=0.4, size=p.shape)
    b_en = rng.normal(size=len(p))
    q0 = project_single_constraint(q_c, n_en, b_en)
    A, b = full.rows(p, clearance, on_land)
    viol = (np.einsum("nkd,nd->nk", A, q0) - b > 1e-9).any(axis=1)
    assert viol.sum() >= 5 and (~viol).any()
    idx = np.flatnonzero(viol | (rng.random(len(p)) < 0.2))  # a superset of the violators, as the kernel flags
    A_s, b_s = sub.rows(p, clearance, on_land, idx=idx)
    assert np.array_equal(A_s, A[idx]) and np.array_equal(b_s, b[idx])
    for _ in range(3):  # warm-started solvers: the same calls in the same order give the same iterates
        q_full, alerts_full = full.solve(q0, q_c, n_en, b_en, A, b)
        q_sub, alerts_sub = sub.solve(q0, q_c, n_en, b_en, A_s, b_s, idx=idx)
        assert np.array_equal(q_full, q_sub) and alerts_full == alerts_sub
        assert full.qp_solves == sub.qp_solves > 0
        q_c = q_c + 0.05


def test_surge_cap_keeps_the_motion_along_the_heading_inside_every_row():
    """The cap is the largest U >= 0 with A . U (cos psi, sin psi) <= b for every row: exact on a row the
    heading points into, none along a row's boundary or away from it, zero where the row is already at or
    past its boundary and the heading points into it."""
    rng = np.random.default_rng(7)
    n, k = 400, 5
    A = rng.normal(size=(n, k, 2))
    A /= np.hypot(A[..., 0], A[..., 1])[..., None]
    b = rng.normal(0.3, 0.5, size=(n, k))
    b[:, -1] = np.inf  # an unused row
    A[:, -1] = 0.0
    psi = rng.uniform(-np.pi, np.pi, n)
    c, s = np.cos(psi), np.sin(psi)
    cap = surge_cap(c, s, A, b)
    ah = A[..., 0] * c[:, None] + A[..., 1] * s[:, None]
    for U in (np.minimum(cap, 5.0), np.minimum(cap, 5.0) * rng.uniform(0, 1, n)):
        v = U[:, None] * np.stack([c, s], axis=1)
        lhs = np.einsum("nkd,nd->nk", A, v)
        ok = (lhs <= np.maximum(b, 0.0) + 1e-12) | (ah <= 1e-9)
        assert ok.all()  # every row that the heading points into is met (at its boundary where b <= 0)
    finite = np.isfinite(cap)
    assert finite.any() and (~finite).any()
    # a finite cap is tight: a little more surge breaks one of the rows
    v = (cap[finite] * 1.001 + 1e-9)[:, None] * np.stack([c[finite], s[finite]], axis=1)
    over = np.einsum("nkd,nd->nk", A[finite], v) > np.maximum(b[finite], 0.0)
    assert over.any(axis=1).all()
    assert np.all(cap[(ah > 1e-9).any(axis=1) & (np.where(ah > 1e-9, b, 1.0) <= 0).any(axis=1)] == 0.0)
    # no rows: no cap
    assert np.isinf(surge_cap(c[:3], s[:3], np.zeros((3, 0, 2)), np.zeros((3, 0)))).all()
