"""The environmental loads tau_w against their formula: constant + sum of amplitude sin(omega t + phase + phi_i)."""

import numpy as np
import pytest

from rsv_engine.mission.scenario import DisturbanceChannel, DisturbanceSpec, SinusoidTerm
from rsv_engine.plant.disturbance import Disturbance


def expected(spec: DisturbanceSpec, n: int, t: float, phi: np.ndarray) -> np.ndarray:
    out = np.zeros((3, n))
    for c, ch in enumerate((spec.surge_n, spec.sway_n, spec.yaw_nm)):
        for i in range(n):
            out[c, i] = ch.constant + sum(
                term.amplitude * np.sin(term.omega_rad_per_s * t + term.phase_rad
                                        + (phi[i] if term.per_vehicle_phase else 0.0))
                for term in ch.terms
            )
    return out


def test_default_disturbance_matches_the_paper_formulas():
    spec, n = DisturbanceSpec(), 6
    d = Disturbance.from_spec(spec, n)
    phi = np.arange(n) * np.pi / 3  # phi_i = (i - 1) pi / 3
    for t in (0.0, 1.7, 123.4):
        tw = d(t)
        np.testing.assert_allclose(tw, expected(spec, n, t, phi), atol=1e-12)
        # The paper's surge load, written out for vehicle i.
        np.testing.assert_allclose(
            tw[0], 0.5 + 0.3 * np.sin(0.2 * t + phi) + 0.2 * np.sin(0.5 * t + np.pi / 2), atol=1e-12)
        np.testing.assert_allclose(tw[1], 0.1 + 0.2 * np.sin(0.1 * t + phi), atol=1e-12)
        np.testing.assert_allclose(
            tw[2], 0.1 * np.sin(0.3 * t + phi) + 0.05 * np.sin(0.1 * t + np.pi / 2), atol=1e-12)


def test_at_times_equals_calls_one_by_one():
    d = Disturbance.from_spec(DisturbanceSpec(), 4)
    ts = np.array([0.0, 0.005, 0.01, 50.0])
    batch = d.at_times(ts)
    assert batch.shape == (4, 3, 4)
    for k, t in enumerate(ts):
        np.testing.assert_allclose(batch[k], d(t), atol=1e-14)


def test_custom_channels_step_and_empty_terms():
    spec = DisturbanceSpec(
        surge_n=DisturbanceChannel(constant=-1.0),
        sway_n=DisturbanceChannel(terms=[SinusoidTerm(amplitude=2.0, omega_rad_per_s=0.0, phase_rad=0.5,
                                                       per_vehicle_phase=False)]),
        yaw_nm=DisturbanceChannel(terms=[SinusoidTerm(amplitude=1.0, omega_rad_per_s=1.0, per_vehicle_phase=True)]),
        vehicle_phase_step_rad=0.25,
    )
    d = Disturbance.from_spec(spec, 3)
    tw = d(2.0)
    np.testing.assert_array_equal(tw[0], [-1.0] * 3)
    np.testing.assert_allclose(tw[1], [2.0 * np.sin(0.5)] * 3)  # omega 0, no vehicle phase: a constant
    np.testing.assert_allclose(tw[2], np.sin(2.0 + np.arange(3) * 0.25), atol=1e-12)


def test_random_phase_is_seeded_and_added_to_the_step_phases():
    spec = DisturbanceSpec(random_phase=True)
    a, b, c = (Disturbance.from_spec(spec, 5, seed=s) for s in (7, 7, 8))
    np.testing.assert_array_equal(a.phase, b.phase)
    assert not np.allclose(a.phase, c.phase)
    extra = np.random.default_rng(7).uniform(0.0, 2 * np.pi, 5)
    phi = np.arange(5) * np.pi / 3 + extra
    np.testing.assert_allclose(a(3.0), expected(spec, 5, 3.0, phi), atol=1e-12)
    with pytest.raises(AssertionError):
        np.testing.assert_allclose(a(3.0), Disturbance.from_spec(DisturbanceSpec(), 5)(3.0))
