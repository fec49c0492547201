"""The /fleet messages of a run log as JSON bytes, written by one compiled kernel per batch.

`fleet_messages` gives, byte for byte, what the recorder's reference gives: every row r of the columns rounded
as `np.rint(v * 10**d_r) / 10**d_r` and each message encoded by msgspec as
`{"t_s":..,"id":[..],"mode":[..],"x":[..],...,"target":[[x,y],..]}` (non-finite values as null). The kernel
writes each number from the integer m = rint(v * 10**d) itself: the digits of |m| with the point d places from
the right, the fraction's trailing zeros dropped but one digit kept, "-" if m is negative (-0.0 included). That
text D (the exact decimal m / 10**d) is what msgspec writes for x = m / 10**d, its shortest round-trip text, in
the range the kernel accepts: 0 <= d <= 5 and |m| < L_d * 10**d / 2, where L_d = min(2**k, 1e15) with k the
largest for which 2**(k - 53) < 10**-d (d = 3: |x| <= 2**42, 4.4e12). Why:

- m is an exact integer (|m| < 2**52) and 10**d exact, so x, their correctly rounded quotient, is the double
  nearest D: D reads back as x. |x| <= L_d / 2 = 2**(k-1), so the set I of reals that read back as x is at
  most ulp = 2**(k - 53) < 10**-d wide.
- No other decimal D' in I has as few significant digits (n' <= n, D's n). Let D's last non-zero digit be at
  10**-j (j <= d) and its leading digit at 10**L. Multiples of 10**-j are >= 10**-j > |I| apart, so D' is not
  one: its last digit is finer than D's, so with no more digits its leading digit is lower, |D'| < 10**L <= |D|.
  If |D| > 10**L, |D| - 10**L is a positive multiple of 10**-j, so |D - D'| > 10**-j > |I|. If |D| = 10**L
  (n = 1), D' has one digit below 10**L: |D - D'| >= |D| / 10 > 2**-52 |x| >= |I|. So D' is not in I.
- msgspec writes these in fixed notation (exponents only below 1e-5 and from 1e16 on; the smallest non-zero
  |x| here is 10**-d >= 1e-5), with ".0" for integral values and "-0.0" for a negative zero.

A value outside that range (huge, or decimals outside 0..5, or a mode code out of range) sends its message to
the reference encoding, so the output is always the reference's. `t_s` is encoded by msgspec itself (one
number per message). Without numba every message takes the reference path.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Sequence
from typing import Any

import msgspec
import numpy as np
import numpy.typing as npt

from rsv_engine import _jit

__all__ = ["fleet_messages", "warm_up"]

FloatArray = npt.NDArray[np.float64]

# Longest number the kernel writes: sign, 16 digits of m (|m| < 2**52), a leading "0", the point and a "0".
_MAX_NUMBER = 20
_MAX_DECIMALS = 5
_MAX_ABS = 1e15


def _enc_hook(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise NotImplementedError(f"cannot encode {type(obj).__name__} as JSON")


_encode = msgspec.json.Encoder(enc_hook=_enc_hook).encode


def _limit(d: int) -> float:
    """L_d: the largest power of two 2**k with ulp < 10**-d for every |x| < 2**k (ulp(x) <= 2**(k - 53)), capped
    at 1e15."""
    k = 52
    while 2.0 ** (k - 53) >= 10.0**-d:
        k -= 1
    return min(2.0**k, _MAX_ABS)


def _reference(t_s: Sequence[Any], cols: FloatArray, modes: npt.NDArray[np.integer], ids: Sequence[str],
               mode_names: Sequence[str], scalars: Sequence[str], decimals: npt.NDArray[np.int64]) -> list[bytes]:
    """The recorder's encoding, message by message (the path without numba, and for what the kernel declines)."""
    scale = (10.0 ** np.asarray(decimals, dtype=np.float64))[:, None]
    rounded = np.rint(cols * scale) / scale
    ids = list(ids)
    out = []
    for t, rows, codes in zip(t_s, rounded.tolist(), np.asarray(modes).tolist(), strict=True):
        msg: dict[str, Any] = {"t_s": t, "id": ids, "mode": [mode_names[c] for c in codes]}
        msg.update(zip(scalars, rows[:-2], strict=True))
        msg["target"] = [list(p) for p in zip(rows[-2], rows[-1], strict=True)]
        out.append(_encode(msg))
    return out


def _packed(pieces: Sequence[bytes]) -> tuple[bytes, list[int]]:
    offsets = [0]
    for piece in pieces:
        offsets.append(offsets[-1] + len(piece))
    return b"".join(pieces), offsets


@functools.lru_cache(maxsize=16)
def _layout(ids: tuple[str, ...], mode_names: tuple[str, ...], scalars: tuple[str, ...],
            decimals: tuple[int, ...]) -> tuple[npt.NDArray[Any], ...] | None:
    """The constant parts of a fleet's messages as the kernel's (blob, ints, floats), or None where it cannot
    write them (then the reference does): keys that a dict would merge, decimals outside 0..5.

    blob: the byte pieces, then the mode names as JSON strings; ints: the pieces' offsets (n_rows + 3), each
    row's decimals (n_rows), the names' offsets; floats: each row's 10**d, then its bound on |m| (module doc)."""
    keys = ("t_s", "id", "mode", *scalars, "target")
    if len(set(keys)) != len(keys) or len(decimals) != len(scalars) + 2:
        return None
    if any(not 0 <= d <= _MAX_DECIMALS for d in decimals):
        return None
    # {"t_s": <t> ,"id":[..],"mode":[ <modes> ],"x":[ .. ] ... ],"g_r_hat":[ .. ],"target":[ <[x,y],..> ]}
    pieces = [b'{"t_s":', b',"id":' + _encode(list(ids)) + b',"mode":[']
    pieces += [b"]," + _encode(key) + b":[" for key in (*scalars, "target")]
    pieces.append(b"]}")
    text, piece_off = _packed(pieces)
    names, name_off = _packed([_encode(name) for name in mode_names])
    blob = np.frombuffer(text + names, dtype=np.uint8).copy()
    ints = np.array([*piece_off, *decimals, *(len(text) + o for o in name_off)], dtype=np.int64)
    scale = [10.0**d for d in decimals]
    # |m| < L_d * 10**d / 2 gives |x| = |fl(m / 10**d)| <= L_d / 2, where ulp(x) <= L_d * 2**-53 < 10**-d.
    bound = [0.5 * _limit(d) * s for d, s in zip(decimals, scale, strict=True)]
    return blob, ints, np.array(scale + bound)


def _groups() -> npt.NDArray[np.uint8]:
    """8 bytes per 3-digit group g: its digits without leading zeros, left-aligned ("7", "42", "100"; "0" for
    0), how many (1 to 3), then "%03d" and how many of those remain without trailing zeros (at least 1). The
    kernel writes all three digits and moves on by the count: no loop of data-dependent length."""
    table = np.zeros(8000, dtype=np.uint8)
    for g in range(1000):
        full, lead = b"%03d" % g, b"%d" % g
        row = lead.ljust(3, b"\0") + bytes([len(lead)]) + full + bytes([max(1, len(full.rstrip(b"0")))])
        table[8 * g : 8 * g + 8] = np.frombuffer(row, dtype=np.uint8)
    return table


_GROUPS = _groups()


def _lead(buf, pos, g):  # pragma: no cover - compiled
    """Group g without leading zeros at pos; the end."""
    i = 8 * g
    buf[pos] = _GROUPS[i]
    buf[pos + 1] = _GROUPS[i + 1]
    buf[pos + 2] = _GROUPS[i + 2]
    return pos + np.intp(_GROUPS[i + 3])


def _full(buf, pos, g, trim):  # pragma: no cover - compiled
    """Group g as "%03d" at pos, without its trailing zeros if trim; the end."""
    i = 8 * g
    buf[pos] = _GROUPS[i + 4]
    buf[pos + 1] = _GROUPS[i + 5]
    buf[pos + 2] = _GROUPS[i + 6]
    return pos + (np.intp(_GROUPS[i + 7]) if trim else 3)


def _number(buf, pos, v, s, bound, d):  # pragma: no cover - compiled
    """rint(v * s) / s as msgspec writes it (s = 10**d), at pos: the end, or -1 outside the exact range.
    Writes up to _MAX_NUMBER + 2 bytes from pos (the last ones are overwritten by what follows)."""
    m = np.rint(v * s)
    a = abs(m)
    if not a < bound:
        if np.isfinite(m):
            return -1
        buf[pos] = 110  # null
        buf[pos + 1] = 117
        buf[pos + 2] = 108
        buf[pos + 3] = 108
        return pos + 4
    buf[pos] = 45  # "-", kept for a negative m (-0.0 included)
    pos += np.intp(math.copysign(1.0, m) < 0.0)
    u = np.uint64(np.int64(a))  # via int64: a direct float -> uint64 conversion is a slow sequence
    # The integer part and the fraction scaled to 3 digits (d <= 3) or 6 (d = 4, 5); constant divisors.
    if d == 3:
        ip = u // np.uint64(1000)
        fp = u - ip * np.uint64(1000)
    elif d == 2:
        ip = u // np.uint64(100)
        fp = (u - ip * np.uint64(100)) * np.uint64(10)
    elif d == 1:
        ip = u // np.uint64(10)
        fp = (u - ip * np.uint64(10)) * np.uint64(100)
    elif d == 0:
        ip = u
        fp = np.uint64(0)
    elif d == 4:
        ip = u // np.uint64(10000)
        fp = (u - ip * np.uint64(10000)) * np.uint64(100)
    else:
        ip = u // np.uint64(100000)
        fp = (u - ip * np.uint64(100000)) * np.uint64(10)
    if ip < np.uint64(1000):
        pos = _lead(buf, pos, np.intp(ip))
    else:
        n_groups = 1
        t = ip
        while t >= np.uint64(1000):
            t //= np.uint64(1000)
            n_groups += 1
        pos = _lead(buf, pos, np.intp(t))
        end = pos + 3 * (n_groups - 1)
        j = end
        t = ip
        for _ in range(n_groups - 1):
            q = t // np.uint64(1000)
            j -= 3
            _full(buf, j, np.intp(t - q * np.uint64(1000)), False)
            t = q
        pos = end
    buf[pos] = 46  # .
    pos += 1
    if d <= 3:  # one group; 0 gives "0"
        g = np.intp(fp)
        return _full(buf, pos, g, True)
    hi = np.intp(fp // np.uint64(1000))
    lo = np.intp(fp) - 1000 * hi
    if lo == 0:
        return _full(buf, pos, hi, True)
    pos = _full(buf, pos, hi, False)
    return _full(buf, pos, lo, True)


def _fleet_kernel(tbuf, cols, modes, blob, ints, floats):  # pragma: no cover - compiled
    """All K messages into one buffer: (buffer, K + 1 offsets); a message left empty is one the kernel declined
    (a value or a mode code outside its range)."""
    n_msg, n_rows, n = cols.shape
    piece = ints[: n_rows + 3]
    dec = ints[n_rows + 3 : 2 * n_rows + 3]
    name_off = ints[2 * n_rows + 3 :]
    n_names = len(name_off) - 1
    scale = floats[:n_rows]
    bound = floats[n_rows:]
    max_name = 0
    for c in range(n_names):
        max_name = max(max_name, name_off[c + 1] - name_off[c])
    per_msg = (piece[-1] - piece[0]) + n * (max_name + 1) + n * n_rows * (_MAX_NUMBER + 1) + 3 * n
    buf = np.empty(len(tbuf) + n_msg * per_msg + 8, dtype=np.uint8)  # + the last group's unused digits
    offsets = np.zeros(n_msg + 1, dtype=np.int64)
    pos = 0
    t0 = 1  # tbuf is msgspec's "[t0,t1,...]" with K - 1 commas: the pieces between them
    for k in range(n_msg):
        t1 = t0
        if k == n_msg - 1:
            t1 = len(tbuf) - 1
        else:
            while tbuf[t1] != 44:
                t1 += 1
        end = _message(buf, pos, k, tbuf, t0, t1, cols, modes, blob, piece, dec, name_off, scale, bound)
        if end >= 0:
            pos = end
        offsets[k + 1] = pos
        t0 = t1 + 1
    return buf, offsets


def _message(buf, pos, k, tbuf, t0, t1, cols, modes, blob, piece, dec, name_off, scale,
             bound):  # pragma: no cover - compiled
    """Message k from pos: the end, or -1 (declined)."""
    n_rows, n = cols.shape[1], cols.shape[2]
    n_names = len(name_off) - 1
    pos = _put(buf, pos, blob, piece[0], piece[1])
    pos = _put(buf, pos, tbuf, t0, t1)
    pos = _put(buf, pos, blob, piece[1], piece[2])
    for i in range(n):
        c = modes[k, i]
        if c < 0 or c >= n_names:
            return -1
        if i:
            buf[pos] = 44  # ,
            pos += 1
        pos = _put(buf, pos, blob, name_off[c], name_off[c + 1])
    for r in range(n_rows - 2):
        pos = _put(buf, pos, blob, piece[2 + r], piece[3 + r])
        s, b, d = scale[r], bound[r], dec[r]
        for i in range(n):
            if i:
                buf[pos] = 44  # ,
                pos += 1
            pos = _number(buf, pos, cols[k, r, i], s, b, d)
            if pos < 0:
                return -1
    pos = _put(buf, pos, blob, piece[n_rows], piece[n_rows + 1])
    for i in range(n):  # [x,y] pairs
        buf[pos] = 44  # , (overwritten by [ for the first)
        pos += np.intp(i > 0)
        buf[pos] = 91  # [
        pos += 1
        for r in range(n_rows - 2, n_rows):  # one call site of the inlined writer (compilation time)
            pos = _number(buf, pos, cols[k, r, i], scale[r], bound[r], dec[r])
            if pos < 0:
                return -1
            buf[pos] = 44 if r == n_rows - 2 else 93  # , ]
            pos += 1
    return _put(buf, pos, blob, piece[n_rows + 1], piece[n_rows + 2])


def _put(buf, pos, src, a, b):  # pragma: no cover - compiled
    for j in range(a, b):
        buf[pos] = src[j]
        pos += 1
    return pos


if _jit.available():
    _inline = _jit.njit(inline="always")
    _put, _lead, _full, _number = _jit.njit(_put), _inline(_lead), _inline(_full), _inline(_number)
    _message = _jit.njit(_message)
    _kernel: Any = _jit.njit(_fleet_kernel)
else:  # pragma: no cover
    _kernel = None


def _writable(a: npt.NDArray[Any]) -> npt.NDArray[Any]:
    return a if a.flags.writeable else a.copy()  # (np.require does the same, at 10x the cost on small arrays)


def fleet_messages(t_s: Sequence[float], cols: FloatArray, modes: npt.NDArray[np.integer], *, ids: Sequence[str],
                   mode_names: Sequence[str], scalars: Sequence[str], decimals: npt.NDArray[np.int64],
                   use_kernel: bool = True) -> list[bytes]:
    """(K,) times, cols (K, len(scalars) + 2, N) NOT yet rounded (the function rounds each row to its decimals;
    the last two rows are the target's x and y), modes (K, N) codes into mode_names -> K JSON messages.

    Byte for byte the reference encoding (msgspec of the rounded floats, non-finite as null); thread-safe and
    releases the GIL in the kernel. The first call in a process compiles or loads the kernel (`warm_up`);
    `use_kernel=False` takes the reference path (e.g. while the kernel is still being compiled elsewhere)."""
    # One signature for the kernel (float64, int64, C order, writable as numba types them): no compilation
    # in a writer thread because a caller passed int8 modes or a read-only view.
    cols = _writable(np.ascontiguousarray(cols, dtype=np.float64))
    if cols.ndim != 3 or cols.shape[1] != len(scalars) + 2:
        raise ValueError(f"cols must be (K, {len(scalars) + 2}, N), got {cols.shape}")
    n_msg, _, n = cols.shape
    modes = _writable(np.ascontiguousarray(modes, dtype=np.int64))
    if modes.shape != (n_msg, n) or len(t_s) != n_msg:
        raise ValueError(f"modes {modes.shape} and t_s ({len(t_s)}) must match cols {cols.shape}")
    if n_msg == 0:
        return []
    times = t_s.tolist() if isinstance(t_s, np.ndarray) else list(t_s)
    layout = None
    if _kernel is not None and use_kernel:
        dec = tuple(decimals.tolist()) if isinstance(decimals, np.ndarray) else tuple(map(int, decimals))
        layout = _layout(tuple(ids), tuple(mode_names), tuple(scalars), dec)
    if layout is None:
        return _reference(times, cols, modes, ids, mode_names, scalars, decimals)
    text = _encode(times)
    if text.count(b",") != n_msg - 1:  # not one number per message (strings? lists?): no pieces to cut
        return _reference(times, cols, modes, ids, mode_names, scalars, decimals)
    tbuf = np.frombuffer(text, dtype=np.uint8)
    buf, offsets = _kernel(tbuf, cols, modes, *layout)
    bounds = offsets.tolist()
    data = buf[: bounds[-1]].tobytes()
    out = [data[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
    for k, message in enumerate(out):
        if not message:  # declined: outside the range the kernel writes exactly
            out[k] = _reference(times[k : k + 1], cols[k : k + 1], modes[k : k + 1], ids, mode_names, scalars,
                                decimals)[0]
    return out


def warm_up() -> float:
    """Compile the kernel (or load it from numba's on-disk cache) by encoding a tiny batch; returns seconds."""
    t0 = time.perf_counter()
    if _kernel is not None:
        fleet_messages([0.0], np.zeros((1, 3, 1)), np.zeros((1, 1), dtype=np.int64), ids=("a",), mode_names=("M",),
                       scalars=("x",), decimals=np.array([3, 3, 3]))
    return time.perf_counter() - t0
