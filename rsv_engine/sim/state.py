"""The layout of the simulation's arrays, named once for the numpy step (simulation.py) and the compiled one
(compiled.py).

- z (15, N), the continuous state: plant, battery, then the U and r channels of the differentiators and
  observers side by side, so both channels are one (2, N) slice;
- the fleet columns (24, N) of `Simulation.fleet_columns`: logfile.FLEET_SCALARS in order, then the target;
- the sig() errors (9, 2, N) and the linear laws (10, 22) of `Simulation._rates` / `_linear_laws`;
- the compiled step's hand-over arrays: its scalar parameters `prm`, the invariant monitors `stats`, the last
  step's quantities `out` and the step held for Python at a stop `hold`.

Plain ints and slices: numba reads module-level ints as compile-time constants, so naming a row costs the
kernel nothing. numba's on-disk cache keys on compiled.py's own source only: a changed number here needs a
recompile (touch compiled.py; tests/engine/test_compiled_phases.py checks the kernel's copy of the layout).
"""

from __future__ import annotations

import numpy as np

# ------------------------------------------------------------------------------------------ z (15, N)
X, Y, PSI_B, SURGE, SWAY, YAW_RATE, ENERGY = range(7)
UC_HAT, RC_HAT, UC_DOT, RC_DOT = range(7, 11)  # tracking differentiators (8)
U_HAT, R_HAT, GU_HAT, GR_HAT = range(11, 15)  # fixed-time ESOs (10)
CMD_HAT, CMD_DOT, MEAS_HAT, G_HAT = slice(7, 9), slice(9, 11), slice(11, 13), slice(13, 15)
N_STATES = 15

# ------------------------------------------------------------------------------------------ fleet columns (24, N)
(F_X, F_Y, F_PSI_B, F_PSI, F_BETA, F_U, F_V, F_R, F_SPEED, F_E, F_H_EN, F_H, F_TAU_U, F_TAU_R, F_UC, F_RC,
 F_UC_HAT, F_RC_HAT, F_U_HAT, F_GU_HAT, F_R_HAT, F_GR_HAT, F_TARGET_X, F_TARGET_Y) = range(24)
N_FLEET_SCALARS = 22  # the rows named by logfile.FLEET_SCALARS (the target's two follow)
N_FLEET_ROWS = 24
# The row of z each fleet column is (-1: computed from several, in Simulation.fleet_columns).
FLEET_Z_ROWS = np.array([X, Y, PSI_B, -1, -1, SURGE, SWAY, YAW_RATE, -1, ENERGY, -1, -1, -1, -1, -1, -1,
                         UC_HAT, RC_HAT, U_HAT, GU_HAT, R_HAT, GR_HAT])  # fmt: skip

# ------------------------------------------------------------------------------------------ the linear laws
# The sig() errors (9, 2, N), one row per exponent: the ESO error x 5 exponents, the tracking error x 2, the
# differentiator's error x 2 (three distinct errors; each row's channels are U and r).
ERR_ESO, ERR_TRACK, ERR_TD = slice(0, 5), slice(5, 7), slice(7, 9)
N_EXPONENTS = 9
# The laws' terms (22,): [sig terms (9 x 2), g_hat (2), cmd_dot (2)], and their outputs (10,): [tau (2), the
# rates of z[UC_HAT:] (8)] (differentiators then observers, z's order).
T_G_HAT, T_CMD_DOT, N_TERMS = 18, 20, 22
L_TAU_U, L_TAU_R, L_RATES = 0, 1, 2
N_LAWS = 10

# ------------------------------------------------------------------------------------------ the compiled step
# The scalar parameters `prm` (CompiledStep).
(P_DT, P_KQ, P_DQ, P_RATE_MAX, P_MAX_SPEED, P_HOLD, P_KR, P_DR, P_RMAX, P_ALPHA, P_TRIG, P_FULL, P_EMIN, P_EMAX,
 P_RES, P_SLOPE, P_KDIS, P_KCHG, P_TAU_PC, P_TAU_D, P_FAC_PC, P_FAC_D, P_COV_TOL, P_ESO_SETTLE, P_HAS_LIMIT,
 P_COV_TOL_LOST, P_M_U, P_M_R, P_ALPHA_LAND, P_ALPHA_COL, P_D_SAFE) = range(31)
N_PRM = 31
# The invariant monitors `stats` the kernel updates (Simulation._inv, _eso_sq, _eso_max, _eso_count).
S_MIN_E, S_MAX_E, S_MIN_H, S_MIN_H_EN, S_ESO_SQ_U, S_ESO_SQ_R, S_ESO_MAX_U, S_ESO_MAX_R, S_ESO_COUNT = range(9)
N_STATS = 9
# `out` (6, N): quantities of the last step, for snapshots.
O_H_EN, O_H, O_UC, O_RC, O_TAU_U, O_TAU_R = range(6)
N_OUT = 6
# `hold` (8, N): the step the kernel stopped at or in (NEED_CVT, NEED_QP): its E', h_en, h, the capped energy
# bound, beta, psi and U (its grad eps goes to `hold_n` (N, 2)); and the surge caps Python hands back with q*
# after NEED_QP (barrier.surge_cap; +inf for a boat it did not flag).
H_E_DOT, H_H_EN, H_H, H_B_CAP, H_BETA, H_PSI, H_SPEED, H_SURGE_CAP = range(8)
N_HOLD = 8
