"""Yaw guidance (6): the course error is wrapped across +-pi, the command is held at low speed."""

import numpy as np
import pytest

from rsv_engine._math import wrap
from rsv_engine.control.yaw import course_command, yaw_rate_command


def test_wrap_maps_into_minus_pi_pi():
    a = np.array([0.0, np.pi, -np.pi, 3 * np.pi, 2 * np.pi - 0.1, -2 * np.pi + 0.1, 7.0])
    w = wrap(a)
    assert ((w > -np.pi) & (w <= np.pi)).all()
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    assert w[1] == pytest.approx(np.pi) and w[2] == pytest.approx(np.pi)  # -pi maps to +pi


def test_yaw_rate_turns_the_short_way_across_plus_minus_pi():
    # Heading 179 deg, command -179 deg: the error is -2 deg (turn left through 180), not +358 deg.
    psi, psi_c = np.array([np.pi - 0.035]), np.array([-np.pi + 0.035])
    r = yaw_rate_command(psi, psi_c, np.zeros(1), np.zeros(1), k_r=0.5, delta_r=1.0, r_max=1.0)
    e = -0.07
    assert r[0] == pytest.approx(-0.5 * e / np.sqrt(e * e + 1.0))
    assert r[0] > 0
    # The mirror case turns the other way with the same magnitude.
    r2 = yaw_rate_command(-psi, -psi_c, np.zeros(1), np.zeros(1), k_r=0.5, delta_r=1.0, r_max=1.0)
    assert r2[0] == pytest.approx(-r[0])


def test_yaw_rate_formula_feed_forward_and_clip():
    psi, psi_c = np.array([0.3, 0.0, 2.0]), np.array([0.0, 0.0, -2.0])
    beta_rate, psi_c_rate = np.array([0.1, 0.0, 0.0]), np.array([0.05, 0.2, 0.0])
    r = yaw_rate_command(psi, psi_c, beta_rate, psi_c_rate, k_r=0.5, delta_r=1.0, r_max=0.4)
    assert r[0] == pytest.approx(-0.5 * 0.3 / np.sqrt(0.09 + 1.0) - 0.1 + 0.05)
    assert r[1] == pytest.approx(0.2)  # on course: the feed-forward alone
    e = wrap(4.0)  # 4 rad wraps to 4 - 2 pi
    assert -0.5 * e / np.sqrt(e * e + 1.0) > 0.4 and r[2] == pytest.approx(0.4)  # clipped at r_max


def test_course_command_follows_q_star_and_holds_below_the_hold_speed():
    q = np.array([[0.0, 1.0], [-1.0, 0.0], [0.05, 0.05], [-1.0, -1e-9]])
    prev = np.array([0.1, 0.2, 0.3, 0.4])
    psi_c = course_command(q, prev, hold_speed_m_per_s=0.2)
    assert psi_c[0] == pytest.approx(np.pi / 2)
    assert psi_c[1] == pytest.approx(np.pi)
    assert psi_c[2] == 0.3  # |q*| = 0.07 < 0.2: held
    assert psi_c[3] == pytest.approx(-np.pi)  # atan2 just below the negative x axis
