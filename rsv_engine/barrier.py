"""Battery-energy control barrier functions and the QP filter, eq. (5)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
import osqp
import scipy.sparse as sp

from rsv_engine._math import rowdot, rownorm

__all__ = ["EnergyBarrier", "EnergyQP", "project_single_constraint"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class EnergyBarrier:
    """h_en = E - E_min - eps(p), eps(p) = E_res + (K_dis / v_ret) max(|p - p_b| - d_ch, 0) [reading, SPEC 5].

    eps is the reserve plus the drain of travelling home at v_ret. h_cn = E_max - E has no gradient in p and
    is enforced by the mode logic (leave when full).
    """

    e_min_mv: float
    e_max_mv: float
    reserve_mv: float
    discharge_mv_per_s: float
    return_speed_m_per_s: float

    def evaluate(
        self, p: FloatArray, energy_mv: FloatArray, station: FloatArray, radius: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """h_en (N,), grad eps = n (N, 2) and h = min(h_en, h_cn) (N,)."""
        d = p - station
        dist = rownorm(d)
        slope = self.discharge_mv_per_s / self.return_speed_m_per_s  # mV per m
        outside = dist > radius
        eps = self.reserve_mv + slope * np.maximum(dist - radius, 0.0)
        n = np.where(outside[:, None], slope * d / np.maximum(dist, 1e-12)[:, None], 0.0)
        h_en = energy_mv - self.e_min_mv - eps
        return h_en, n, np.minimum(h_en, self.e_max_mv - energy_mv)


def project_single_constraint(q_c: FloatArray, n: FloatArray, bound: FloatArray) -> FloatArray:
    """argmin |q - q_c|^2 s.t. n . q <= bound, per row: q = q_c - lambda n (exact; SPEC 5).

    q_c, n (N, 2), bound (N,) = E' + alpha h_en. Rows with n = 0 (inside the disk) are unconstrained.
    """
    nn = rowdot(n, n)
    viol = rowdot(n, q_c) - bound
    lam = np.where(nn > 0.0, np.maximum(0.0, viol) / np.maximum(nn, 1e-300), 0.0)
    return q_c - lam[:, None] * n


class EnergyQP:
    """The fleet's QPs (block-diagonal, 2N variables) for when more than the energy constraint is present.

    OSQP is set up once with a fixed sparsity pattern and updated every step. Optional extra constraints:
    a box speed limit |q_x|, |q_y| <= v_max. With only the energy constraint, use `method="closed_form"`.
    """

    def __init__(
        self, n_vehicles: int, *, speed_limit_m_per_s: float | None = None,
        method: Literal["closed_form", "osqp"] = "closed_form", eps: float = 1e-9,
    ) -> None:
        self.n = n_vehicles
        self.speed_limit = speed_limit_m_per_s
        self.method: Literal["closed_form", "osqp"] = "osqp" if speed_limit_m_per_s is not None else method
        self._solver: osqp.OSQP | None = None
        if self.method == "osqp":
            self._setup(eps)

    def _setup(self, eps: float) -> None:
        n = self.n
        P = sp.identity(2 * n, format="csc") * 2.0
        # Energy rows: one per vehicle with entries at (i, 2i), (i, 2i+1); all ones so the pattern is fixed.
        rows = np.repeat(np.arange(n), 2)
        A_en = sp.csc_matrix((np.ones(2 * n), (rows, np.arange(2 * n))), shape=(n, 2 * n))
        blocks = [A_en]
        if self.speed_limit is not None:
            blocks.append(sp.identity(2 * n, format="csc"))
        A = sp.vstack(blocks, format="csc")
        self._A = A
        m = A.shape[0]
        self._l = np.full(m, -np.inf)
        self._u = np.full(m, np.inf)
        if self.speed_limit is not None:
            self._l[n:] = -self.speed_limit
            self._u[n:] = self.speed_limit
        self._solver = osqp.OSQP()
        self._solver.setup(
            P, np.zeros(2 * n), A, self._l, self._u, verbose=False, eps_abs=eps, eps_rel=eps,
            polishing=True, warm_starting=True, max_iter=20000,
        )
        # Column-major order of A's data for the energy block: rows of A_en come first in each column.
        self._en_data_index = self._energy_data_index()

    def _energy_data_index(self) -> npt.NDArray[np.intp]:
        A = self._A
        idx = np.empty(2 * self.n, dtype=np.intp)
        for col in range(2 * self.n):
            start, stop = A.indptr[col], A.indptr[col + 1]
            rows = A.indices[start:stop]
            idx[col] = start + int(np.flatnonzero(rows < self.n)[0])
        return idx

    def solve(self, q_c: FloatArray, n: FloatArray, bound: FloatArray) -> FloatArray:
        """q* (N, 2) minimising sum |q*_i - q_c,i|^2 s.t. n_i . q*_i <= bound_i (and the extras)."""
        if self.method == "closed_form":
            return project_single_constraint(q_c, n, bound)
        assert self._solver is not None
        Ax = self._A.data.copy()
        Ax[self._en_data_index] = n.reshape(-1)
        u = self._u.copy()
        u[: self.n] = np.where(rowdot(n, n) > 0, bound, np.inf)
        self._solver.update(q=-2.0 * q_c.reshape(-1), u=u, Ax=Ax)
        res = self._solver.solve(raise_error=False)
        solved = res.info.status in ("solved", "solved inaccurate")
        if not solved or res.x is None or not np.all(np.isfinite(res.x)):
            # Robotarium-style fallback: warn and return the closed-form energy projection.
            warnings.warn(f"OSQP: {res.info.status}; falling back to the closed-form energy projection", stacklevel=2)
            return project_single_constraint(q_c, n, bound)
        return np.asarray(res.x).reshape(self.n, 2)
