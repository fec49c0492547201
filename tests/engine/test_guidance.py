"""Position guidance (4): the saturated pull, the norm saturation and the dirty derivative."""

import numpy as np
import pytest

from rsv_engine.control.guidance import DirtyDerivative, nominal_velocity, saturate_norm


def test_saturate_norm_scales_long_rows_only():
    v = np.array([[3.0, 4.0], [0.3, 0.4], [0.0, 0.0], [-6.0, 8.0]])
    out = saturate_norm(v, 1.0)
    np.testing.assert_allclose(out[0], [0.6, 0.8])
    np.testing.assert_array_equal(out[1], v[1])  # already below the limit: unchanged
    np.testing.assert_array_equal(out[2], [0.0, 0.0])
    np.testing.assert_allclose(np.hypot(*out[3]), 1.0)
    np.testing.assert_allclose(out[3] / np.hypot(*out[3]), v[3] / 10.0)  # direction kept


def test_saturate_norm_with_a_zero_limit_is_exactly_zero_never_nan():
    v = np.array([[3.0, 4.0], [0.0, 0.0]])
    out = saturate_norm(v, 0.0)
    assert np.isfinite(out).all()
    np.testing.assert_array_equal(out, np.zeros((2, 2)))


def test_nominal_velocity_formula():
    p, target = np.array([[3.0, 4.0], [0.0, 0.0]]), np.array([[0.0, 0.0], [0.0, 0.0]])
    ff = np.array([[0.1, 0.2], [0.3, 0.4]])
    q = nominal_velocity(p, target, ff, np.array([True, False]), k_q=2.0, delta_q=1.0)
    np.testing.assert_allclose(q[0], -2.0 * np.array([3.0, 4.0]) / np.sqrt(26.0) + [0.1, 0.2])
    np.testing.assert_array_equal(q[1], [0.0, 0.0])  # on target, no feed-forward for this one


def test_dirty_derivative_follows_the_exact_first_order_filter():
    tau, dt = 0.5, 0.01
    f = DirtyDerivative(np.array([0.0]), tau)
    for k in range(1, 101):
        rate = f.update(np.array([1.0]), dt)  # a unit step held
        xi = 1.0 - np.exp(-k * dt / tau)
        assert f.xi[0] == pytest.approx(xi, rel=1e-12)
        assert rate[0] == pytest.approx((1.0 - (1.0 - np.exp(-(k - 1) * dt / tau))) / tau, rel=1e-12)


def test_dirty_derivative_of_a_ramp_converges_to_its_slope():
    f, dt = DirtyDerivative(np.array([0.0]), 0.2), 0.01
    for k in range(1, 401):
        rate = f.update(np.array([0.7 * k * dt]), dt)
    # Steady state of the sampled filter: s_k - xi_{k-1} = c dt / (1 - exp(-dt / tau)), i.e. the slope times
    # 1 + dt / (2 tau) + O(dt^2): a sample-and-hold lag of half a step.
    assert rate[0] == pytest.approx(0.7 * dt / (0.2 * (1.0 - np.exp(-dt / 0.2))), rel=1e-7)  # e^-20 left
    assert rate[0] == pytest.approx(0.7 * (1 + dt / 0.4), rel=1e-3)


def test_angular_dirty_derivative_wraps_across_plus_minus_pi():
    f = DirtyDerivative(np.array([np.pi - 0.05]), 0.2, angular=True)
    rate = f.update(np.array([-np.pi + 0.05]), 0.01)  # +0.1 rad across the cut, not -2 pi + 0.1
    assert rate[0] == pytest.approx(0.1 / 0.2)


def test_dirty_derivative_reset_all_or_masked():
    f = DirtyDerivative(np.zeros((2, 2)), 0.5)
    f.update(np.ones((2, 2)), 0.01)
    f.reset(np.full((2, 2), 5.0), mask=np.array([True, False]))
    np.testing.assert_array_equal(f.xi[0], [5.0, 5.0])
    assert f.xi[1, 0] == pytest.approx(1.0 - np.exp(-0.02))
    np.testing.assert_array_equal(f.rate[0], [0.0, 0.0])
    f.reset(np.full((2, 2), 3.0))
    np.testing.assert_array_equal(f.xi, np.full((2, 2), 3.0))
    np.testing.assert_array_equal(f.rate, np.zeros((2, 2)))
