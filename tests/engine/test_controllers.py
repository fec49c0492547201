"""Tracking differentiator (8), fixed-time ESO (10) and kinetic law (13) on analytic cases."""

import numpy as np
import pytest

from rsv_engine._math import sig
from rsv_engine.control.differentiator import td_rates
from rsv_engine.control.kinetics import kinetic_law
from rsv_engine.control.observer import eso_rates
from rsv_engine.mission.scenario import VesselSpec
from rsv_engine.plant.vessel import VesselParams, course, hidden_forces


def rk4(f, y, t, dt):
    k1 = f(y, t)
    k2 = f(y + 0.5 * dt * k1, t + 0.5 * dt)
    k3 = f(y + 0.5 * dt * k2, t + 0.5 * dt)
    k4 = f(y + dt * k3, t + dt)
    return y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def test_sig_is_odd_power():
    x = np.array([-8.0, -1.0, 0.0, 0.5, 4.0])
    np.testing.assert_allclose(sig(x, 1 / 3), np.sign(x) * np.abs(x) ** (1 / 3))
    np.testing.assert_allclose(sig(x, 0.0)[[0, 1, 3, 4]], [-1, -1, 1, 1])


def test_differentiator_tracks_sine_and_its_derivative():
    def f(y, t):
        a, b = td_rates(y[0:1], y[1:2], np.array([np.sin(t)]), k1=10.0, k2=10.0, k3=2.5)
        return np.concatenate([a, b])

    y, dt, worst = np.zeros(2), 1e-3, np.zeros(2)
    for k in range(int(12 / dt)):
        t = k * dt
        y = rk4(f, y, t, dt)
        if t > 5.0:
            worst = np.maximum(worst, np.abs(y - [np.sin(t + dt), np.cos(t + dt)]))
    assert worst[0] < 5e-3
    assert worst[1] < 5e-2


@pytest.mark.parametrize("initial_error", [0.3, 3.0, 30.0])
def test_eso_estimates_lumped_disturbance_within_fixed_time(initial_error):
    """x' = g(t) + u/m; from any initial error the estimate of g settles in a time that does not grow with it."""
    m, dt = 2.0, 0.01

    def g(t):
        return 0.5 + 0.3 * np.sin(0.2 * t) + 0.2 * np.cos(0.5 * t)

    def f(y, t):
        u = 2.0 * np.sin(t)
        xh, gh = eso_rates(y[1:2], y[2:3], y[0:1], np.array([u / m]), k1=20, k2=20, k3=100, k4=100, k0=0.05,
                           a=0.9, b=1.1)
        return np.concatenate([[g(t) + u / m], xh, gh])

    y = np.array([0.0, initial_error, g(0.0) + initial_error])  # both estimates start wrong by initial_error
    errs = []
    for k in range(int(20 / dt)):
        y = rk4(f, y, k * dt, dt)
        errs.append((k * dt + dt, abs(y[2] - g(k * dt + dt))))
    e = np.array(errs)
    # Fixed-time: the same settling bound (2 s) for initial errors spanning two decades.
    assert e[e[:, 0] > 2.0, 1].max() < 0.02
    assert e[0, 1] > 0.5 * initial_error  # the estimate of g really started wrong by about initial_error


def test_eso_negative_k0_feedback_reading_beats_printed_sign():
    """[reading] SPEC 9: '- k0 sign' estimates better than the printed '+ k0 sign' (k0 large to show it)."""

    def run(k0):
        dt, y, worst = 0.01, np.array([0.0, 0.0, 0.0]), 0.0
        for k in range(2000):
            xh, gh = eso_rates(y[1:2], y[2:3], y[0:1], np.zeros(1), k1=20, k2=20, k3=100, k4=100, k0=k0,
                               a=0.9, b=1.1)
            y = y + dt * np.concatenate([[0.4], xh, gh])
            if k > 500:
                worst = max(worst, abs(y[2] - 0.4))
        return worst

    assert run(2.0) < run(-2.0)


def test_kinetic_law_with_eso_and_td_tracks_a_speed_step():
    """Surge-only CyberShip II with a constant 0.5 N current: U follows a 0 -> 0.5 m/s step."""
    vp = VesselParams.from_spec(VesselSpec())
    dt = 0.01
    # state: u, U_c_hat, U_c_dot, U_hat, g_hat
    y = np.zeros(5)

    def f(y, t, cmd=0.5):
        u = y[0:1]
        tau = kinetic_law(u, y[1:2], y[2:3], y[4:5], mass=vp.m_u, k1=1.0, k2=1.0, a=0.9, b=1.1)
        w = np.stack([u, np.zeros(1), np.zeros(1)])
        f_u = hidden_forces(w, vp)[0]
        a_td, b_td = td_rates(y[1:2], y[2:3], np.array([cmd]), k1=10, k2=10, k3=2.5)
        a_o, b_o = eso_rates(y[3:4], y[4:5], u, tau / vp.m_u, k1=20, k2=20, k3=100, k4=100, k0=0.05, a=0.9, b=1.1)
        return np.concatenate([(f_u + tau + 0.5) / vp.m_u, a_td, b_td, a_o, b_o])

    for k in range(int(15 / dt)):
        y = rk4(f, y, k * dt, dt)
    assert abs(y[0] - 0.5) < 0.02


def test_hidden_forces_match_cybership_formulas():
    vp = VesselParams.from_spec(VesselSpec())
    rng = np.random.default_rng(1)
    u, v, r = rng.normal(size=(3, 7))
    f = hidden_forces(np.stack([u, v, r]), vp)
    np.testing.assert_allclose(f[0], 33.8 * v * r - (0.72253 + 1.32742 * abs(u) + 5.86643 * u**2) * u)
    np.testing.assert_allclose(f[1], -25.8 * u * r - (0.88965 + 36.47287 * abs(v)) * v)
    np.testing.assert_allclose(f[2], (25.8 - 33.8) * u * v - (1.900 + 0.750 * abs(r)) * r)


def test_course_is_total_speed_at_cruise_and_defined_at_rest():
    beta, U = course(np.array([1.0, 0.0, 0.01]), np.array([0.2, 0.0, 0.3]))
    assert U[0] == pytest.approx(np.hypot(1.0, 0.2))
    assert beta[0] == pytest.approx(np.arctan2(0.2, 1.0))
    assert beta[1] == 0.0 and U[1] == 0.0  # the paper's initial condition U = 0 is well defined
    assert beta[2] == 0.0  # sideslip faded out at low surge [reading]
