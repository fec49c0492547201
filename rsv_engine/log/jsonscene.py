"""The scene's `vehicle/<id>` entities, its `voronoi` entity and the /coverage message as JSON bytes, written
by compiled kernels: the fast encoders of those messages, each with one plain reference it is tested equal to.

Same bytes as the references (the dicts of `foxglove.SceneBuilder.vehicle_entities` and
`foxglove.voronoi_entity` encoded, and `McapRecorder._coverage_bytes`), with the numbers written by
`jsonfmt`'s exact decimal writer: every number there is a value already rounded to a known number of
decimals, whose shortest text is its decimal digits (`jsonfmt`'s module docstring says why and in which
range). A value outside that range, or a non-finite one, makes the kernel decline (an empty result) and the
caller takes the reference: the output is always the reference's.

Text slots ("%.1f", "%.0f" in the vehicle's metadata and label) are written from rint(v * 10**d), which is
"%.*f"'s correctly rounded decimal except where v * 10**d lands within an ulp of a half (display text only;
the tests pin the values that matter byte for byte).
"""

from __future__ import annotations

import functools
import re
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import numpy.typing as npt

from rsv_engine import _jit
from rsv_engine.log import jsonfmt

if TYPE_CHECKING:
    from rsv_engine.log.foxglove import SceneBuilder

__all__ = ["VehicleProgram", "available", "coverage_json", "vehicles_json", "voronoi_json", "warm_up"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

# Slot kinds of a vehicle entity (the %-directives of foxglove.VEHICLE_TEMPLATE, in order).
K_STAMP, K_ID, K_MODE, K_NUM, K_COLOR, K_BATTERY, K_F0 = range(7)
_MAX_TEXT = 24  # bytes one number may take (jsonfmt._MAX_NUMBER and its slack)


def _number_limits(decimals: Sequence[int]) -> tuple[FloatArray, FloatArray]:
    scale = np.array([10.0**d for d in decimals])
    bound = np.array([0.5 * jsonfmt._limit(d) * s for d, s in zip(decimals, scale, strict=True)])
    return scale, bound


class VehicleProgram:
    """A SceneBuilder's vehicle template as the kernel's tables: the text between the slots, each slot's kind
    and argument (a column of `_vehicle_numbers` and its decimals, or which string table), the strings."""

    def __init__(self, builder: SceneBuilder, mode_names: Sequence[str]) -> None:
        from rsv_engine.log import foxglove

        template = foxglove.VEHICLE_TEMPLATE
        directives = re.findall(rb"%(?:b|r|\.1f|\.0f)", template)
        texts = re.split(rb"%(?:b|r|\.1f|\.0f)", template)
        slots = foxglove.vehicle_template_slots(builder)
        assert len(slots) == len(directives) == len(texts) - 1
        d = builder.decimals
        # decimals of _vehicle_numbers' columns: px py ax ay (d), qz qw (3), bar x y (d), bar z (half the bar
        # height, d + 1 rounded: d + 2), bar height (d + 1), label z (d + 1)
        col_dec = [d, d, d, d, 3, 3, d, d, d + 2, d + 1, d + 1]
        pieces: list[bytes] = [texts[0]]
        kind: list[int] = []
        arg: list[int] = []
        dec: list[int] = []
        for (what, value), text in zip(slots, texts[1:], strict=True):
            if what == "const":  # a constant of the builder: written into the text once
                pieces[-1] += value + text
                continue
            k, a, dd = {
                "stamp": (K_STAMP, 0, 0), "id": (K_ID, 0, 0), "mode": (K_MODE, 0, 0), "color": (K_COLOR, 0, 0),
                "battery": (K_BATTERY, 0, 0),
            }.get(what, (K_NUM, 0, 0))
            if what == "num":
                a, dd = value, col_dec[value]
            elif what == "energy1":  # "%.1f" of E / h_en: exactly one decimal, as _number writes d = 1
                k, a, dd = K_NUM, 11, 1
            elif what == "h_en1":
                k, a, dd = K_NUM, 12, 1
            elif what == "energy0":
                k, a, dd = K_F0, 11, 0
            kind.append(k)
            arg.append(a)
            dec.append(dd)
            pieces.append(text)
        strings = [*(m.encode() for m in mode_names), *(foxglove.mode_color_json(m) for m in mode_names),
                   *foxglove.BATTERY_JSON]
        self.n_modes = len(mode_names)
        blob = b"".join(pieces) + b"".join(strings)
        off = [0]
        for p in (*pieces, *strings):
            off.append(off[-1] + len(p))
        self.blob = np.frombuffer(blob, dtype=np.uint8).copy()
        self.piece_off = np.array(off[: len(pieces) + 1], dtype=np.int64)
        self.str_off = np.array(off[len(pieces):], dtype=np.int64)
        self.kind = np.array(kind, dtype=np.int64)
        self.arg = np.array(arg, dtype=np.int64)
        self.dec = np.array(dec, dtype=np.int64)
        self.scale, self.bound = _number_limits(dec)
        self.width = len(blob) + len(kind) * _MAX_TEXT  # bytes one entity may take, ids aside


def _vehicles_kernel(blob, piece_off, str_off, kind, arg, dec, scale, bound, n_modes, stamps, stamp_off, ids, id_off,
                     modes, levels, values, width):  # pragma: no cover - compiled
    """K messages' entities (each comma-separated) into one buffer: (buffer, offsets (K + 1)); a message left
    empty is one the kernel declined. modes, levels (K, N); values (K, N, 13); stamps the K stamps' texts."""
    n_msg, n = modes.shape
    longest = 0
    for k in range(n_msg):
        longest = max(longest, stamp_off[k + 1] - stamp_off[k])
    per = n * (width + 2 * longest + 2) + 2 * (id_off[-1] - id_off[0]) + 64
    buf = np.empty(n_msg * per, dtype=np.uint8)
    offsets = np.zeros(n_msg + 1, dtype=np.int64)
    pos = 0
    for k in range(n_msg):
        end = _vehicles_one(buf, pos, blob, piece_off, str_off, kind, arg, dec, scale, bound, n_modes, stamps,
                            stamp_off[k], stamp_off[k + 1], ids, id_off, modes[k], levels[k], values[k])
        if end >= 0:
            pos = end
        offsets[k + 1] = pos
    return buf, offsets


def _vehicles_one(buf, pos, blob, piece_off, str_off, kind, arg, dec, scale, bound, n_modes, stamps, s0, s1, ids,
                  id_off, modes, levels, values):  # pragma: no cover - compiled
    """One message's entities from pos: the end, or -1 (declined)."""
    n = modes.shape[0]
    n_slots = kind.shape[0]
    for i in range(n):
        if i:
            buf[pos] = 44  # ,
            pos += 1
        m = modes[i]
        if m < 0 or m >= n_modes:
            return -1
        pos = jsonfmt._put(buf, pos, blob, piece_off[0], piece_off[1])
        for s in range(n_slots):
            k = kind[s]
            if k == K_STAMP:
                pos = jsonfmt._put(buf, pos, stamps, s0, s1)
            elif k == K_ID:
                pos = jsonfmt._put(buf, pos, ids, id_off[i], id_off[i + 1])
            elif k == K_MODE:
                pos = jsonfmt._put(buf, pos, blob, str_off[m], str_off[m + 1])
            elif k == K_COLOR:
                pos = jsonfmt._put(buf, pos, blob, str_off[n_modes + m], str_off[n_modes + m + 1])
            elif k == K_BATTERY:
                b = 2 * n_modes + levels[i]
                pos = jsonfmt._put(buf, pos, blob, str_off[b], str_off[b + 1])
            elif k == K_NUM:
                pos = jsonfmt._number(buf, pos, values[i, arg[s]], scale[s], bound[s], dec[s])
                if pos < 0:
                    return -1
            else:  # K_F0: "%.0f", an integer without a point ("-0" for a negative zero)
                pos = _integer(buf, pos, values[i, arg[s]])
                if pos < 0:
                    return -1
            pos = jsonfmt._put(buf, pos, blob, piece_off[s + 1], piece_off[s + 2])
    return pos


def _voronoi_kernel(pieces, piece_off, stamps, stamp_off, flat, ring_len, msg_rings, s, b, d):  # pragma: no cover
    """K `voronoi` entities (message k: stamps[stamp_off[k]:stamp_off[k + 1]], rings msg_rings[k] ..
    msg_rings[k + 1] - 1 of ring_len, their vertices in flat in order): (buffer, offsets (K + 1,)), offsets[0]
    = -1 declines. Each is pieces[0] stamp pieces[1] points pieces[2] indices pieces[3], the points those of the
    rings (each rounded to d decimals, a closed ring without its repeated last vertex, rings of under 2
    vertices left out) and the LINE_LIST indices around each ring."""
    n_msg = len(stamp_off) - 1
    offsets = np.empty(n_msg + 1, dtype=np.int64)
    buf = np.empty(n_msg * (piece_off[-1] + 64) + len(stamps) + flat.shape[0] * (2 * _MAX_TEXT + 24 + 2 * 18),
                   dtype=np.uint8)
    starts = np.empty(len(ring_len), dtype=np.int64)  # each kept ring's first point and count, for the indices
    counts = np.empty(len(ring_len), dtype=np.int64)
    pos = 0
    v = 0
    for k in range(n_msg):
        offsets[k] = pos
        pos = jsonfmt._put(buf, pos, pieces, piece_off[0], piece_off[1])
        pos = jsonfmt._put(buf, pos, stamps, stamp_off[k], stamp_off[k + 1])
        pos = jsonfmt._put(buf, pos, pieces, piece_off[1], piece_off[2])
        n_pts = 0
        for r in range(msg_rings[k], msg_rings[k + 1]):
            m = ring_len[r]
            cnt = m
            if m > 1 and (np.rint(flat[v, 0] * s) == np.rint(flat[v + m - 1, 0] * s)
                          and np.rint(flat[v, 1] * s) == np.rint(flat[v + m - 1, 1] * s)):
                cnt = m - 1  # closed ring: the LINE_LIST closes it through the indices
            starts[r] = n_pts
            counts[r] = cnt if cnt >= 2 else 0
            if cnt >= 2:
                for j in range(cnt):
                    if n_pts:
                        buf[pos] = 44
                        pos += 1
                    pos = _point(buf, pos, flat[v + j, 0], flat[v + j, 1], s, b, d)
                    if pos < 0:
                        offsets[0] = -1
                        return buf, offsets
                    n_pts += 1
            v += m
        pos = jsonfmt._put(buf, pos, pieces, piece_off[2], piece_off[3])
        first = True
        for r in range(msg_rings[k], msg_rings[k + 1]):
            k0 = starts[r]
            cnt = counts[r]
            for i in range(cnt):
                for idx in (k0 + i, k0 + (i + 1) % cnt):
                    if not first:
                        buf[pos] = 44
                        pos += 1
                    first = False
                    pos = _integer(buf, pos, float(idx))
        pos = jsonfmt._put(buf, pos, pieces, piece_off[3], piece_off[4])
    offsets[n_msg] = pos
    return buf, offsets


def _integer(buf, pos, v):  # pragma: no cover - compiled
    """rint(v) as "%.0f" writes it, at pos: the end, or -1 (non-finite or |v| >= 1e15)."""
    m = np.rint(v)
    a = abs(m)
    if not a < 1e15:
        return -1
    if np.signbit(m):
        buf[pos] = 45
        pos += 1
    u = np.int64(a)
    n_digits = 1
    t = u
    while t >= 10:
        t //= 10
        n_digits += 1
    for j in range(n_digits - 1, -1, -1):
        buf[pos + j] = 48 + u % 10
        u //= 10
    return pos + n_digits


def _coverage_kernel(heads, head_off, cells_text, cell_off, flat, ring_len, cell_rings, cent, targ, masses, costs,
                     draw_dec, draw_scale, draw_bound, c_scale, c_bound):  # pragma: no cover - compiled
    """K /coverage messages of N cells each: (buffer, offsets (K + 1,) of the messages in it); offsets[0] = -1
    declines (a number out of the writer's range).

    heads holds each message's {"t_s":..,"H":..,"cells":[ (head_off: K + 1 offsets); cells_text per cell the
    pieces {"id":<id>,"rings":[ , ],"centroid": and the tail, cell_off their offsets (4 per cell + 1); flat
    (V, 2) the vertices of every ring in message then cell order, ring_len (R,) per ring, cell_rings (K * N,)
    rings per cell; cent, targ (K, N, 2); masses / costs msgspec's "[m0,m1,..]" texts of all K * N values in
    order (their numbers are copied)."""
    n_msg, n = cent.shape[0], cent.shape[1]
    offsets = np.empty(n_msg + 1, dtype=np.int64)
    buf = np.empty(len(heads) + n_msg * (len(cells_text) + n * (8 * _MAX_TEXT + 64) + 2)
                   + flat.shape[0] * (2 * _MAX_TEXT + 3) + len(masses) + len(costs) + len(ring_len) * 4 + 16,
                   dtype=np.uint8)
    pos = 0
    v = 0
    r = 0
    m0 = 1
    c0 = 1
    for i in range(n_msg):
        offsets[i] = pos
        pos = jsonfmt._put(buf, pos, heads, head_off[i], head_off[i + 1])
        for k in range(n):
            if k:
                buf[pos] = 44
                pos += 1
            pos = jsonfmt._put(buf, pos, cells_text, cell_off[4 * k], cell_off[4 * k + 1])  # {"id":..,"rings":[
            for rr in range(cell_rings[i * n + k]):
                if rr:
                    buf[pos] = 44
                    pos += 1
                buf[pos] = 91  # [
                pos += 1
                for j in range(ring_len[r]):
                    if j:
                        buf[pos] = 44
                        pos += 1
                    pos = _pair(buf, pos, flat[v, 0], flat[v, 1], draw_scale, draw_bound, draw_dec)
                    if pos < 0:
                        offsets[0] = -1
                        return buf, offsets
                    v += 1
                buf[pos] = 93
                pos += 1
                r += 1
            pos = jsonfmt._put(buf, pos, cells_text, cell_off[4 * k + 1], cell_off[4 * k + 2])  # ],"centroid":
            pos = _pair(buf, pos, cent[i, k, 0], cent[i, k, 1], c_scale, c_bound, 3)
            if pos < 0:
                offsets[0] = -1
                return buf, offsets
            # ,"mass":<m>,"cost":<c>
            pos = jsonfmt._put(buf, pos, cells_text, cell_off[4 * k + 2], cell_off[4 * k + 3])
            pos, m0 = _list_item(buf, pos, masses, m0)
            pos = jsonfmt._put(buf, pos, cells_text, cell_off[4 * k + 3], cell_off[4 * k + 4])
            pos, c0 = _list_item(buf, pos, costs, c0)
            # the target where it is not the centroid (both as logged: rounded to 3 decimals)
            same = (np.rint(targ[i, k, 0] * c_scale) == np.rint(cent[i, k, 0] * c_scale)
                    and np.rint(targ[i, k, 1] * c_scale) == np.rint(cent[i, k, 1] * c_scale))
            if not same:
                for ch in b',"target":':
                    buf[pos] = ch
                    pos += 1
                pos = _pair(buf, pos, targ[i, k, 0], targ[i, k, 1], c_scale, c_bound, 3)
                if pos < 0:
                    offsets[0] = -1
                    return buf, offsets
            buf[pos] = 125  # }
            pos += 1
        buf[pos] = 93  # ]
        buf[pos + 1] = 125  # }
        pos += 2
    offsets[n_msg] = pos
    return buf, offsets


def _point(buf, pos, x, y, s, b, d):  # pragma: no cover - compiled
    """{"x":<x>,"y":<y>,"z":0.0} at pos (x, y to d decimals): the end, or -1."""
    for ch in b'{"x":':
        buf[pos] = ch
        pos += 1
    pos = jsonfmt._number(buf, pos, x, s, b, d)
    if pos < 0:
        return -1
    for ch in b',"y":':
        buf[pos] = ch
        pos += 1
    pos = jsonfmt._number(buf, pos, y, s, b, d)
    if pos < 0:
        return -1
    for ch in b',"z":0.0}':
        buf[pos] = ch
        pos += 1
    return pos


def _list_item(buf, pos, items, a):  # pragma: no cover - compiled
    """The item of the JSON list text `items` that starts at a (up to its "," or "]") copied to pos: (the
    end, where the next item starts)."""
    b = a
    while items[b] != 44 and items[b] != 93:
        b += 1
    return jsonfmt._put(buf, pos, items, a, b), b + 1


def _pair(buf, pos, x, y, s, b, d):  # pragma: no cover - compiled
    """[<x>,<y>] at pos (to d decimals): the end, or -1."""
    buf[pos] = 91
    pos = jsonfmt._number(buf, pos + 1, x, s, b, d)
    if pos < 0:
        return -1
    buf[pos] = 44
    pos = jsonfmt._number(buf, pos + 1, y, s, b, d)
    if pos < 0:
        return -1
    buf[pos] = 93
    return pos + 1


if _jit.available():
    _integer = _jit.njit(inline="always")(_integer)
    _pair = _jit.njit(_pair)
    _list_item = _jit.njit(_list_item)
    _point = _jit.njit(_point)
    _vehicles_one = _jit.njit(_vehicles_one)
    _vehicles: Any = _jit.njit(_vehicles_kernel)
    _coverage: Any = _jit.njit(_coverage_kernel)
    _voronoi: Any = _jit.njit(_voronoi_kernel)
else:  # pragma: no cover
    _vehicles = _coverage = _voronoi = None


def available() -> bool:
    """The kernels (and jsonfmt's) can be called without compiling now (the group "log" is ready)."""
    return _vehicles is not None and GROUP.ready()


@functools.lru_cache(maxsize=64)
def _ids_blob(escaped: tuple[bytes, ...]) -> tuple[npt.NDArray[np.uint8], IntArray]:
    off = np.zeros(len(escaped) + 1, dtype=np.int64)
    np.cumsum([len(e) for e in escaped], out=off[1:])
    return np.frombuffer(b"".join(escaped) or b"\0", dtype=np.uint8).copy(), off


def _blob(texts: Sequence[bytes]) -> tuple[npt.NDArray[np.uint8], IntArray]:
    """The texts end to end, and their K + 1 offsets."""
    off = np.zeros(len(texts) + 1, dtype=np.int64)
    np.cumsum([len(t) for t in texts], out=off[1:])
    return np.frombuffer(b"".join(texts), dtype=np.uint8), off


def vehicles_json(program: VehicleProgram, stamps_json: Sequence[bytes], escaped_ids: Sequence[bytes],
                  modes: IntArray, levels: IntArray, values: FloatArray) -> list[bytes | None] | None:
    """K scene messages' vehicle entities (comma-separated); None for a message the kernel declines (the
    caller's template then), or None for all without numba.

    modes, levels (K, N): mode codes into the program's mode names, battery colour levels; values (K, N, 13):
    `_vehicle_numbers`' 11 columns, then E and h_en; stamps_json (K,) the messages' stamps as JSON."""
    if _vehicles is None:
        return None
    ids, id_off = _ids_blob(tuple(escaped_ids))
    stamps, stamp_off = _blob(stamps_json)
    buf, offsets = _vehicles(program.blob, program.piece_off, program.str_off, program.kind, program.arg,
                             program.dec, program.scale, program.bound, program.n_modes, stamps, stamp_off, ids,
                             id_off, np.ascontiguousarray(modes, dtype=np.int64),
                             np.ascontiguousarray(levels, dtype=np.int64),
                             np.ascontiguousarray(values, dtype=np.float64), program.width)
    bounds = offsets.tolist()
    data = buf[: bounds[-1]].tobytes()
    return [data[a:b] if b > a else None for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


@functools.lru_cache(maxsize=8)
def _voronoi_pieces(template: tuple[bytes, bytes]) -> tuple[npt.NDArray[np.uint8], IntArray]:
    head, tail = template
    a, rest = tail.split(b'"points":[]', 1)
    b, c = rest.split(b'"indices":[]', 1)
    pieces = (head, a + b'"points":[', b"]" + b + b'"indices":[', b"]" + c)
    off = np.zeros(5, dtype=np.int64)
    np.cumsum([len(p) for p in pieces], out=off[1:])
    return np.frombuffer(b"".join(pieces), dtype=np.uint8).copy(), off


def voronoi_json(template: tuple[bytes, bytes], stamps_json: Sequence[bytes], flat: FloatArray, lengths: IntArray,
                 ring_counts: Sequence[int] | IntArray, decimals: int) -> list[bytes] | None:
    """SceneBuilder.voronoi_json's entity of K messages (their stamps as JSON; their raw rings end to end,
    vertices flat (M, 2) and lengths (R,), in message order, ring_counts (K,) per message; the vertices
    rounded here); None if declined."""
    if _voronoi is None:
        return None
    pieces, off = _voronoi_pieces(template)
    msg_rings = np.zeros(len(ring_counts) + 1, dtype=np.int64)
    np.cumsum(ring_counts, out=msg_rings[1:])
    stamps, stamp_off = _blob(stamps_json)
    s, b = _draw_limits(decimals)
    buf, offsets = _voronoi(pieces, off, stamps, stamp_off, np.ascontiguousarray(flat, dtype=np.float64),
                            np.ascontiguousarray(lengths, dtype=np.int64), msg_rings, s, b, decimals)
    return _split(buf, offsets)


@functools.lru_cache(maxsize=64)
def _cell_texts(escaped_ids: tuple[bytes, ...]) -> tuple[npt.NDArray[np.uint8], IntArray]:
    pieces = []
    for e in escaped_ids:
        pieces += [b'{"id":"' + e + b'","rings":[', b'],"centroid":', b',"mass":', b',"cost":']
    off = np.zeros(len(pieces) + 1, dtype=np.int64)
    np.cumsum([len(p) for p in pieces], out=off[1:])
    return np.frombuffer(b"".join(pieces) or b"\0", dtype=np.uint8).copy(), off


@functools.lru_cache(maxsize=8)
def _draw_limits(decimals: int) -> tuple[float, float]:
    s, b = _number_limits([decimals])
    return float(s[0]), float(b[0])


_C_SCALE, _C_BOUND = (float(a[0]) for a in _number_limits([3]))


def coverage_json(heads: Sequence[bytes], escaped_ids: Sequence[bytes], flat: FloatArray, lengths: IntArray,
                  ring_counts: IntArray, decimals: int, centroids: FloatArray, targets: FloatArray, masses_json: bytes,
                  costs_json: bytes) -> list[bytes] | None:
    """K /coverage messages of the same N cells, from each one's head `{"t_s":..,"H":..,"cells":[`, each
    cell's escaped id, the rings end to end in message then cell order (vertices flat (M, 2), lengths (R,);
    ring_counts (K * N,) per cell), the centroids and targets (K, N, 2) (3 decimals), masses / costs as JSON
    lists of the K * N already rounded numbers in order; None where the kernel declines."""
    if _coverage is None:
        return None
    texts, off = _cell_texts(tuple(escaped_ids))
    head_blob, head_off = _blob(heads)
    s, b = _draw_limits(decimals)
    buf, offsets = _coverage(head_blob, head_off, texts, off, np.ascontiguousarray(flat, dtype=np.float64),
                             np.ascontiguousarray(lengths, dtype=np.int64),
                             np.ascontiguousarray(ring_counts, dtype=np.int64),
                             np.ascontiguousarray(centroids, dtype=np.float64),
                             np.ascontiguousarray(targets, dtype=np.float64),
                             np.frombuffer(masses_json, dtype=np.uint8), np.frombuffer(costs_json, dtype=np.uint8),
                             decimals, s, b, _C_SCALE, _C_BOUND)
    return _split(buf, offsets)


def _split(buf: npt.NDArray[np.uint8], offsets: IntArray) -> list[bytes] | None:
    """A batch kernel's messages (offsets (K + 1,) into buf; offsets[0] = -1: declined)."""
    bounds = offsets.tolist()
    if bounds[0] < 0:
        return None
    data = buf[: bounds[-1]].tobytes()
    return [data[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


def warm_up() -> None:
    """Compile the kernels (jsonfmt's too) or load them from numba's cache: the group "log"."""
    GROUP.warm()


def _warm_writers() -> None:
    """jsonfmt's kernel, then these on a tiny scene and coverage message."""
    jsonfmt.warm_up()
    if _coverage is None:  # pragma: no cover
        return
    from rsv_engine.log import foxglove

    ring, lengths = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]), np.array([3])
    coverage_json([b'{"cells":['], [b"a"], ring, lengths, np.array([1]), 2, np.zeros((1, 1, 2)), np.zeros((1, 1, 2)),
                  b"[1.0]", b"[1.0]")
    builder = foxglove.SceneBuilder([(0.0, 0.0), (10.0, 0.0), (10.0, 10.0)], e_min_mv=0.0, e_max_mv=1.0,
                                    trigger_mv=0.1)
    template = cast(tuple[bytes, bytes], tuple(builder._voronoi_parts(jsonfmt._encode)))  # split at its one stamp
    voronoi_json(template, [b"{}"], ring, lengths, [1], builder.decimals)
    program = VehicleProgram(builder, ("A",))
    vehicles_json(program, [b"{}"], [b"a"], np.zeros((1, 1), dtype=np.int64), np.zeros((1, 1), dtype=np.int64),
                  np.zeros((1, 1, 13)))


GROUP = _jit.group("log", _warm_writers, "the run log's JSON writers (fleet, scene, coverage)",
                   kernels=lambda: [k for k in (jsonfmt._kernel, _vehicles, _coverage, _voronoi) if k is not None])
