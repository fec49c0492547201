"""Time-varying environmental loads tau_w = (tau_wu, tau_wv, tau_wr): constants plus sinusoids per vehicle."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from rsv_engine.mission.scenario import DisturbanceSpec

__all__ = ["Disturbance"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Disturbance:
    """All sinusoid terms of the three channels stacked, so evaluating tau_w at time t is four numpy calls."""

    constant: FloatArray  # (3, 1): surge [N], sway [N], yaw [N m]
    amplitude: FloatArray  # (T, 1)
    omega: FloatArray  # (T, 1) [rad/s]
    phase: FloatArray  # (T, N) [rad], vehicle phases included
    select: FloatArray  # (3, T): which channel each term belongs to

    @classmethod
    def from_spec(cls, spec: DisturbanceSpec, n: int, *, seed: int = 0) -> Disturbance:
        phi = np.arange(n) * spec.vehicle_phase_step_rad  # phi_i = (i-1) pi/3 for the paper
        if spec.random_phase:
            phi = phi + np.random.default_rng(seed).uniform(0.0, 2 * np.pi, n)
        channels = [spec.surge_n, spec.sway_n, spec.yaw_nm]
        amp, om, ph, sel = [], [], [], []
        for c, ch in enumerate(channels):
            for term in ch.terms:
                amp.append(term.amplitude)
                om.append(term.omega_rad_per_s)
                ph.append(term.phase_rad + (phi if term.per_vehicle_phase else np.zeros(n)))
                sel.append(c)
        t = len(amp)
        select = np.zeros((3, t))
        select[sel, np.arange(t)] = 1.0
        return cls(
            constant=np.array([[ch.constant] for ch in channels]),
            amplitude=np.array(amp, dtype=float).reshape(t, 1),
            omega=np.array(om, dtype=float).reshape(t, 1),
            phase=np.array(ph, dtype=float).reshape(t, n),
            select=select,
        )

    def __call__(self, t_s: float) -> FloatArray:
        """tau_w at time t: array (3, N)."""
        return self.constant + self.select @ (self.amplitude * np.sin(self.omega * t_s + self.phase))

    def at_times(self, t_s: FloatArray) -> FloatArray:
        """tau_w at several times at once: t (K,) -> (K, 3, N); one set of numpy calls for all K."""
        t = np.asarray(t_s, dtype=float)[:, None, None]
        return self.constant + self.select @ (self.amplitude * np.sin(self.omega * t + self.phase))
