"""The compiled control step: everything between two discrete updates, for all vehicles, as one numba kernel.

`advance` runs up to `k_max` steps of the closed loop (guidance (4) with the saturated feed-forward, the
single-constraint energy QP (5) in closed form, |q*| saturation, yaw guidance (6) with its dirty derivatives,
tracking differentiators (8), fixed-time ESOs (10), kinetic laws (13) with the optional actuator saturation,
the hidden plant with its disturbances, the battery, RK4) and returns where Python has to act:
- NEED_PRE, *before* a step with a mode change, a coverage change or a new alert: Python runs that step's
  discrete part with the readable numpy modules (`Simulation._discrete_phase`);
- NEED_CVT, before a CVT update / 10 Hz monitor step without any of these: Python runs only the partition,
  the guidance interval, the coverage check and the monitors (`Simulation._cvt_phase`), with the kernel's
  barrier values for the step;
- NEED_QP, *inside* a step in which some boat's closed-form velocity may violate one of its planned keep-in
  or keep-apart rows (barrier.SafetyFilter): Python solves exactly those boats' QPs as the numpy step does
  (`Simulation._compiled_qp`) and the kernel finishes the step from their q*.
It is then called again with `flags.pre_done` (and `flags.qstar_given` after NEED_QP). Dock queues run in the
kernel too: the queue-aware reserve (`Plan.wait_mv`, `row_mv`) and the charging mask (`may_charge`) are its
inputs. Its arguments come in named groups (`Flags`, `Params`, `State`, `Plan`, `Safety`, `Pre`, `Handover`,
`Samples`), its rows are sim/state.py's, and each phase of a step is a helper named like the numpy function it
mirrors (see `advance`).

The numpy path in `simulation.py` is the reference: the kernel mirrors its arithmetic operation by operation
(tests/engine/test_compiled.py holds them within 1e-9 m; test_compiled_phases.py holds each phase's helper to
its numpy function). The sig() powers (most of the kernel's cost) and the arctan2s are numpy's own float64 loops
called from the kernel (`_ufunc_loop`): bit for bit numpy's, SIMD or not; the other elementary functions are the
C library's (as numpy's own sin/cos; numpy's SIMD hypot differs from it in the last bit, hence the oracle's
NPY_DISABLE_CPU_FEATURES).

Compilation is cached on disk (`cache=True`, in `__pycache__` next to this file or under NUMBA_CACHE_DIR);
`warm_up()` fills it, `start_background_warm_up()` does so in a thread while a server starts, and
`is_ready()` says whether a call would still have to compile.
"""

from __future__ import annotations

import ctypes
import math
import threading
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import numpy.typing as npt

from rsv_engine import _jit
from rsv_engine.control.barrier import SURGE_ROW_MIN
from rsv_engine.control.modes import Mode
from rsv_engine.sim.state import (
    ENERGY,
    ERR_ESO,
    ERR_TRACK,
    F_H,
    F_H_EN,
    F_RC,
    F_TARGET_X,
    F_TARGET_Y,
    F_TAU_R,
    F_TAU_U,
    F_UC,
    FLEET_Z_ROWS,
    GR_HAT,
    GU_HAT,
    H_B_CAP,
    H_BETA,
    H_E_DOT,
    H_H,
    H_H_EN,
    H_PSI,
    H_SPEED,
    H_SURGE_CAP,
    L_RATES,
    L_TAU_R,
    L_TAU_U,
    N_EXPONENTS,
    N_FLEET_ROWS,
    N_HOLD,
    N_LAWS,
    N_OUT,
    N_PRM,
    N_STATES,
    N_STATS,
    N_TERMS,
    O_H,
    O_H_EN,
    O_RC,
    O_TAU_R,
    O_TAU_U,
    O_UC,
    P_ALPHA,
    P_ALPHA_COL,
    P_ALPHA_LAND,
    P_COV_TOL,
    P_COV_TOL_LOST,
    P_D_SAFE,
    P_DQ,
    P_DR,
    P_DT,
    P_EMAX,
    P_EMIN,
    P_ESO_SETTLE,
    P_FAC_D,
    P_FAC_PC,
    P_FULL,
    P_HAS_LIMIT,
    P_HOLD,
    P_KCHG,
    P_KDIS,
    P_KQ,
    P_KR,
    P_M_R,
    P_M_U,
    P_MAX_SPEED,
    P_RATE_MAX,
    P_RES,
    P_RMAX,
    P_SLOPE,
    P_TAU_D,
    P_TAU_PC,
    P_TRIG,
    PSI_B,
    R_HAT,
    RC_DOT,
    RC_HAT,
    S_ESO_COUNT,
    S_ESO_MAX_R,
    S_ESO_MAX_U,
    S_ESO_SQ_R,
    S_ESO_SQ_U,
    S_MAX_E,
    S_MIN_E,
    S_MIN_H,
    S_MIN_H_EN,
    SURGE,
    SWAY,
    T_CMD_DOT,
    T_G_HAT,
    U_HAT,
    UC_DOT,
    UC_HAT,
    YAW_RATE,
    X,
    Y,
)

if TYPE_CHECKING:
    from rsv_engine.sim.simulation import Simulation

__all__ = [
    "NEED_CVT",
    "NEED_PRE",
    "NON_FINITE",
    "CompiledStep",
    "Flags",
    "Handover",
    "Params",
    "Plan",
    "Pre",
    "Safety",
    "Samples",
    "State",
    "advance",
    "available",
    "cache_dir",
    "cached",
    "ensure_ready",
    "is_ready",
    "nearest_distances",
    "safety_rows",
    "start_background_warm_up",
    "warm_up",
    "warming_in_background",
]

FloatArray = npt.NDArray[np.float64]

try:
    import numba
    from llvmlite import ir as _ir
    from numba.extending import intrinsic as _intrinsic
except ImportError:  # pragma: no cover - numba is a dependency; the numpy path still works without it
    numba = None  # type: ignore[assignment]  # checked as `numba is not None` below

# Return codes of `advance` (with the number of steps done).
DONE = 0  # k_max steps done; the next step's discrete part has not been checked
NEED_PRE = 1  # stopped before a step whose discrete part Python must run
NON_FINITE = 2  # the last attempted step produced a non-finite state (not committed; it is in work[1])
NEED_CVT = 4  # stopped before a CVT / monitor step without mode changes: E', h_en, h, grad eps in hold, hold_n
NEED_QP = 3  # stopped inside a step: boats flagged in `cand` may violate a keep-in / keep-apart row (Python's QPs)
CAND_MARGIN = 1e-10  # the kernel flags a row violated by more than 1e-9 - this; Python then decides exactly
SURGE_MARGIN = 1e-9  # ... and a boat whose surge cap may be within this of binding (m/s times a unit normal)

# The kernel's own scratch layouts: the three distinct sig() errors (ebuf's rows), the first exponent row past
# each, and where the laws' outputs hold the observers' U and r rates (the actuator saturation corrects them).
_E_ESO, _E_TRACK, _E_TD = 0, 1, 2
_ESO_END, _TRACK_END = ERR_ESO.stop, ERR_TRACK.stop
_L_U_HAT, _L_R_HAT = L_RATES + U_HAT - UC_HAT, L_RATES + R_HAT - UC_HAT
_COVER, _RETURN, _CHARGE, _LEAVE = int(Mode.COVER), int(Mode.RETURN), int(Mode.CHARGE), int(Mode.LEAVE)

_PI = math.pi
_TWO_PI = 2.0 * math.pi
_BLEND_START = 0.05  # vessel.BLEND_START_M_PER_S
_BLEND_INV_WIDTH = 1.0 / 0.15  # 1 / vessel.BLEND_WIDTH_M_PER_S
_FD_H = 1e-6  # directional difference of the ESO truth monitor (Simulation._monitor_eso)
_TINY = float(np.finfo(float).tiny)  # guidance.saturate_norm's denominator floor for a zero limit
_NO_SEGMENTS = np.zeros((1, 2, 2))  # a (never read) stand-in for "no coast segments"


def _ufunc_loop(ufunc: np.ufunc) -> tuple[npt.NDArray[np.uint64], Any]:
    """numpy's float64 loop of a binary ufunc as (function, context, auxdata) addresses (uint64 (3,)), and the
    capsule that owns them (kept alive by the caller), via the experimental ufunc._get_strided_loop API that
    numpy provides for numba-like callers. The kernel calls it on contiguous buffers, so its results are bit
    for bit the numpy step's, whichever of numpy's SIMD or scalar loops this CPU dispatches to. Zeros when
    unavailable: the kernel then calls the C library's function."""
    none = np.zeros(3, dtype=np.uint64)
    try:
        f8 = np.dtype(np.float64)
        _, info = ufunc._resolve_dtypes_and_context((f8, f8, f8))  # type: ignore[attr-defined]
        ufunc._get_strided_loop(info)  # type: ignore[attr-defined]
        get = ctypes.pythonapi.PyCapsule_GetPointer
        get.restype, get.argtypes = ctypes.c_void_p, [ctypes.py_object, ctypes.c_char_p]
        ptr = get(info, b"numpy_1.24_ufunc_call_info")
        # struct {loop *func; context *context; NpyAuxData *auxdata; npy_bool requires_pyapi; ...}
        fields = (ctypes.c_void_p * 3).from_address(ptr)
        requires_pyapi = ctypes.c_bool.from_address(ptr + 3 * ctypes.sizeof(ctypes.c_void_p)).value
        if not fields[0] or requires_pyapi:
            return none, None
        return np.array([fields[0], fields[1] or 0, fields[2] or 0], dtype=np.uint64), info
    except (AttributeError, TypeError, ValueError, OSError):  # pragma: no cover - numpy without the API
        return none, None


# power: the sig() terms, most of the kernel's cost (numpy's SIMD pow is ~3x cheaper than libm's); arctan2:
# the course angle and psi_c. Kept alive with their capsules for the process. _POWER_LOOP[3] = 1: numpy's pow
# gives exactly 1 for exponent 0 (IEEE 754; checked here on special values), so the kernel skips those calls.
_POWER_LOOP, _POWER_LOOP_OWNER = _ufunc_loop(np.power)
_POW0 = np.array([0.0, -0.0, 5e-324, 1e-300, 0.3, 1.0, 7.0, 1e300, np.inf, np.nan] * 2)
with np.errstate(all="ignore"):
    _POWER_LOOP = np.append(_POWER_LOOP, np.uint64(bool(np.all(np.power(_POW0, np.zeros(1)) == 1.0))))
_ATAN2_LOOP, _ATAN2_LOOP_OWNER = _ufunc_loop(np.arctan2)
_HYPOT_LOOP, _HYPOT_LOOP_OWNER = _ufunc_loop(np.hypot)  # the keep-in / keep-apart rows' distances


# ----------------------------------------------------------------------------------- the kernel's arguments
# `advance` takes its arrays in a few named groups (numba passes a NamedTuple of arrays as one argument and
# reads its fields by name at no cost). CompiledStep builds those it owns once (Params, Handover, Samples)
# and, at each call, those that view the Simulation's own arrays, which its discrete part may replace (State,
# Plan, Safety, Pre).


class Flags(NamedTuple):
    """The call's switches."""

    pre_done: bool  # the first step's discrete part ran in Python (its E', h_en, h, grad eps are in Pre)
    qstar_given: bool  # continue the step NEED_QP stopped in, with q* in Handover.qs
    rows_on: bool  # the SafetyFilter planned keep-in / keep-apart rows for this interval
    covered: bool  # the coverage event's state (Simulation._covered)
    cvt_every: int  # steps between CVT updates
    monitor_every: int  # steps between the 10 Hz monitors


class Params(NamedTuple):
    """The parameters of one Simulation's closed loop (CompiledStep, rebuilt after every edit)."""

    prm: FloatArray  # the scalars (N_PRM,), indexed by state.P_*
    law_nnz: npt.NDArray[np.int64]  # the linear laws (10, 22) by rows: their nonzero entries' count,
    law_col: npt.NDArray[np.int64]  # ... columns (10, W)
    law_val: FloatArray  # ... and values (10, W), in column order
    exps: FloatArray  # the sig() exponents (9,), one per error row (state.ERR_*)
    inv_mass2: FloatArray  # 1 / (m_u, m_r), the observers' input gains
    inv_mass3: FloatArray  # 1 / (m_u, m_v, m_r) of the plant
    limit: FloatArray  # the actuators' limits (2,) (inf: none; prm[P_HAS_LIMIT])
    vessel: FloatArray  # the hidden plant's coriolis, linear, quadratic, cubic coefficients (4 x 3,)
    d_const: FloatArray  # Disturbance: the constant (3,) ...
    d_amp: FloatArray  # ... the terms' amplitudes (T,), frequencies (T,) and phases (T, N),
    d_omega: FloatArray
    d_phase: FloatArray
    d_chan: npt.NDArray[np.int64]  # ... the channel of each term (T,)
    d_uniform: npt.NDArray[np.bool_]  # ... and whether its phase is one double for all boats (T,)
    pw: npt.NDArray[np.uint64]  # numpy's power loop (see _ufunc_loop; zeros: the C library's)
    at: npt.NDArray[np.uint64]  # numpy's arctan2 loop


class State(NamedTuple):
    """The Simulation's continuous state and filters, updated in place."""

    z: FloatArray  # (15, N), rows state.X ... state.GR_HAT
    pc_xi: FloatArray  # the centroid filter's state (N, 2) ...
    pc_rate: FloatArray  # ... and rate (N, 2)
    beta_xi: FloatArray  # the sideslip filter's state (N,)
    psic_xi: FloatArray  # the course command filter's state (N,)
    psi_c: FloatArray  # the course command (N,)
    stats: FloatArray  # the invariant monitors (N_STATS,), state.S_*


class Plan(NamedTuple):
    """The discrete part's decisions, held by the kernel between them: modes, the partition's goals, the docks."""

    modes: npt.NDArray[np.int8]  # (N,) Mode codes
    active: npt.NDArray[np.bool_]  # (N,) in the partition (COVER, LEAVE)
    direct: npt.NDArray[np.bool_]  # (N,) steering straight for the target (the feed-forward applies)
    may_charge: npt.NDArray[np.bool_]  # (N,) its dock would take it (docks.may_charge)
    alerted: npt.NDArray[np.bool_]  # (N,) the negative-margin alert was raised
    targets: FloatArray  # (N, 2) the partition's targets
    goal: FloatArray  # (N, 2) where the guidance steers (the target, the station or a path's vertex)
    anchor: FloatArray  # (N, 2) the distance home's anchor (geodesic eps) ...
    offset: FloatArray  # (N,) ... and the path's length beyond it
    station: FloatArray  # (N, 2) the dock's position ...
    radius: FloatArray  # (N,) ... and charging radius
    wait_mv: FloatArray  # (N,) the queue-aware reserve (Simulation._wait_mv)
    row_mv: FloatArray  # (N,) the trip's energy row (Simulation._row_mv)
    target_now: FloatArray  # (N, 2) the target as the log shows it


class Safety(NamedTuple):
    """The SafetyFilter's plan for the interval (keep-in and keep-apart rows)."""

    seg: npt.NDArray[np.int64]  # (N, K_LAND) coast segments, -1 unused
    nb: npt.NDArray[np.int64]  # (N, K_NEIGHBOURS) neighbours, -1 unused
    segments: FloatArray  # (S, 2, 2)
    keep_clear: FloatArray  # (N,) clearance
    on_land: npt.NDArray[np.bool_]  # (N,) the land normals flip


class Pre(NamedTuple):
    """The first step's barrier as Python evaluated it (with Flags.pre_done or qstar_given)."""

    e_dot: FloatArray  # (N,)
    h_en: FloatArray  # (N,)
    h: FloatArray  # (N,)
    n_grad: FloatArray  # (N, 2) grad eps


class Handover(NamedTuple):
    """What the kernel hands back, and keeps between calls (CompiledStep's own arrays)."""

    work: FloatArray  # (6, 15, N) scratch: the copy of z, the stage state (the failed state on NON_FINITE), k1..k4
    out: FloatArray  # (N_OUT, N) the last step's quantities, state.O_*
    q0: FloatArray  # (N, 2) the velocity after the energy QP (before the |q*| saturation)
    qs: FloatArray  # (N, 2) q* (NEED_QP: the kernel's q0 out, Python's q* in)
    qc: FloatArray  # (N, 2) q_c of the step (NEED_QP)
    cand: npt.NDArray[np.bool_]  # (N,) boats whose q0 may violate a planned row (NEED_QP)
    hold: FloatArray  # (N_HOLD, N) the step held for Python, state.H_*
    hold_n: FloatArray  # (N, 2) its grad eps
    tw_end: FloatArray  # (3, N) the disturbance at the last step's t + dt ...
    tw_t: FloatArray  # (1,) ... and that t (NaN: none)


class Samples(NamedTuple):
    """Fleet samples taken inside the kernel (Simulation._plan_samples)."""

    steps: npt.NDArray[np.int64]  # (M,) sorted: after the step that makes the step index steps[n[0]] ...
    buf: FloatArray  # (M, 24, N) ... its fleet columns go to buf[n[0]]
    n: npt.NDArray[np.int64]  # (1,) and n[0] counts up
    rows: npt.NDArray[np.int64]  # (22,) state.FLEET_Z_ROWS


def _njit(fn: Any) -> Any:
    if numba is None:  # pragma: no cover
        return fn
    return _jit.njit(fn)


@_njit
def _nmax(a: float, b: float) -> float:
    # np.maximum: NaN propagates
    if a != a or a >= b:
        return a
    return b


@_njit
def _nmin(a: float, b: float) -> float:
    if a != a or a <= b:
        return a
    return b


@_njit
def _segment_offset(px: float, py: float, segments: FloatArray, sg: int) -> tuple[float, float]:
    """p minus its closest point on coast segment `sg` (as SafetyFilter.rows computes it, operation for
    operation): shared by the kernel's row check and `_safety_rows`."""
    a0x = segments[sg, 0, 0]
    a0y = segments[sg, 0, 1]
    abx = segments[sg, 1, 0] - a0x
    aby = segments[sg, 1, 1] - a0y
    t = ((px - a0x) * abx + (py - a0y) * aby) / _nmax(abx * abx + aby * aby, 1e-300)
    t = _nmin(_nmax(t, 0.0), 1.0)
    return px - (a0x + t * abx), py - (a0y + t * aby)


@_njit
def _wrap(x: float) -> float:
    # _math.wrap: pi - mod(pi - x, 2 pi) with numpy's floored modulo (npy_divmod's remainder: fmod, then the
    # divisor's sign). fmod(a, 2 pi) is exactly a for |a| < 2 pi (the usual case), so fmod runs only beyond.
    a = _PI - x
    m = a if -_TWO_PI < a < _TWO_PI else np.fmod(a, _TWO_PI)
    if m != 0.0:
        if m < 0.0:  # (the divisor 2 pi is positive)
            m += _TWO_PI
    else:
        m = 0.0  # copysign(0, 2 pi)
    return _PI - m


@_njit
def _sig(x: float, a: float) -> float:
    if a == 0.0:  # |x|^0 = 1 for every x (numpy's power too)
        return math.copysign(1.0, x)
    return math.copysign(abs(x) ** a, x)


if numba is not None:

    @_intrinsic
    def _call_strided_loop(typingctx: Any, fn: Any, ctx: Any, data: Any, dims: Any, strides: Any,
                           aux: Any) -> Any:
        """Call numpy's strided loop `fn` (an address) as int fn(context, data, dimensions, strides, auxdata)."""
        sig = numba.types.int32(fn, ctx, data, dims, strides, aux)

        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            i8p = _ir.IntType(8).as_pointer()
            fnty = _ir.FunctionType(_ir.IntType(32), [i8p] * 5)
            f = builder.inttoptr(args[0], fnty.as_pointer())
            return builder.call(f, [builder.inttoptr(a, i8p) for a in args[1:]])

        return sig, codegen
else:  # pragma: no cover
    def _call_strided_loop(*args: Any) -> int:
        raise RuntimeError("numba is not installed")


@_njit
def _abs_pow(ebuf: FloatArray, exps: FloatArray, pbuf: FloatArray, pw: npt.NDArray[np.uint64],
             call: npt.NDArray[np.int64]) -> None:
    """pbuf[k] = |e_src(k)| ** exps[k] (9, 2, N), as sig() computes it: numpy's float64 power loop on the
    same values (so the same function, SIMD or not, as in the numpy step), or the C library's pow when that
    loop could not be obtained (pw[0] = 0; identical to numpy only with its SIMD dispatch off)."""
    n2 = pbuf.shape[1] * pbuf.shape[2]
    if pw[0] == 0:
        for k in range(N_EXPONENTS):
            src = _E_ESO if k < _ESO_END else (_E_TRACK if k < _TRACK_END else _E_TD)
            for c in range(2):
                for i in range(pbuf.shape[2]):
                    pbuf[k, c, i] = ebuf[1, src, c, i] ** exps[k]
        return
    # call = [data pointers (3), dimension (1), strides (3)], one call per exponent over both channels
    call[3] = n2
    call[4] = 8
    call[5] = 0
    call[6] = 8
    base = call.ctypes.data
    for k in range(N_EXPONENTS):
        src = _E_ESO if k < _ESO_END else (_E_TRACK if k < _TRACK_END else _E_TD)
        if exps[k] == 0.0 and pw[3] != 0:  # the sign term: numpy's pow(x, 0) is 1 for every x (checked)
            pbuf[k, :, :] = 1.0
            continue
        call[0] = ebuf[1, src].ctypes.data
        call[1] = exps[k:].ctypes.data
        call[2] = pbuf[k].ctypes.data
        _call_strided_loop(pw[0], pw[1], base, base + 24, base + 32, pw[2])  # type: ignore[call-arg]  # numba supplies typingctx


@_njit
def _binary_loop(loop: npt.NDArray[np.uint64], a: FloatArray, b: FloatArray, out: FloatArray,
                 call: npt.NDArray[np.int64]) -> None:
    """out = ufunc(a, b) over contiguous 1-D arrays with the numpy loop `loop` (see `_ufunc_loop`)."""
    call[0] = a.ctypes.data
    call[1] = b.ctypes.data
    call[2] = out.ctypes.data
    call[3] = out.shape[0]
    call[4] = 8
    call[5] = 8
    call[6] = 8
    base = call.ctypes.data
    _call_strided_loop(loop[0], loop[1], base, base + 24, base + 32, loop[2])  # type: ignore[call-arg]  # numba supplies typingctx


@_njit
def _course(u: FloatArray, v: FloatArray, beta: FloatArray, U: FloatArray, xbuf: FloatArray,
                abuf: FloatArray, at: npt.NDArray[np.uint64], call: npt.NDArray[np.int64]) -> None:
    """vessel.course for all boats: beta, U (N,) from u, v (N,); arctan2 by numpy's loop `at` (if any)."""
    n = u.shape[0]
    for i in range(n):
        xbuf[i] = _nmax(u[i], 1e-9)
    if at[0] != 0:
        _binary_loop(at, v, xbuf, abuf, call)
    else:
        for i in range(n):
            abuf[i] = math.atan2(v[i], xbuf[i])
    for i in range(n):
        w = _nmin(_nmax((u[i] - _BLEND_START) * _BLEND_INV_WIDTH, 0.0), 1.0)
        b = w * abuf[i]
        beta[i] = b
        U[i] = u[i] * math.cos(b) + v[i] * math.sin(b)


@_njit
def _rates(z: FloatArray, zi: int, dz: FloatArray, tw: FloatArray, u_c: FloatArray, r_c: FloatArray,
           e_dot: FloatArray, params: Params, tau_out: FloatArray, U_in: FloatArray, use_U_in: bool,
           scratch: tuple[Any, ...]) -> None:
    """dz/dt of stage state z[zi] into dz (15, N), like Simulation._rates; tau into tau_out (2, N).

    U_in (N,): the total speed of z[zi] when `use_U_in` (the step's discrete part computed it from the same
    state); else computed by `_course`. [deviation] The sig() terms are evaluated in passes over all boats:
    the errors first, into ebuf (2, 3, 2, N) (signed, |.|; ESO, tracking, TD errors x 2 channels), then |e|^a
    at once into pbuf (9, 2, N) with numpy's own power loop (Params.pw, see `_ufunc_loop`), then the laws
    (into sbuf (32, N)). scratch = (ebuf, pbuf, call, cbuf, sbuf), `advance`'s.
    """
    ebuf, pbuf, call, cbuf, sbuf = scratch
    law_nnz, law_col, law_val, limit = params.law_nnz, params.law_col, params.law_val, params.limit
    inv_mass2, inv_mass3, at = params.inv_mass2, params.inv_mass3, params.at
    has_limit = params.prm[P_HAS_LIMIT] != 0.0
    vessel = params.vessel
    cor = vessel[0:3]
    lin = vessel[3:6]
    quad = vessel[6:9]
    cub = vessel[9:12]
    n = dz.shape[1]
    if not use_U_in:
        _course(z[zi, SURGE], z[zi, SWAY], cbuf[0], cbuf[1], cbuf[2], cbuf[3], at, call)
        U_in = cbuf[1]
    for i in range(n):
        meas0 = U_in[i]
        meas1 = z[zi, YAW_RATE, i]
        # err rows (9, 2): ESO error x 5 exponents, tracking error x 2, TD error x 2 (three distinct errors)
        e0 = z[zi, U_HAT, i] - meas0
        e1 = z[zi, R_HAT, i] - meas1
        ebuf[0, _E_ESO, 0, i] = e0
        ebuf[0, _E_ESO, 1, i] = e1
        ebuf[1, _E_ESO, 0, i] = abs(e0)
        ebuf[1, _E_ESO, 1, i] = abs(e1)
        e0 = meas0 - z[zi, UC_HAT, i]
        e1 = meas1 - z[zi, RC_HAT, i]
        ebuf[0, _E_TRACK, 0, i] = e0
        ebuf[0, _E_TRACK, 1, i] = e1
        ebuf[1, _E_TRACK, 0, i] = abs(e0)
        ebuf[1, _E_TRACK, 1, i] = abs(e1)
        e0 = z[zi, UC_HAT, i] - u_c[i]
        e1 = z[zi, RC_HAT, i] - r_c[i]
        ebuf[0, _E_TD, 0, i] = e0
        ebuf[0, _E_TD, 1, i] = e1
        ebuf[1, _E_TD, 0, i] = abs(e0)
        ebuf[1, _E_TD, 1, i] = abs(e1)
    _abs_pow(ebuf, params.exps, pbuf, params.pw, call)
    # The rest in passes over the boats (structure of arrays: the arithmetic passes vectorise across boats;
    # each element's operations are the per-boat ones, in the same order).
    S = sbuf[0:N_TERMS]  # the terms [sig (18), g_hat (2), cmd_dot (2)] (22, N)
    O = sbuf[N_TERMS:N_TERMS + N_LAWS]  # the laws' outputs [tau (2), TD rates (4), ESO rates (4)] (10, N)
    for k in range(N_EXPONENTS):
        src = _E_ESO if k < _ESO_END else (_E_TRACK if k < _TRACK_END else _E_TD)
        for c in range(2):
            for i in range(n):
                S[2 * k + c, i] = math.copysign(pbuf[k, c, i], ebuf[0, src, c, i])
    for i in range(n):
        S[T_G_HAT, i] = z[zi, GU_HAT, i]
        S[T_G_HAT + 1, i] = z[zi, GR_HAT, i]
        S[T_CMD_DOT, i] = z[zi, UC_DOT, i]
        S[T_CMD_DOT + 1, i] = z[zi, RC_DOT, i]
    # the linear laws, nonzero entries only, in column order (the reference's einsum order)
    for row in range(N_LAWS):
        for i in range(n):
            O[row, i] = 0.0
        for j in range(law_nnz[row]):
            val = law_val[row, j]
            col = law_col[row, j]
            for i in range(n):
                O[row, i] += val * S[col, i]
    if has_limit:
        for i in range(n):
            tau0 = O[L_TAU_U, i]
            tau1 = O[L_TAU_R, i]
            a0 = _nmin(_nmax(tau0, -limit[0]), limit[0])
            a1 = _nmin(_nmax(tau1, -limit[1]), limit[1])
            O[_L_U_HAT, i] += (a0 - tau0) * inv_mass2[0]
            O[_L_R_HAT, i] += (a1 - tau1) * inv_mass2[1]
            O[L_TAU_U, i] = a0
            O[L_TAU_R, i] = a1
    for i in range(n):
        u = z[zi, SURGE, i]
        v = z[zi, SWAY, i]
        psi_b = z[zi, PSI_B, i]
        cps = math.cos(psi_b)
        sps = math.sin(psi_b)
        dz[X, i] = u * cps - v * sps
        dz[Y, i] = u * sps + v * cps
    for i in range(n):
        u = z[zi, SURGE, i]
        v = z[zi, SWAY, i]
        r = z[zi, YAW_RATE, i]
        tau0 = O[L_TAU_U, i]
        tau1 = O[L_TAU_R, i]
        dz[PSI_B, i] = r
        # vessel.hidden_forces: coriolis - (lin + quad |w| + cub w w) w, then + tau_w and the inputs
        f0 = cor[0] * v * r - (lin[0] + quad[0] * abs(u) + cub[0] * u * u) * u
        f1 = cor[1] * u * r - (lin[1] + quad[1] * abs(v) + cub[1] * v * v) * v
        f2 = cor[2] * u * v - (lin[2] + quad[2] * abs(r) + cub[2] * r * r) * r
        f0 = f0 + tw[0, i]
        f1 = f1 + tw[1, i]
        f2 = f2 + tw[2, i]
        f0 += tau0
        f2 += tau1
        dz[SURGE, i] = f0 * inv_mass3[0]
        dz[SWAY, i] = f1 * inv_mass3[1]
        dz[YAW_RATE, i] = f2 * inv_mass3[2]
        dz[ENERGY, i] = e_dot[i]
        tau_out[0, i] = tau0
        tau_out[1, i] = tau1
    for row in range(N_STATES - UC_HAT):
        for i in range(n):
            dz[UC_HAT + row, i] = O[L_RATES + row, i]


@_njit
def _disturbance(t: float, params: Params, tw: FloatArray) -> None:
    """Disturbance.at_times for one time: tau_w (3, N). A term whose phase is the same double for every boat
    (Params.d_uniform; per_vehicle_phase off) has the same sine for all: computed once."""
    const, amp, omega, phase = params.d_const, params.d_amp, params.d_omega, params.d_phase
    chan, uniform = params.d_chan, params.d_uniform
    n = tw.shape[1]
    for c in range(3):
        for i in range(n):
            tw[c, i] = 0.0  # the sum of the channel's terms, in term order, then the constant
        for j in range(amp.shape[0]):
            if chan[j] != c:
                continue
            if uniform[j]:
                val = amp[j] * math.sin(omega[j] * t + phase[j, 0])
                for i in range(n):
                    tw[c, i] += val
            else:
                for i in range(n):
                    tw[c, i] += amp[j] * math.sin(omega[j] * t + phase[j, i])
        for i in range(n):
            tw[c, i] = const[c] + tw[c, i]


# ----------------------------------------------------------------------------------- the phases of a step
# Each helper mirrors the numpy function it is named after, operation for operation
# (tests/engine/test_compiled_phases.py holds each against it); `advance` strings them together as
# Simulation._discrete_phase and _continuous_phase do.


@_njit
def _energy_barriers(z: FloatArray, plan: Plan, prm: FloatArray, inside: npt.NDArray[np.bool_], e_dot: FloatArray,
                     h_en: FloatArray, h: FloatArray, n0: FloatArray, n1: FloatArray) -> None:
    """The battery and energy-barrier part of Simulation._discrete_phase for all boats: inside (battery.
    inside_station & docks.may_charge), E' (battery.energy_rate), h_en (EnergyBarrier.evaluate with the
    geodesic anchor and offset, less the queue-aware reserve `wait_mv`), h and grad eps (n0, n1)."""
    station, radius, may_charge, anchor = plan.station, plan.radius, plan.may_charge, plan.anchor
    offset, wait_mv = plan.offset, plan.wait_mv
    slope = prm[P_SLOPE]
    for i in range(z.shape[1]):
        px = z[X, i]
        py = z[Y, i]
        energy = z[ENERGY, i]
        dx = px - station[i, 0]
        dy = py - station[i, 1]
        # in its dock's disk, and the dock would take it (docks.may_charge; held over the interval)
        ins = dx * dx + dy * dy <= radius[i] * radius[i] and may_charge[i]
        inside[i] = ins
        if ins:
            e_dot[i] = prm[P_KCHG] * (1.0 if energy < prm[P_EMAX] else 0.0)
        else:
            e_dot[i] = -prm[P_KDIS]
        ax = px - anchor[i, 0]
        ay = py - anchor[i, 1]
        dist = math.hypot(ax, ay)
        reach = dist + offset[i]
        eps = prm[P_RES] + slope * _nmax(reach - radius[i], 0.0)
        if reach > radius[i]:
            m = _nmax(dist, 1e-12)
            n0[i] = slope * ax / m
            n1[i] = slope * ay / m
        else:
            n0[i] = 0.0
            n1[i] = 0.0
        he = (energy - prm[P_EMIN] - eps) - wait_mv[i]  # the queue-aware reserve (Simulation._wait_mv)
        h_en[i] = he
        h[i] = _nmin(he, prm[P_EMAX] - energy)


@_njit
def _next_mode(mode: int, h_en: float, energy: float, inside: bool, trigger_mv: float, full_mv: float) -> int:
    """modes.next_modes for one boat."""
    if mode == _COVER and h_en <= trigger_mv:
        return _RETURN
    if mode == _RETURN and inside:
        return _CHARGE
    if mode == _CHARGE:
        if energy >= full_mv:
            return _LEAVE
        if not inside and energy < full_mv:
            return _RETURN
    if mode == _LEAVE and not inside:
        return _COVER
    return mode


@_njit
def _covered(z: FloatArray, targets: FloatArray, covered: bool, prm: FloatArray) -> bool:
    """Simulation._check_coverage's test with every boat active: max |p - target| within the tolerance (its
    hysteresis: once achieved, lost only beyond (1 + margin) x tolerance)."""
    dmax = -np.inf
    for i in range(z.shape[1]):
        d = math.hypot(z[X, i] - targets[i, 0], z[Y, i] - targets[i, 1])
        if d > dmax or d != d:
            dmax = d
    return dmax <= (prm[P_COV_TOL_LOST] if covered else prm[P_COV_TOL])


@_njit
def _dirty_derivative(s: float, xi: float, tau: float, factor: float) -> tuple[float, float]:
    """guidance.DirtyDerivative.update for one value: (rate, new xi); `factor` is 1 - exp(-dt / tau)."""
    d = s - xi
    return d / tau, xi + d * factor


@_njit
def _dirty_derivative_angular(s: float, xi: float, tau: float, factor: float) -> tuple[float, float]:
    """DirtyDerivative.update with angular=True (the difference wrapped) for one value: (rate, new xi)."""
    d = _wrap(s - xi)
    return d / tau, xi + d * factor


@_njit
def _saturate_norm(x: float, y: float, limit: float) -> tuple[float, float]:
    """guidance.saturate_norm for one vector: scaled down to norm <= limit (limit 0: exact zeros)."""
    f = limit / _nmax(math.hypot(x, y), limit if limit > 0 else _TINY)
    return x * f, y * f


@_njit
def _nominal_velocity(px: float, py: float, gx: float, gy: float, ffx: float, ffy: float, use_ff: bool,
                      k_q: float, delta_q: float) -> tuple[float, float]:
    """guidance.nominal_velocity (4) for one boat: the saturated pull toward the goal plus the feed-forward."""
    ex = px - gx
    ey = py - gy
    scale = k_q / math.sqrt(ex * ex + ey * ey + delta_q * delta_q)
    act = 1.0 if use_ff else 0.0
    return -scale * ex + ffx * act, -scale * ey + ffy * act


@_njit
def _project_single_constraint(qx: float, qy: float, n0: float, n1: float, bound: float) -> tuple[float, float]:
    """barrier.project_single_constraint (the energy QP (5) in closed form) for one boat."""
    nn = n0 * n0 + n1 * n1
    viol = (n0 * qx + n1 * qy) - bound
    lam = _nmax(0.0, viol) / _nmax(nn, 1e-300) if nn > 0.0 else 0.0
    return qx - lam * n0, qy - lam * n1


@_njit
def _planned_rows_violated(i: int, qx: float, qy: float, psi_i: float, z: FloatArray, safety: Safety,
                           prm: FloatArray) -> bool:
    """Boat i's planned keep-in and keep-apart rows (barrier.SafetyFilter.rows) at its position: may q
    violate one (by more than SafetyFilter.solve's 1e-9, less CAND_MARGIN), or may its surge along the
    heading psi_i break one (barrier.surge_cap within SURGE_MARGIN of binding)? Python then decides exactly."""
    seg, nb, segments, keep_clear, on_land = safety.seg, safety.nb, safety.segments, safety.keep_clear, safety.on_land
    c_i = False
    px = z[X, i]
    py = z[Y, i]
    sign = -1.0 if on_land[i] else 1.0
    cps = math.cos(psi_i)
    sps = math.sin(psi_i)
    u_pred = _nmax(0.0, qx * cps + qy * sps)  # U_c before the |q*| saturation (which only lowers it)
    for kk in range(seg.shape[1]):
        sg = seg[i, kk]
        if sg < 0:
            continue
        ddx, ddy = _segment_offset(px, py, segments, sg)
        dist = math.hypot(ddx, ddy)
        m = _nmax(dist, 1e-12)
        bb = prm[P_ALPHA_LAND] * (sign * dist - keep_clear[i])
        ax = -(sign * ddx / m)
        ay = -(sign * ddy / m)
        if ax * qx + ay * qy - bb > 1e-9 - CAND_MARGIN:
            c_i = True
        ah = ax * cps + ay * sps
        if ah > 0.5 * SURGE_ROW_MIN and ah * u_pred - _nmax(bb, 0.0) > -SURGE_MARGIN:
            c_i = True
    for kk in range(nb.shape[1]):
        j = nb[i, kk]
        if j < 0:
            continue
        ddx = px - z[X, j]
        ddy = py - z[Y, j]
        dist = math.hypot(ddx, ddy)
        m = _nmax(dist, 1e-12)
        bb = 0.5 * prm[P_ALPHA_COL] * (dist - prm[P_D_SAFE])
        ax = -(ddx / m)
        ay = -(ddy / m)
        if ax * qx + ay * qy - bb > 1e-9 - CAND_MARGIN:
            c_i = True
        ah = ax * cps + ay * sps
        if ah > 0.5 * SURGE_ROW_MIN and ah * u_pred - _nmax(bb, 0.0) > -SURGE_MARGIN:
            c_i = True
    return c_i


@_njit
def _course_command(sat: FloatArray, psi_c: FloatArray, hold_speed: float, at: npt.NDArray[np.uint64],
                    call: npt.NDArray[np.int64]) -> None:
    """yaw.course_command: psi_c = atan2(q*_y, q*_x) (numpy's loop `at`, if any) where |q*| >= the hold speed,
    else held; q* in sat[0:2] (2, N), its atan2 into sat[2]; psi_c (N,) updated in place."""
    n = psi_c.shape[0]
    if at[0] != 0:
        _binary_loop(at, sat[1], sat[0], sat[2], call)
    else:
        for i in range(n):
            sat[2, i] = math.atan2(sat[1, i], sat[0, i])
    for i in range(n):
        if math.hypot(sat[0, i], sat[1, i]) >= hold_speed:
            psi_c[i] = sat[2, i]


@_njit
def _yaw_rate_command(psi: float, psi_c: float, beta_rate: float, psi_c_rate: float, k_r: float, delta_r: float,
                      r_max: float) -> float:
    """yaw.yaw_rate_command (6) for one boat."""
    e = _wrap(psi - psi_c)
    rc = -k_r * e / math.sqrt(e * e + delta_r * delta_r) - beta_rate + psi_c_rate
    return _nmin(_nmax(rc, -r_max), r_max)


@_njit
def _rk4(z: FloatArray, handover: Handover, t: float, tw: FloatArray, u_c: FloatArray, r_c: FloatArray,
         e_dot: FloatArray, tau: FloatArray, tau1: FloatArray, U_now: FloatArray, params: Params,
         scratch: tuple[Any, ...]) -> None:
    """The RK4 step of Simulation._continuous_phase (SPEC 11), guidance held over the step: z (15, N) at time t
    to zs[1] (its energy clipped at E_max), with zs = work[0:2] (zs[0] a copy of z) and the stages' rates in
    work[2:6]; tau (2, N) at z. tau_w is Disturbance.at_times at t, t + dt / 2 and t + dt (tw_end keeps the
    last, tw_t its time: the next step's t is most often the same double, then its tau_w is reused)."""
    work, tw_end, tw_t = handover.work, handover.tw_end, handover.tw_t
    prm = params.prm
    zs = work[0:2]
    k1 = work[2]
    k2 = work[3]
    k3 = work[4]
    k4 = work[5]
    n = z.shape[1]
    dt = prm[P_DT]
    h2 = 0.5 * dt
    if t + 0.0 == tw_t[0]:  # the same double as the last step's t + dt (most steps): the same tau_w
        tw[:, :] = tw_end
    else:
        _disturbance(t + 0.0, params, tw)
    zs[0, :, :] = z
    _rates(zs, 0, k1, tw, u_c, r_c, e_dot, params, tau, U_now, True, scratch)
    _disturbance(t + h2, params, tw)
    for j in range(N_STATES):
        for i in range(n):
            zs[1, j, i] = z[j, i] + h2 * k1[j, i]
    _rates(zs, 1, k2, tw, u_c, r_c, e_dot, params, tau1, U_now, False, scratch)
    for j in range(N_STATES):
        for i in range(n):
            zs[1, j, i] = z[j, i] + h2 * k2[j, i]
    _rates(zs, 1, k3, tw, u_c, r_c, e_dot, params, tau1, U_now, False, scratch)
    tw_t[0] = t + dt
    _disturbance(tw_t[0], params, tw_end)
    for j in range(N_STATES):
        for i in range(n):
            zs[1, j, i] = z[j, i] + dt * k3[j, i]
    _rates(zs, 1, k4, tw_end, u_c, r_c, e_dot, params, tau1, U_now, False, scratch)
    w6 = dt / 6.0
    for j in range(N_STATES):
        for i in range(n):
            zs[1, j, i] = z[j, i] + w6 * (k1[j, i] + 2.0 * (k2[j, i] + k3[j, i]) + k4[j, i])
    e_max = prm[P_EMAX]
    for i in range(n):
        zs[1, ENERGY, i] = _nmin(zs[1, ENERGY, i], e_max)


@_njit
def _all_finite(z_new: FloatArray, tau: FloatArray) -> bool:
    """np.isfinite(z_new).all() and np.isfinite(tau).all(), as one branch-free pass (x - x is 0 only for
    finite x)."""
    ok = True
    for j in range(z_new.shape[0]):
        for i in range(z_new.shape[1]):
            ok &= z_new[j, i] - z_new[j, i] == 0.0
    for c in range(tau.shape[0]):
        for i in range(tau.shape[1]):
            ok &= tau[c, i] - tau[c, i] == 0.0
    return ok


@_njit
def _monitor_eso(z: FloatArray, k1: FloatArray, tau: FloatArray, U_now: FloatArray, params: Params,
                 stats: FloatArray, scratch: tuple[Any, ...]) -> None:
    """Simulation._monitor_eso after the settling time: the ESOs' error against the truth (never fed back)
    into stats. U at z is the step's U_now; U at z + h z' by _course (numpy's arctan2, as the monitor's)."""
    _, _, call, cbuf, sbuf = scratch
    prm, at = params.prm, params.at
    n = z.shape[1]
    sq_u = 0.0
    sq_r = 0.0
    mx_u = stats[S_ESO_MAX_U]
    mx_r = stats[S_ESO_MAX_R]
    for i in range(n):
        sbuf[0, i] = z[SURGE, i] + _FD_H * k1[SURGE, i]
        sbuf[1, i] = z[SWAY, i] + _FD_H * k1[SWAY, i]
    _course(sbuf[0], sbuf[1], cbuf[0], cbuf[1], cbuf[2], cbuf[3], at, call)
    for i in range(n):
        U0 = U_now[i]
        U1 = cbuf[1, i]
        g_u = (U1 - U0) / _FD_H - tau[0, i] / prm[P_M_U]
        g_r = k1[YAW_RATE, i] - tau[1, i] / prm[P_M_R]
        eu = abs(z[GU_HAT, i] - g_u)
        er = abs(z[GR_HAT, i] - g_r)
        sq_u += eu * eu
        sq_r += er * er
        mx_u = _nmax(mx_u, eu)
        mx_r = _nmax(mx_r, er)
    stats[S_ESO_SQ_U] += sq_u
    stats[S_ESO_SQ_R] += sq_r
    stats[S_ESO_MAX_U] = mx_u
    stats[S_ESO_MAX_R] = mx_r
    stats[S_ESO_COUNT] += n


@_njit
def _record_step(z: FloatArray, h_en: FloatArray, h: FloatArray, u_c: FloatArray, r_c: FloatArray,
                 tau: FloatArray, out: FloatArray, stats: FloatArray) -> None:
    """The end of Simulation._continuous_phase: the step's quantities into out, the invariants' extremes of
    the committed z (its energy) and of the step's h, h_en into stats."""
    n = z.shape[1]
    e_lo = z[ENERGY, 0]
    e_hi = z[ENERGY, 0]
    hmin = h[0]
    hemin = h_en[0]
    for i in range(n):
        e_lo = min(e_lo, z[ENERGY, i])
        e_hi = max(e_hi, z[ENERGY, i])
        hmin = min(hmin, h[i])
        hemin = min(hemin, h_en[i])
        out[O_H_EN, i] = h_en[i]
        out[O_H, i] = h[i]
        out[O_UC, i] = u_c[i]
        out[O_RC, i] = r_c[i]
        out[O_TAU_U, i] = tau[0, i]
        out[O_TAU_R, i] = tau[1, i]
    stats[S_MIN_E] = min(stats[S_MIN_E], e_lo)
    stats[S_MAX_E] = max(stats[S_MAX_E], e_hi)
    if hmin < stats[S_MIN_H]:
        stats[S_MIN_H] = hmin
    if hmin < stats[S_MIN_H_EN]:  # h <= h_en, so only then can the minimum of h_en fall
        stats[S_MIN_H_EN] = min(stats[S_MIN_H_EN], hemin)


@_njit
def advance(  # noqa: C901 - one loop over the steps, as Simulation._advance's
    step0: int, k_max: int, flags: Flags, params: Params, state: State, plan: Plan, safety: Safety, pre: Pre,
    handover: Handover, samples: Samples,
) -> tuple[int, int]:
    """Advance up to `k_max` steps from step index `step0`; returns (steps done, DONE | NEED_PRE | NEED_CVT |
    NEED_QP | NON_FINITE).

    Each step is Simulation._discrete_phase's barrier (`_energy_barriers`) and the checks of what only Python
    does (`_next_mode`, the margin alert, CVT updates and monitors, `_covered`), then _continuous_phase:
    guidance (4) (`_dirty_derivative`, `_saturate_norm`, `_nominal_velocity`), the energy QP (5)
    (`_project_single_constraint`), the planned rows (`_planned_rows_violated`), the |q*| saturation, yaw
    guidance (6) (`_course_command`, `_dirty_derivative_angular`, `_yaw_rate_command`), RK4 (`_rk4`, `_rates`,
    `_disturbance`), the finiteness check, the ESO monitor and the invariants (`_record_step`).

    State.z and the filters are updated in place; Handover.out gets the last step's h_en, h, U_c, r_c, tau
    and Handover.q0 its velocity after the energy QP. The first step's discrete part is skipped when
    `flags.pre_done` (Python ran it); that step then uses Python's E', h_en, h and grad eps (Pre), evaluated
    before the discrete part moved any anchor.

    Keep-in / keep-apart rows (`flags.rows_on`: the SafetyFilter planned some this interval, Safety): as in
    Simulation._continuous_phase the energy bound is capped (b_cap) and q0 = the closed-form projection under
    it; each boat's planned rows are evaluated at p and a boat whose q0 may violate one is flagged in
    Handover.cand. If any is, the kernel returns NEED_QP *inside* that step (after the centroid filter's
    update, before anything q*-dependent), with q_c in qc, q0 in qs, and the step in hold (H_*) and hold_n.
    Python solves those boats' QPs exactly as the numpy step does (SafetyFilter.solve) and calls again with
    `flags.qstar_given` (q* in qs): the step then continues from its q*. [deviation] The numpy step
    evaluates every boat's rows; here only planned ones, and only to flag candidates (Python re-evaluates the
    flagged boats' rows itself).

    Fleet samples without stopping (Samples): after the step that makes the step index steps[n[0]], its
    `Simulation.fleet_columns(derived=False)` goes to buf[n[0]] and n[0] counts up.
    """
    pre_done, qstar_given, rows_on, covered = flags.pre_done, flags.qstar_given, flags.rows_on, flags.covered
    cvt_every, monitor_every = flags.cvt_every, flags.monitor_every
    prm, at = params.prm, params.at
    z, stats, psi_c = state.z, state.stats, state.psi_c
    pc_xi, pc_rate, beta_xi, psic_xi = state.pc_xi, state.pc_rate, state.beta_xi, state.psic_xi
    modes, active, direct, alerted = plan.modes, plan.active, plan.direct, plan.alerted
    targets, goal, row_mv = plan.targets, plan.goal, plan.row_mv
    out, q0, qs, qc, cand = handover.out, handover.q0, handover.qs, handover.qc, handover.cand
    hold, hold_n = handover.hold, handover.hold_n
    n = z.shape[1]
    dt = prm[P_DT]
    zs = handover.work[0:2]  # zs[0] = z (copy), zs[1] = the stage state, then the new state
    k1 = handover.work[2]
    tw = np.empty((3, n))
    tau = np.empty((2, n))
    tau1 = np.empty((2, n))
    e_dot = np.empty(n)
    h_en = np.empty(n)
    h = np.empty(n)
    n0 = np.empty(n)
    n1 = np.empty(n)
    psi = np.empty(n)
    beta = np.empty(n)
    inside = np.empty(n, dtype=np.bool_)
    u_c = np.empty(n)
    r_c = np.empty(n)
    U_now = np.empty(n)  # total speed at the step's start (its discrete part and RK stage 1)
    ebuf = np.empty((2, 3, 2, n))  # the three errors, signed and |.|
    pbuf = np.empty((N_EXPONENTS, 2, n))
    callbuf = np.empty(7, dtype=np.int64)
    cbuf = np.empty((4, n))  # _course's scratch
    sbuf = np.empty((N_TERMS + N_LAWS, n))  # _rates' terms and law outputs
    sat = np.empty((3, n))  # saturated q* (x, y) and its atan2
    scratch = (ebuf, pbuf, callbuf, cbuf, sbuf)
    all_active = True
    for i in range(n):
        if not active[i]:
            all_active = False
    for k in range(k_max):
        s_idx = step0 + k
        # --- discrete-phase quantities: barrier, battery, course (the first step's from Python / a NEED_QP stop)
        if k == 0 and qstar_given:
            for i in range(n):
                beta[i] = hold[H_BETA, i]
                psi[i] = hold[H_PSI, i]
                U_now[i] = hold[H_SPEED, i]
        else:
            _course(z[SURGE], z[SWAY], beta, U_now, cbuf[2], cbuf[3], at, callbuf)
            for i in range(n):
                psi[i] = z[PSI_B, i] + beta[i]
        if k == 0 and pre_done:
            for i in range(n):
                e_dot[i] = pre.e_dot[i]
                h_en[i] = pre.h_en[i]
                h[i] = pre.h[i]
                n0[i] = pre.n_grad[i, 0]
                n1[i] = pre.n_grad[i, 1]
        else:
            _energy_barriers(z, plan, prm, inside, e_dot, h_en, h, n0, n1)
            # --- what only Python does: mode changes and alerts, CVT updates and monitors, coverage events
            for i in range(n):
                if _next_mode(modes[i], h_en[i], z[ENERGY, i], inside[i], prm[P_TRIG], prm[P_FULL]) != modes[i]:
                    return k, NEED_PRE
                if h[i] < -1.0 and not alerted[i]:
                    return k, NEED_PRE
            if s_idx % cvt_every == 0 or s_idx % monitor_every == 0:
                # a CVT update / the 10 Hz monitors, no mode change nor alert: Python's short discrete part
                # (Simulation._cvt_phase) with this step's E', h_en, h and grad eps
                _hold_barrier(hold, hold_n, e_dot, h_en, h, n0, n1)
                return k, NEED_CVT
            now_covered = _covered(z, targets, covered, prm) if all_active else False
            if now_covered != covered:
                return k, NEED_PRE
        # --- guidance (4), QP (5), saturation, yaw guidance (6)
        if not (k == 0 and qstar_given):  # (else: q* of this step from Python's QPs, the filter already run)
            flagged = False
            for i in range(n):
                # the centroid's feed-forward: DirtyDerivative.update then saturate_norm
                rx, pc_xi[i, 0] = _dirty_derivative(targets[i, 0], pc_xi[i, 0], prm[P_TAU_PC], prm[P_FAC_PC])
                ry, pc_xi[i, 1] = _dirty_derivative(targets[i, 1], pc_xi[i, 1], prm[P_TAU_PC], prm[P_FAC_PC])
                pc_rate[i, 0] = rx
                pc_rate[i, 1] = ry
                ffx, ffy = _saturate_norm(rx, ry, prm[P_RATE_MAX])
                qx, qy = _nominal_velocity(z[X, i], z[Y, i], goal[i, 0], goal[i, 1], ffx, ffy,
                                           active[i] and direct[i], prm[P_KQ], prm[P_DQ])
                qc[i, 0] = qx
                qc[i, 1] = qy
                b_en = e_dot[i] + prm[P_ALPHA] * (h_en[i] + row_mv[i])  # the trip's row (Simulation._row_mv)
                q0[i, 0], q0[i, 1] = _project_single_constraint(qx, qy, n0[i], n1[i], b_en)
                if not rows_on:
                    qs[i, 0] = q0[i, 0]
                    qs[i, 1] = q0[i, 1]
                    continue
                # the capped energy row of the extra-constraint step, its projection and the planned rows
                b_cap = _nmax(b_en, -math.hypot(n0[i], n1[i]) * prm[P_MAX_SPEED])
                qx, qy = _project_single_constraint(qx, qy, n0[i], n1[i], b_cap)
                qs[i, 0] = qx
                qs[i, 1] = qy
                hold[H_B_CAP, i] = b_cap
                hold[H_SURGE_CAP, i] = math.inf  # no surge cap unless Python sets one (a flagged boat)
                c_i = _planned_rows_violated(i, qx, qy, psi[i], z, safety, prm)
                cand[i] = c_i
                flagged = flagged or c_i
            if flagged:
                _hold_barrier(hold, hold_n, e_dot, h_en, h, n0, n1)
                for i in range(n):
                    hold[H_BETA, i] = beta[i]
                    hold[H_PSI, i] = psi[i]
                    hold[H_SPEED, i] = U_now[i]
                return k, NEED_QP
        for i in range(n):
            # |q*| saturation, then U_c of (5) clamped at 0
            qx, qy = _saturate_norm(qs[i, 0], qs[i, 1], prm[P_MAX_SPEED])
            sat[0, i] = qx
            sat[1, i] = qy
            u_c[i] = _nmax(0.0, qx * math.cos(psi[i]) + qy * math.sin(psi[i]))
            if rows_on:
                u_c[i] = _nmin(u_c[i], hold[H_SURGE_CAP, i])  # barrier.surge_cap of the boats Python flagged
        _course_command(sat, psi_c, prm[P_HOLD], at, callbuf)
        for i in range(n):
            psic_rate, psic_xi[i] = _dirty_derivative_angular(psi_c[i], psic_xi[i], prm[P_TAU_D], prm[P_FAC_D])
            beta_rate, beta_xi[i] = _dirty_derivative_angular(beta[i], beta_xi[i], prm[P_TAU_D], prm[P_FAC_D])
            r_c[i] = _yaw_rate_command(psi[i], psi_c[i], beta_rate, psic_rate, prm[P_KR], prm[P_DR], prm[P_RMAX])
        # --- RK4 (SPEC 11), guidance held over the step
        t = s_idx * dt
        _rk4(z, handover, t, tw, u_c, r_c, e_dot, tau, tau1, U_now, params, scratch)
        if not _all_finite(zs[1], tau):  # every step, before anything is committed (Simulation._fail_non_finite)
            for i in range(n):
                out[O_TAU_U, i] = tau[0, i]
                out[O_TAU_R, i] = tau[1, i]
            return k, NON_FINITE
        if s_idx % monitor_every == 0 and t >= prm[P_ESO_SETTLE]:
            _monitor_eso(z, k1, tau, U_now, params, stats, scratch)
        # --- commit
        z[:, :] = zs[1]
        _record_step(z, h_en, h, u_c, r_c, tau, out, stats)
        j = samples.n[0]
        if j < samples.steps.shape[0] and samples.steps[j] == s_idx + 1:
            _fleet_sample(z, out, samples.rows, plan.target_now, samples.buf[j])
            samples.n[0] = j + 1
    return k_max, DONE


@_njit
def _hold_barrier(hold: FloatArray, hold_n: FloatArray, e_dot: FloatArray, h_en: FloatArray, h: FloatArray,
                  n0: FloatArray, n1: FloatArray) -> None:
    """The step's E', h_en, h (hold[0:3]) and grad eps (hold_n (N, 2)) for Python (NEED_CVT, NEED_QP)."""
    for i in range(e_dot.shape[0]):
        hold[H_E_DOT, i] = e_dot[i]
        hold[H_H_EN, i] = h_en[i]
        hold[H_H, i] = h[i]
        hold_n[i, 0] = n0[i]
        hold_n[i, 1] = n1[i]


@_njit
def _fleet_sample(z: FloatArray, out: FloatArray, rows: npt.NDArray[np.int64], target_now: FloatArray,
                  dst: FloatArray) -> None:
    """Simulation.fleet_columns(derived=False) into dst (24, N); its derived rows (psi, beta, U) as zeros."""
    n = z.shape[1]
    for r in range(rows.shape[0]):
        zr = rows[r]
        for i in range(n):
            dst[r, i] = z[zr, i] if zr >= 0 else 0.0
    for i in range(n):
        dst[F_H_EN, i] = out[O_H_EN, i]
        dst[F_H, i] = out[O_H, i]
        dst[F_TAU_U, i] = out[O_TAU_U, i]
        dst[F_TAU_R, i] = out[O_TAU_R, i]
        dst[F_UC, i] = out[O_UC, i]
        dst[F_RC, i] = out[O_RC, i]
        dst[F_TARGET_X, i] = target_now[i, 0]
        dst[F_TARGET_Y, i] = target_now[i, 1]


@_njit
def nearest_distances(px: FloatArray, py: FloatArray) -> FloatArray:
    """Distance from each point to its nearest other point (N,), N >= 2: what
    `cKDTree(p).query(p, k=2)[0][:, 1]` gives, bit for bit (sqrt of (x_i - x_j)^2 + (y_i - y_j)^2 summed in
    that order), found on a uniform grid of ~1 point per cell searched ring by ring (exact, not approximate).
    The compiled engine's 10 Hz separation monitor: ~10x cheaper than building a k-d tree each time."""
    n = px.shape[0]
    x0 = px[0]
    x1 = px[0]
    y0 = py[0]
    y1 = py[0]
    for i in range(n):
        x0 = min(x0, px[i])
        x1 = max(x1, px[i])
        y0 = min(y0, py[i])
        y1 = max(y1, py[i])
    span = max(x1 - x0, y1 - y0)
    out = np.empty(n)
    if not (span > 0.0 and math.isfinite(span)):  # all at one point, or non-finite positions: the plain way
        for i in range(n):
            best = np.inf
            for j in range(n):
                if j != i:
                    dx = px[i] - px[j]
                    dy = py[i] - py[j]
                    d = dx * dx + dy * dy
                    if d < best or d != d:
                        best = d
            out[i] = math.sqrt(best)
        return out
    g = max(1, min(1024, int(math.sqrt(n))))
    h = span / g * (1.0 + 1e-12) + 1e-300
    cx = np.empty(n, dtype=np.int64)
    cy = np.empty(n, dtype=np.int64)
    count = np.zeros(g * g + 1, dtype=np.int64)
    for i in range(n):
        cx[i] = min(g - 1, int((px[i] - x0) / h))
        cy[i] = min(g - 1, int((py[i] - y0) / h))
        count[cx[i] * g + cy[i] + 1] += 1
    for c in range(g * g):
        count[c + 1] += count[c]
    fill = count[:-1].copy()
    items = np.empty(n, dtype=np.int64)
    for i in range(n):
        c = cx[i] * g + cy[i]
        items[fill[c]] = i
        fill[c] += 1
    for i in range(n):
        best = np.inf
        r = 0
        while True:
            for gx in range(cx[i] - r, cx[i] + r + 1):
                if gx < 0 or gx >= g:
                    continue
                ring_x = gx == cx[i] - r or gx == cx[i] + r
                for gy in range(cy[i] - r, cy[i] + r + 1):
                    if gy < 0 or gy >= g or not (ring_x or gy == cy[i] - r or gy == cy[i] + r):
                        continue
                    c = gx * g + gy
                    for m in range(count[c], count[c + 1]):
                        j = items[m]
                        if j != i:
                            dx = px[i] - px[j]
                            dy = py[i] - py[j]
                            d = dx * dx + dy * dy
                            if d < best:
                                best = d
            # points in rings beyond r are at least r cells away
            if (best <= (r * h) * (r * h)) or r >= g:
                break
            r += 1
        out[i] = math.sqrt(best)
    return out


@_njit
def _safety_rows(idx: npt.NDArray[np.int64], px: FloatArray, py: FloatArray, seg: npt.NDArray[np.int64],
                 nb: npt.NDArray[np.int64], segments: FloatArray, clearance: FloatArray,
                 on_land: npt.NDArray[np.bool_], alpha_land: float, half_alpha_col: float, d_safe: float,
                 hy: npt.NDArray[np.uint64]) -> tuple[FloatArray, FloatArray]:
    """barrier.SafetyFilter.rows(p, clearance, on_land, idx=idx), element for element: the same operations in
    the same order (its 2-term einsums are plain a0 b0 + a1 b1; np.hypot is numpy's own loop `hy`, over all
    the rows at once), without ~30 small numpy calls. (M, K, 2) and (M, K); unused rows A = 0, b = +inf."""
    m = idx.shape[0]
    kl = seg.shape[1]
    k = kl + nb.shape[1]
    A = np.zeros((m, k, 2))
    b = np.full((m, k), np.inf)
    dx = np.zeros(m * k)
    dy = np.zeros(m * k)
    dist = np.zeros(m * k)
    for r in range(m):
        i = idx[r]
        for kk in range(kl):
            sg = seg[i, kk]
            if sg < 0:
                continue
            dx[r * k + kk], dy[r * k + kk] = _segment_offset(px[i], py[i], segments, sg)
        for kk in range(nb.shape[1]):
            j = nb[i, kk]
            if j >= 0:
                dx[r * k + kl + kk] = px[i] - px[j]
                dy[r * k + kl + kk] = py[i] - py[j]
    if m * k > 0:
        if hy[0] != 0:
            _binary_loop(hy, dx, dy, dist, np.empty(7, dtype=np.int64))
        else:
            for q in range(m * k):
                dist[q] = math.hypot(dx[q], dy[q])
    for r in range(m):
        i = idx[r]
        sign = -1.0 if on_land[i] else 1.0
        for kk in range(k):
            used = seg[i, kk] >= 0 if kk < kl else nb[i, kk - kl] >= 0
            if not used:
                continue
            q = r * k + kk
            mm = _nmax(dist[q], 1e-12)
            if kk < kl:
                A[r, kk, 0] = -(sign * dx[q] / mm)
                A[r, kk, 1] = -(sign * dy[q] / mm)
                b[r, kk] = alpha_land * (sign * dist[q] - clearance[i])
            else:
                A[r, kk, 0] = -(dx[q] / mm)
                A[r, kk, 1] = -(dy[q] / mm)
                b[r, kk] = half_alpha_col * (dist[q] - d_safe)
    return A, b


def safety_rows(sim: Simulation, idx: npt.NDArray[np.intp]) -> tuple[FloatArray, FloatArray]:
    """`sim.safety.rows(p, sim._keep_clear, sim._on_land, idx=idx)` at the current positions, compiled."""
    saf = sim.safety
    segs = saf.segments if saf.segments.shape[0] else _NO_SEGMENTS
    z = sim._z
    return _safety_rows(np.ascontiguousarray(idx, dtype=np.int64), z[X], z[Y], saf._seg, saf._nb,
                        np.ascontiguousarray(segs, dtype=float), np.ascontiguousarray(sim._keep_clear, dtype=float),
                        np.ascontiguousarray(sim._on_land), saf.alpha_land, 0.5 * saf.alpha_col, saf.d_safe,
                        _HYPOT_LOOP)


@_njit
def _layout() -> tuple[int, ...]:
    """The state layout (rsv_engine.sim.state) as this compiled module froze it: numba's cache keys on this
    file's source only, so a test compares it with `_layout.py_func()` (the layout now)."""
    return (X, Y, PSI_B, SURGE, SWAY, YAW_RATE, ENERGY, UC_HAT, RC_HAT, UC_DOT, RC_DOT, U_HAT, R_HAT, GU_HAT,
            GR_HAT, N_STATES, N_EXPONENTS, _ESO_END, _TRACK_END, T_G_HAT, T_CMD_DOT, N_TERMS, L_TAU_U, L_TAU_R,
            L_RATES, N_LAWS, F_H_EN, F_H, F_TAU_U, F_TAU_R, F_UC, F_RC, F_TARGET_X, F_TARGET_Y, O_H_EN, O_H, O_UC,
            O_RC, O_TAU_U, O_TAU_R, H_E_DOT, H_H_EN, H_H, H_B_CAP, H_BETA, H_PSI, H_SPEED, P_DT, P_KQ, P_DQ,
            P_RATE_MAX, P_MAX_SPEED, P_HOLD, P_KR, P_DR, P_RMAX, P_ALPHA, P_TRIG, P_FULL, P_EMIN, P_EMAX, P_RES,
            P_SLOPE, P_KDIS, P_KCHG, P_TAU_PC, P_TAU_D, P_FAC_PC, P_FAC_D, P_COV_TOL, P_ESO_SETTLE, P_HAS_LIMIT,
            P_COV_TOL_LOST, P_M_U, P_M_R, P_ALPHA_LAND, P_ALPHA_COL, P_D_SAFE, S_MIN_E, S_MAX_E, S_MIN_H,
            S_MIN_H_EN, S_ESO_SQ_U, S_ESO_SQ_R, S_ESO_MAX_U, S_ESO_MAX_R, S_ESO_COUNT, _COVER, _RETURN, _CHARGE,
            _LEAVE)


def available() -> bool:
    """numba is importable (it is a dependency; without it every run uses the numpy path)."""
    return numba is not None


def _warm_control() -> None:
    """The group "control": the kernel (and the keep-in / keep-apart rows, the nearest distances) on a tiny
    simulation."""
    from rsv_engine.mission.presets import random_fleet
    from rsv_engine.sim.simulation import Simulation

    sc = random_fleet(2, seed=0, size_m=50.0)
    sim = Simulation(sc.model_copy(update={"duration_s": 0.05, "engine": "numpy"}))
    stepper = CompiledStep(sim)
    stepper.call(sim, k_max=1, pre=sim._discrete_phase())
    nearest_distances(np.zeros(2), np.ones(2))
    safety_rows(sim, np.zeros(0, dtype=np.intp))


GROUP = _jit.group("control", _warm_control, "the control step (guidance, barriers, observers, plant)",
                   kernels=lambda: [advance] if numba is not None else [])


# The groups a compiled run needs: the kernel, and the run log's JSON writers (jsonfmt, jsonscene) once their
# module is imported (the recorder imports it), which then load with the kernel.
_RUN_GROUPS = ("control", "log")


def _run_groups() -> list[_jit.KernelGroup]:
    return [g for name in _RUN_GROUPS if (g := _jit.groups().get(name)) is not None]


def is_ready() -> bool:
    """The kernel (and the run log's JSON writers, where imported) are compiled or loaded from the cache in
    this process: calling them costs no compilation."""
    return numba is not None and GROUP.ready() and all(g.ready() for g in _run_groups())


def warm_up() -> float:
    """Compile the kernel and the log's writers (or load them from the on-disk cache); returns seconds."""
    import time

    if numba is None:  # pragma: no cover
        return 0.0
    t0 = time.perf_counter()
    for g in _run_groups():
        g.warm()
    return time.perf_counter() - t0


def start_background_warm_up() -> threading.Thread | None:
    """`warm_up()` in a daemon thread (a server start); runs before it is ready use the numpy path."""
    if numba is None or is_ready():
        return None
    return _jit.start_background(*(g.name for g in _run_groups()))


def warming_in_background() -> bool:
    """A `start_background_warm_up` thread is still compiling."""
    return any(_jit.warming(name) for name in _RUN_GROUPS)


def cache_dir() -> str:
    """Where numba keeps the compiled kernel: under NUMBA_CACHE_DIR if set, else `__pycache__` beside this
    module (or numba's per-user cache if that is not writable)."""
    return _jit.cache_dir(advance if numba is not None else None)


def cached() -> bool:
    """The on-disk cache holds an index for the kernel (so `warm_up()` loads it in about a second)."""
    return all(g.cached() for g in _run_groups())


def ensure_ready() -> bool:
    """True if the kernel can be called without compiling now: loads it from the cache if it is there (about
    a second); if not, starts compiling it in the background (runs meanwhile use the numpy step)."""
    if numba is None:  # pragma: no cover
        return False
    if is_ready():
        return True
    if warming_in_background():
        return False
    if cached():
        warm_up()
        return True
    start_background_warm_up()
    return False


class CompiledStep:
    """The kernel's packed parameters for one Simulation; rebuilt after every live edit (`Simulation._configure`)."""

    def __init__(self, sim: Simulation) -> None:
        sc = sim.scenario
        g, bg, b = sc.gains.guidance, sc.gains.barrier, sc.battery
        vp = sim.vessel
        k = sim._k
        dt = sim.dt_s
        prm = np.zeros(N_PRM)
        prm[P_DT] = dt
        prm[P_KQ] = g.k_q_m_per_s
        prm[P_DQ] = g.delta_q_m
        prm[P_RATE_MAX] = g.centroid_rate_max_m_per_s
        prm[P_MAX_SPEED] = g.max_speed_m_per_s
        prm[P_HOLD] = g.heading_hold_speed_m_per_s
        prm[P_KR] = g.k_r_rad_per_s
        prm[P_DR] = g.delta_r_rad
        prm[P_RMAX] = g.r_max_rad_per_s
        prm[P_ALPHA] = bg.alpha_per_s
        prm[P_TRIG] = bg.trigger_mv
        prm[P_FULL] = sim._full_mv
        prm[P_EMIN] = b.e_min_mv
        prm[P_EMAX] = b.e_max_mv
        prm[P_RES] = b.reserve_mv
        prm[P_SLOPE] = b.discharge_mv_per_s / b.return_speed_m_per_s
        prm[P_KDIS] = b.discharge_mv_per_s
        prm[P_KCHG] = b.charge_mv_per_s
        # The filters' time constants as the numpy path reads them (DirtyDerivative.tau_s) and their exact
        # discretisation factors computed here with numpy, so both paths multiply by the same double.
        prm[P_TAU_PC] = sim._pc_filter.tau_s
        prm[P_TAU_D] = sim._psic_filter.tau_s
        prm[P_FAC_PC] = 1.0 - np.exp(-dt / sim._pc_filter.tau_s)
        prm[P_FAC_D] = 1.0 - np.exp(-dt / sim._psic_filter.tau_s)
        from rsv_engine.sim.simulation import COVERAGE_LOST_MARGIN, ESO_SETTLE_S, MONITOR_EVERY_STEPS

        prm[P_COV_TOL] = sc.coverage_tolerance_m
        prm[P_COV_TOL_LOST] = sc.coverage_tolerance_m * (1.0 + COVERAGE_LOST_MARGIN)

        prm[P_ESO_SETTLE] = ESO_SETTLE_S
        self.monitor_every = MONITOR_EVERY_STEPS
        prm[P_M_U], prm[P_M_R] = vp.m_u, vp.m_r
        saf = sim.safety  # rebuilt with the stepper by every edit (Simulation._configure)
        prm[P_ALPHA_LAND], prm[P_ALPHA_COL], prm[P_D_SAFE] = saf.alpha_land, saf.alpha_col, saf.d_safe
        limit = k["limit"]
        prm[P_HAS_LIMIT] = 0.0 if limit is None else 1.0
        laws = sim._laws  # (10, 22): its nonzero entries per row, in column order
        nz = [np.flatnonzero(row) for row in laws]
        width = max(1, max(len(c) for c in nz))
        law_col = np.zeros((N_LAWS, width), dtype=np.int64)
        law_val = np.zeros((N_LAWS, width))
        for r, cols in enumerate(nz):
            law_col[r, : len(cols)] = cols
            law_val[r, : len(cols)] = laws[r, cols]
        c = np.ascontiguousarray
        d = sim.disturbance
        self.params = Params(
            prm=prm, law_nnz=np.array([len(cols) for cols in nz], dtype=np.int64), law_col=law_col, law_val=law_val,
            exps=c(sim._exps[:, 0, 0]), inv_mass2=c(sim._inv_mass2[:, 0]), inv_mass3=c(sim._inv_mass3[:, 0]),
            limit=np.full(2, np.inf) if limit is None else c(limit[:, 0], dtype=float),
            vessel=np.concatenate([vp.coriolis[:, 0], vp.linear[:, 0], vp.quadratic[:, 0], vp.cubic[:, 0]]),
            d_const=c(d.constant[:, 0]), d_amp=c(d.amplitude[:, 0]), d_omega=c(d.omega[:, 0]), d_phase=c(d.phase),
            d_chan=c(np.argmax(d.select, axis=0).astype(np.int64)) if d.select.size else np.zeros(0, dtype=np.int64),
            # terms whose phase is one double for all boats (no per-vehicle phase): one sine per time
            d_uniform=c(np.all(d.phase == d.phase[:, :1], axis=1)) if d.phase.size else (
                np.zeros(d.phase.shape[0], dtype=bool)),
            pw=_POWER_LOOP, at=_ATAN2_LOOP,
        )
        n = sim.n
        self.handover = Handover(
            work=np.empty((6, N_STATES, n)), out=np.zeros((N_OUT, n)), q0=np.zeros((n, 2)), qs=np.zeros((n, 2)),
            qc=np.zeros((n, 2)), cand=np.zeros(n, dtype=bool), hold=np.zeros((N_HOLD, n)), hold_n=np.zeros((n, 2)),
            tw_end=np.zeros((3, n)), tw_t=np.full(1, np.nan),
        )
        # what Simulation reads of them
        ho = self.handover
        self.work, self.out, self.q0, self.qs, self.qc, self.cand = ho.work, ho.out, ho.q0, ho.qs, ho.qc, ho.cand
        self.hold, self.hold_n = ho.hold, ho.hold_n
        self.stats = np.zeros(N_STATS)
        self._no_pre = Pre(np.zeros(n), np.zeros(n), np.zeros(n), np.zeros((n, 2)))
        self._held_pre = Pre(ho.hold[H_E_DOT], ho.hold[H_H_EN], ho.hold[H_H], ho.hold_n)
        self.samples = Samples(steps=np.zeros(0, dtype=np.int64), buf=np.zeros((0, N_FLEET_ROWS, n)),
                               n=np.zeros(1, dtype=np.int64), rows=c(FLEET_Z_ROWS, dtype=np.int64))

    @property
    def smp_steps(self) -> npt.NDArray[np.int64]:
        return self.samples.steps

    @property
    def smp_buf(self) -> FloatArray:
        return self.samples.buf

    @property
    def smp_n(self) -> npt.NDArray[np.int64]:
        return self.samples.n

    def plan_samples(self, steps: list[int]) -> None:
        """The steps after which the kernel records the fleet's columns in this _advance (its calls share them)."""
        m = len(steps)
        buf = self.samples.buf
        if buf.shape[0] < m:
            buf = np.empty((max(m, 8), N_FLEET_ROWS, buf.shape[2]))
        self.samples = self.samples._replace(steps=np.array(steps, dtype=np.int64), buf=buf)
        self.samples.n[0] = 0

    def call(self, sim: Simulation, *, k_max: int, pre: Any = None, rows_on: bool = False,
             qstar_given: bool = False) -> tuple[int, int]:
        """Run the kernel on `sim`'s state (read and written in place); returns (steps done, code).

        `pre` is the first step's discrete part as Python ran it (`Simulation._Pre`), or None; `rows_on`: the
        SafetyFilter's planned rows apply; `qstar_given`: continue the step NEED_QP stopped in, with q* in `qs`
        (pre is then ignored: that step's discrete part is in `hold`).
        """
        c = np.ascontiguousarray
        pc, bf, pf = sim._pc_filter, sim._beta_filter, sim._psic_filter
        pc.xi, pc.rate, bf.xi, pf.xi = c(pc.xi), c(pc.rate), c(bf.xi), c(pf.xi)
        sim._psi_c = c(sim._psi_c)
        inv = sim._inv
        st = self.stats  # in S_* order
        eso_sq, eso_max = sim._eso_sq, sim._eso_max
        st[:] = (inv["min_energy_mv"], inv["max_energy_mv"], inv["min_h_mv"], inv["min_h_en_mv"], eso_sq[0],
                 eso_sq[1], eso_max[0], eso_max[1], sim._eso_count)
        saf = sim.safety
        segs = saf.segments if saf.segments.shape[0] else _NO_SEGMENTS
        if qstar_given:
            pre_in = self._held_pre
        elif pre is None:
            pre_in = self._no_pre
        else:
            pre_in = Pre(c(pre.e_dot, dtype=float), c(pre.h_en), c(pre.h), c(pre.n_grad, dtype=float))
        flags = Flags(pre_done=pre is not None or qstar_given, qstar_given=qstar_given, rows_on=rows_on,
                      covered=sim._covered, cvt_every=sim._cvt_every, monitor_every=self.monitor_every)
        state = State(z=sim._z, pc_xi=pc.xi, pc_rate=pc.rate, beta_xi=bf.xi, psic_xi=pf.xi, psi_c=sim._psi_c,
                      stats=st)
        plan = Plan(modes=sim.modes, active=sim.active, direct=c(sim._direct), may_charge=c(sim.docks.may_charge()),
                    alerted=sim._alerted, targets=c(sim._targets), goal=c(sim._goal), anchor=c(sim._eps_anchor),
                    offset=c(sim._eps_offset_m, dtype=float), station=sim._station, radius=sim._radius,
                    wait_mv=c(sim._wait_mv, dtype=float), row_mv=c(sim._row_mv, dtype=float),
                    target_now=c(sim._target_now, dtype=float))
        safety = Safety(seg=saf._seg, nb=saf._nb, segments=c(segs, dtype=float),
                        keep_clear=c(sim._keep_clear, dtype=float), on_land=c(sim._on_land))
        done, code = advance(sim.step_index, k_max, flags, self.params, state, plan, safety, pre_in, self.handover,
                             self.samples)
        e_lo, e_hi, h_lo, h_en_lo, sq_u, sq_r, mx_u, mx_r, count = st.tolist()
        inv["min_energy_mv"], inv["max_energy_mv"], inv["min_h_mv"], inv["min_h_en_mv"] = e_lo, e_hi, h_lo, h_en_lo
        eso_sq[0], eso_sq[1], eso_max[0], eso_max[1] = sq_u, sq_r, mx_u, mx_r
        sim._eso_count = int(count)
        return done, code


def main() -> None:
    """`python -m rsv_engine.sim.compiled`: compile the control step (`python -m rsv_engine.warmup`: all groups)."""
    if numba is None:  # pragma: no cover
        print("numba is not installed: runs use the numpy step")
        return
    print(f"compiled control step ready in {GROUP.warm():.1f} s (numba cache: {cache_dir()}); "
          "python -m rsv_engine.warmup compiles every kernel group")


if __name__ == "__main__":
    main()
