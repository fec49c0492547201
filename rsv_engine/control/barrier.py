"""Battery-energy control barrier functions and the QP filter, eq. (5)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
import osqp
import scipy.sparse as sp
from scipy.spatial import cKDTree

from rsv_engine._math import rowdot, rownorm

__all__ = ["EnergyBarrier", "EnergyQP", "SafetyAlert", "SafetyFilter", "project_single_constraint", "surge_cap"]

FloatArray = npt.NDArray[np.float64]
IntArrayT = npt.NDArray[np.intp]
BoolArrayT = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class EnergyBarrier:
    """h_en = E - E_min - eps(p), eps(p) = E_res + (K_dis / v_ret) max(|p - p_b| - d_ch, 0) [reading, SPEC 5].

    eps is the reserve plus the drain of travelling home at v_ret. [reading] h_cn = E_max - E (the printed
    h_cn is unrecoverable; this is the barrier of E_max - E > 0); it has no gradient in p, so the QP
    constraint is written for h_en and h_cn is enforced by the mode logic (leave when full). METHOD M5.

    [reading] Geodesic eps (real waters): the distance home is the length of the shortest path in the water
    shrunk by the clearance, |p - anchor| + offset with anchor = the path's first vertex and offset = the rest
    of the path (held over a guidance interval), so the reserve covers the real trip; the gradient is along
    (p - anchor). In convex water anchor = p_b and offset = 0: the paper's eps exactly.
    """

    e_min_mv: float
    e_max_mv: float
    reserve_mv: float
    discharge_mv_per_s: float
    return_speed_m_per_s: float

    def evaluate(
        self, p: FloatArray, energy_mv: FloatArray, station: FloatArray, radius: FloatArray,
        offset_m: FloatArray | None = None, *, reserve_mv: FloatArray | None = None,
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """h_en (N,), grad eps = n (N, 2) and h = min(h_en, h_cn) (N,).

        `station` (N, 2) is the anchor of the distance home (the station itself in convex water) and
        `offset_m` (N,) the path length beyond it (None: 0, the paper's straight-line eps); `reserve_mv` (N,)
        replaces E_res per vehicle (0 for a boat waiting at a busy dock, see docks.py).
        """
        d = p - station
        straight = dist = rownorm(d)
        if offset_m is not None:
            dist = straight + offset_m
        slope = self.discharge_mv_per_s / self.return_speed_m_per_s  # mV per m
        outside = dist > radius
        reserve = self.reserve_mv if reserve_mv is None else reserve_mv
        eps = reserve + slope * np.maximum(dist - radius, 0.0)
        n = np.where(outside[:, None], slope * d / np.maximum(straight, 1e-12)[:, None], 0.0)
        h_en = energy_mv - self.e_min_mv - eps
        return h_en, n, np.minimum(h_en, self.e_max_mv - energy_mv)


def project_single_constraint(q_c: FloatArray, n: FloatArray, bound: FloatArray) -> FloatArray:
    """argmin |q - q_c|^2 s.t. n . q <= bound, per row: q = q_c - lambda n (exact; SPEC 5).

    [reading] eq. (5) prints the objective ||q_i - q*||^2 (the vehicle's current velocity), which keeps a
    vehicle at rest forever; the filter stays close to the nominal guidance q_c of (4). METHOD M5.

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


# --- keep-in and keep-apart barriers (real waters) ------------------------------------------------------

K_LAND = 4  # nearest coast/island segments per boat that may enter its QP
K_NEIGHBOURS = 4  # nearest other boats per boat that may enter its QP
PLAN_MARGIN_M = 0.2  # slack of the "may become active this interval" test
# [reading] The keep-apart CBF acts on the commanded velocity; the boats track it with a lag (yaw rate,
# differentiators), so the barrier keeps this much more than d_safe and the tracked separation stays
# above d_safe - 0.1 m (the reported invariant). The keep-in CBF needs no margin: its clearance is itself
# the margin to land.
SEPARATION_MARGIN_M = 0.3
SMALL_FLEET = 32  # up to this many boats the neighbour search is a distance matrix, beyond a k-d tree
# osqp's bound for "infinite" (its wrapper clips u to it before handing u to the solver); None: use the wrapper.
try:
    _OSQP_INFTY: float | None = float(osqp.constant("OSQP_INFTY")) if osqp.__version__.startswith("1.") else None
except (AttributeError, TypeError, ValueError):  # pragma: no cover
    _OSQP_INFTY = None
ROW_ENERGY, ROW_LAND, ROW_COLLISION = 0, 1, 2
_ROW_NAMES = {ROW_ENERGY: "energy", ROW_LAND: "land", ROW_COLLISION: "collision"}


@dataclass(frozen=True)
class SafetyAlert:
    """A boat whose constraints could not all be met this step (index, the constraints involved)."""

    vehicle: int
    kinds: tuple[str, ...]
    fallback: Literal["safe_least_norm", "stop"]


# A row's coefficient on the surge along the heading below this counts as none (a heading along the row's
# boundary neither approaches nor leaves it; the compiled step flags boats at half of it).
SURGE_ROW_MIN = 1e-9


def surge_cap(cpsi: FloatArray, spsi: FloatArray, A: FloatArray, b: FloatArray) -> FloatArray:
    """(N,) the largest surge command U_c >= 0 each boat may take along its heading (cos, sin (N,)) so that
    the velocity it will really have, U_c (cos psi, sin psi), meets its keep-in and keep-apart rows A . v <= b
    (A (N, K, 2), b (N, K), `SafetyFilter.rows`); +inf where no row limits it.

    [deviation] The paper's guidance turns q* into U_c = q* . heading: a boat still turning towards q*
    moves along its heading, not along q*, so a row that q* meets can be broken by the motion itself (a
    boat turning away from another while it drives on). This cap applies every planned row to the motion
    along the heading, each control step: a boat heading into a row's half-plane slows (to a stop where the
    row is already at its boundary) until it has turned. Slowing never breaks keep-in or keep-apart; only
    the energy row can lose, and the safety QP's alert names such boats.
    """
    ah = A[..., 0] * cpsi[:, None] + A[..., 1] * spsi[:, None]
    cap: FloatArray = np.full(ah.shape, np.inf)  # (N, K): numpy's stubs type it one-dimensional
    np.divide(np.maximum(b, 0.0), ah, out=cap, where=ah > SURGE_ROW_MIN)
    return cap.min(axis=1) if cap.shape[1] else np.full(len(cap), np.inf)


class SafetyFilter:
    """The velocity QP of every boat with, beside the energy CBF (5), keep-in and keep-apart CBFs.

    Keep-in, per nearby coast/island segment s: h_s = d_s(p) - c >= 0 with n_s the unit vector from the
    segment's closest point to p, so h_s' = n_s . q and the CBF row is -n_s . q <= alpha_land h_s (the
    half-plane of that segment, shifted by the clearance c).
    Keep-apart, per neighbour j (found with a k-d tree): h_ij = |p_i - p_j| - d_safe >= 0. Each boat takes
    half of the pair's condition, -u_ij . q_i <= alpha_col h_ij / 2 (u_ij from j to i), so the two together
    meet h_ij' >= -alpha_col h_ij without either knowing the other's command (decentralised).

    Which rows may matter is planned once per guidance interval (`plan`): a row can be active only if its
    h is below (speed bound)/alpha plus the distance the boat can travel in the interval. Without any such
    row the fleet takes the paper's closed-form single-constraint step. Per step, a boat whose closed-form
    velocity violates one of its rows gets its own small OSQP problem (set up once, warm-started, 2
    variables, 1 + K_LAND + K_NEIGHBOURS rows with a fixed dense pattern; unused rows have u = +inf).

    Priority when the rows cannot all be met (OSQP reports infeasible): no constraint is dropped from the
    problem, but the hull comes first. Land and collision are hard: grounding or a collision damages the boat
    and others now, while an energy shortfall is recoverable (the reserve E_res is still in the battery, and
    the boat keeps heading home as soon as the way is free). So the boat takes the least-norm velocity that
    meets land and collision (it slows or stops; the energy row is then the one not met) and an `alert`
    says which rows conflicted. If even land and collision conflict (squeezed between a boat and the
    coast), it stops.
    """

    def __init__(self, n_vehicles: int, *, land_alpha_per_s: float, collision_alpha_per_s: float,
                 d_safe_m: float) -> None:
        self.n = n_vehicles
        self.alpha_land = land_alpha_per_s
        self.alpha_col = collision_alpha_per_s
        self.d_safe = d_safe_m + SEPARATION_MARGIN_M if d_safe_m > 0 else 0.0
        self.k = 1 + K_LAND + K_NEIGHBOURS
        self.segments: FloatArray = np.zeros((0, 2, 2))
        self._seg = np.full((n_vehicles, K_LAND), -1, dtype=np.intp)
        self._nb = np.full((n_vehicles, K_NEIGHBOURS), -1, dtype=np.intp)
        self._solvers: dict[int, osqp.OSQP] = {}
        self.qp_solves = 0  # OSQP solves so far (for the benchmark)
        self.any_rows = False

    # ----------------------------------------------------------------------------- planning (10 Hz)

    def plan(
        self, p: FloatArray, segments_near: tuple[FloatArray, IntArrayT], clearance: FloatArray,
        speed_bound: FloatArray, reach_m: FloatArray, *, land_segments: FloatArray,
    ) -> bool:
        """Choose the rows that may become active this interval; True when any boat has one.

        p (N, 2); segments_near = (distances (N, K_LAND), segment indices (N, K_LAND)) of the nearest coast
        segments; clearance (N,) the land distance each boat keeps; speed_bound (N,) a bound on |q| this
        interval; reach_m (N,) how far the boat can travel in it. `land_segments` (S, 2, 2).
        """
        self.segments = land_segments
        dist, idx = segments_near
        need = dist - clearance[:, None] < (speed_bound / self.alpha_land + reach_m + PLAN_MARGIN_M)[:, None]
        self._seg.fill(-1)
        if need.any():
            self._seg = np.where(need & np.isfinite(dist), idx, -1)
        self._nb.fill(-1)
        n = len(p)
        if n > 1 and self.d_safe > 0:
            radius = self.d_safe + 2.0 * float(speed_bound.max()) / self.alpha_col + 2.0 * float(reach_m.max()) \
                + PLAN_MARGIN_M
            if n <= SMALL_FLEET:  # a distance matrix is cheaper than building a tree for a few boats
                iu, ju = np.triu_indices(n, k=1)
                close = np.hypot(*(p[iu] - p[ju]).T) <= radius
                pairs = np.column_stack([iu[close], ju[close]])
            else:
                pairs = cKDTree(p).query_pairs(radius, output_type="ndarray")
            if len(pairs):
                i, j = pairs[:, 0], pairs[:, 1]
                d = np.hypot(*(p[i] - p[j]).T)
                # The pair's own test: its h below what either boat's speed could close this interval.
                keep = d - self.d_safe < (2.0 * np.maximum(speed_bound[i], speed_bound[j]) / self.alpha_col
                                          + reach_m[i] + reach_m[j] + PLAN_MARGIN_M)
                # The K_NEIGHBOURS nearest, nearest first: pairs by distance (stable: ties in query order), each
                # filling both boats' next free slot (slots fill left to right, so the next is the count).
                order = np.argsort(d[keep], kind="stable")
                filled = [0] * n
                nb = self._nb
                for a_, b_ in zip(i[keep][order].tolist(), j[keep][order].tolist(), strict=True):
                    for x, y in ((a_, b_), (b_, a_)):
                        if filled[x] < K_NEIGHBOURS:
                            nb[x, filled[x]] = y
                            filled[x] += 1
        self.any_rows = bool((self._seg >= 0).any() or (self._nb >= 0).any())
        return self.any_rows

    # ----------------------------------------------------------------------------- rows (per step)

    def rows(
        self, p: FloatArray, clearance: FloatArray, on_land: BoolArrayT, idx: IntArrayT | None = None,
    ) -> tuple[FloatArray, FloatArray]:
        """The planned land and collision rows at positions p: A (N, K_LAND + K_NEIGHBOURS, 2), b (N, ...)
        with rows A . q <= b (unused rows: A = 0, b = +inf). on_land (N,) flips the land normals.

        With `idx` (M,) only the rows of those boats, (M, K, 2) and (M, K): the same elementwise arithmetic
        on the selected rows (the compiled step asks for the few boats whose velocity may violate one).
        """
        if idx is not None:
            seg, nb, pp, clearance, on_land = self._seg[idx], self._nb[idx], p[idx], clearance[idx], on_land[idx]
        else:
            seg, nb, pp = self._seg, self._nb, p
        n = len(pp)
        A = np.zeros((n, K_LAND + K_NEIGHBOURS, 2))
        b = np.full((n, K_LAND + K_NEIGHBOURS), np.inf)
        if (seg >= 0).any():
            s = self.segments[np.clip(seg, 0, None)]  # (N, K, 2, 2)
            a0, ab = s[:, :, 0], s[:, :, 1] - s[:, :, 0]
            t = np.clip(np.einsum("nkd,nkd->nk", pp[:, None] - a0, ab) / np.maximum(
                np.einsum("nkd,nkd->nk", ab, ab), 1e-300), 0.0, 1.0)
            d = pp[:, None] - (a0 + t[..., None] * ab)
            dist = np.hypot(d[..., 0], d[..., 1])
            sign = np.where(on_land, -1.0, 1.0)[:, None]
            normal = sign[..., None] * d / np.maximum(dist, 1e-12)[..., None]
            h = sign * dist - clearance[:, None]
            use = seg >= 0
            A[:, :K_LAND] = np.where(use[..., None], -normal, 0.0)
            b[:, :K_LAND] = np.where(use, self.alpha_land * h, np.inf)
        if (nb >= 0).any():
            d = pp[:, None] - p[np.clip(nb, 0, None)]  # (N, K, 2)
            dist = np.hypot(d[..., 0], d[..., 1])
            u = d / np.maximum(dist, 1e-12)[..., None]
            use = nb >= 0
            A[:, K_LAND:] = np.where(use[..., None], -u, 0.0)
            b[:, K_LAND:] = np.where(use, 0.5 * self.alpha_col * (dist - self.d_safe), np.inf)
        return A, b

    # ----------------------------------------------------------------------------- solve (per step)

    def solve(
        self, q0: FloatArray, q_c: FloatArray, n_en: FloatArray, b_en: FloatArray, A: FloatArray, b: FloatArray,
        idx: IntArrayT | None = None,
    ) -> tuple[FloatArray, list[SafetyAlert]]:
        """q* (N, 2): q0 (the closed-form energy projection of q_c) where it meets the extra rows, else the
        boat's OSQP solution of min |q - q_c|^2 s.t. energy and extra rows (see the class docstring).

        With `idx` (M,), A and b are `rows(..., idx=idx)` of those boats only (the others meet their rows);
        the same boats, in the same order, get the same OSQP calls as with the whole fleet's rows.
        """
        rows_of = np.arange(len(q0)) if idx is None else np.asarray(idx)
        viol = np.einsum("nkd,nd->nk", A, q0[rows_of] if idx is not None else q0) - b
        need = np.flatnonzero((viol > 1e-9).any(axis=1))  # into A, b
        if need.size == 0:
            return q0, []
        q = q0.copy()
        alerts: list[SafetyAlert] = []
        for r in need:
            i = int(rows_of[r])
            Ai = np.vstack([n_en[i][None, :], A[r]])  # (K, 2)
            ui = np.concatenate([[b_en[i] if n_en[i] @ n_en[i] > 0 else np.inf], b[r]])
            x = self._solve_one(i, Ai, ui, q_c[i])
            if x is not None:
                q[i] = x
                continue
            kinds = tuple(sorted({_ROW_NAMES[ROW_LAND if k < K_LAND else ROW_COLLISION]
                                  for k in np.flatnonzero(np.isfinite(b[r]))} | {"energy"}))
            safe = ui.copy()
            safe[0] = np.inf
            x = self._solve_one(i, Ai, safe, np.zeros(2))
            if x is not None:
                q[i] = x
                alerts.append(SafetyAlert(i, kinds, "safe_least_norm"))
            else:
                q[i] = 0.0
                alerts.append(SafetyAlert(i, kinds, "stop"))
        return q, alerts

    def _solve_one(self, i: int, A: FloatArray, u: FloatArray, q_c: FloatArray) -> FloatArray | None:
        solver = self._solvers.get(i)
        m = A.shape[0]
        u = np.where(np.isfinite(u), u, np.inf)
        if solver is None:
            solver = osqp.OSQP()
            pattern = sp.csc_matrix(np.ones((m, 2)))
            solver.setup(sp.identity(2, format="csc") * 2.0, np.zeros(2), pattern, np.full(m, -np.inf),
                         np.full(m, np.inf), verbose=False, eps_abs=1e-9, eps_rel=1e-9, polishing=False,
                         warm_starting=True, max_iter=4000)
            self._solvers[i] = solver
        # Column-major data of the dense (m, 2) pattern: column 0 then column 1.
        q, Ax = -2.0 * q_c, np.concatenate([A[:, 0], A[:, 1]])
        ext = getattr(solver, "_solver", None) if _OSQP_INFTY is not None else None
        if ext is not None:
            assert _OSQP_INFTY is not None  # ext is only looked up when it is set
            # What OSQP.update(q=, Ax=, u=) and OSQP.solve() hand the solver (the same calls in the same order,
            # so the same iterates), without the wrapper's derivative cache and result namespace (~16 of the
            # ~60 us of a boat's QP at 2 variables).
            ext.update_data_vec(q=q, l=None, u=np.minimum(u, _OSQP_INFTY))
            ext.update_data_mat(P_x=None, P_i=None, A_x=Ax, A_i=None)
            ext.solve()
            status, x = ext.info.status, ext.solution.x
        else:  # pragma: no cover - another osqp version: its public API
            solver.update(q=q, Ax=Ax, u=u)
            res = solver.solve(raise_error=False)
            status, x = res.info.status, res.x
        self.qp_solves += 1
        if status in ("solved", "solved inaccurate") and x is not None and np.all(np.isfinite(x)):
            x = np.asarray(x, dtype=float)
            # Accept only a point that meets every row (OSQP's tolerance is relative to the data).
            if np.all(A @ x <= u + 1e-6 * (1.0 + np.abs(u))):
                return x
        return None
