"""The compiled /fleet JSON writer (rsv_engine.log.jsonfmt) against an independent reference: msgspec of the rounded
Python floats, as the recorder encodes them."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest

from rsv_engine.control.modes import Mode
from rsv_engine.log import jsonfmt
from rsv_engine.log.logfile import FLEET_DECIMALS, FLEET_SCALARS

MODE_NAMES = tuple(m.name for m in Mode)
DECIMALS = np.array([FLEET_DECIMALS[name] for name in (*FLEET_SCALARS, "target", "target")], dtype=np.int64)


def reference(t_s: Any, cols: Any, modes: Any, ids: Any, mode_names: Any = MODE_NAMES, scalars: Any = FLEET_SCALARS,
              decimals: Any = DECIMALS) -> list[bytes]:
    """What the recorder writes: each row rounded as np.rint(v * s) / s, msgspec of the Python floats."""
    out = []
    for k, t in enumerate(t_s):
        rows = []
        for r, d in enumerate(decimals):
            s = 10.0 ** int(d)
            rows.append((np.rint(cols[k, r] * s) / s).tolist())
        msg: dict[str, Any] = {"t_s": t, "id": list(ids), "mode": [mode_names[c] for c in modes[k].tolist()]}
        for name, row in zip(scalars, rows[:-2], strict=True):
            msg[name] = row
        msg["target"] = [[x, y] for x, y in zip(rows[-2], rows[-1], strict=True)]
        out.append(msgspec.json.encode(msg))
    return out


def encode(t_s: Any, cols: Any, modes: Any, ids: Any, **kw: Any) -> list[bytes]:
    kw = {"mode_names": MODE_NAMES, "scalars": FLEET_SCALARS, "decimals": DECIMALS} | kw
    return jsonfmt.fleet_messages(t_s, cols, modes, ids=ids, **kw)


def declined(t_s: Any, cols: Any, modes: Any, ids: Any, scalars: Any = FLEET_SCALARS,
             decimals: Any = DECIMALS) -> list[int]:
    """The messages the kernel leaves to the reference (it writes the others itself)."""
    layout = jsonfmt._layout(tuple(ids), MODE_NAMES, tuple(scalars), tuple(np.asarray(decimals).tolist()))
    tbuf = np.frombuffer(msgspec.json.encode(list(t_s)), dtype=np.uint8)
    _, offsets = jsonfmt._kernel(tbuf, np.ascontiguousarray(cols, dtype=float), np.asarray(modes, dtype=np.int64),
                                 *layout)
    return np.flatnonzero(np.diff(offsets) == 0).tolist()


needs_numba = pytest.mark.skipif(jsonfmt._kernel is None, reason="numba is not installed")


def random_fleet(rng: np.random.Generator, k: int, n: int) -> tuple[list[float], np.ndarray, np.ndarray, list[str]]:
    """Values over magnitudes 1e-5 .. 1e6 of both signs, with exact zeros, -0.0, NaN/inf, rounding ties
    (j + 0.5) * 10**-d and the doubles next to them, and small negatives that round to -0.0."""
    shape = (k, len(DECIMALS), n)
    cols = rng.choice([-1.0, 1.0], size=shape) * 10.0 ** rng.uniform(-5.0, 6.0, size=shape)
    unit = np.broadcast_to(10.0 ** -DECIMALS.astype(float)[None, :, None], shape)
    tie = (rng.integers(-10**6, 10**6, size=shape) + 0.5) * unit
    cases = [
        (0.05, np.zeros(shape)), (0.05, np.full(shape, -0.0)), (0.02, np.full(shape, np.nan)),
        (0.01, np.full(shape, np.inf)), (0.01, np.full(shape, -np.inf)), (0.16, tie),
        (0.06, np.nextafter(tie, np.inf)), (0.06, np.nextafter(tie, -np.inf)),
        (0.04, -rng.uniform(0.0, 0.49, size=shape) * unit),
    ]
    pick, low = rng.random(shape), 0.0
    for share, values in cases:
        sel = (pick >= low) & (pick < low + share)
        cols[sel] = values[sel]
        low += share
    modes = rng.integers(0, len(MODE_NAMES), size=(k, n))
    t_s = (np.cumsum(rng.uniform(0.0, 0.3, size=k)) + rng.uniform(0.0, 1e4)).tolist()
    return t_s, cols, modes, [f"rsv{i}" for i in range(n)]


@pytest.mark.parametrize(("k", "n", "seed"), [(1, 1, 0), (2, 6, 1), (7, 3, 2), (3, 50, 3), (40, 6, 4), (2, 0, 5)])
def test_byte_identical_to_the_reference_on_random_fleets(k: int, n: int, seed: int) -> None:
    t_s, cols, modes, ids = random_fleet(np.random.default_rng(seed), k, n)
    assert encode(t_s, cols, modes, ids) == reference(t_s, cols, modes, ids)
    if jsonfmt._kernel is not None:
        assert declined(t_s, cols, modes, ids) == []  # all of it written by the kernel


def test_byte_identical_on_many_random_values_per_decimals_including_ties() -> None:
    # Every decimals 0..5 the kernel writes, over magnitudes up to its bound, ties and their neighbours.
    rng = np.random.default_rng(11)
    decimals = np.array([0, 1, 2, 3, 4, 5, 3, 3], dtype=np.int64)
    scalars = ("d0", "d1", "d2", "d3", "d4", "d5")
    n = 4000
    cols = np.empty((1, len(decimals), n))
    for r, d in enumerate(decimals.tolist()):
        top = 0.499 * jsonfmt._limit(d)  # the kernel's bound, where its argument is tightest
        v = rng.choice([-1.0, 1.0], size=n) * 10.0 ** rng.uniform(-d - 1.0, math.log10(top), size=n)
        v[-n // 4 :] = np.copysign(rng.uniform(0.25 * top, top, size=n // 4), v[-n // 4 :])
        tie = (np.floor(v * 10.0**d) + 0.5) / 10.0**d
        v[: n // 4] = tie[: n // 4]
        v[n // 4 : n // 3] = np.nextafter(tie[n // 4 : n // 3], np.inf)
        v[n // 3 : n // 2] = np.nextafter(tie[n // 3 : n // 2], -np.inf)
        v[n // 2 : n // 2 + 50] = rng.integers(-1000, 1000, size=50) / 10.0**d  # exact multiples
        cols[0, r] = v
    ids = [f"b{i}" for i in range(n)]
    modes = np.zeros((1, n), dtype=np.int64)
    kw = {"mode_names": MODE_NAMES, "scalars": scalars, "decimals": decimals}
    got = jsonfmt.fleet_messages([1.5], cols, modes, ids=ids, **kw)
    assert got == reference([1.5], cols, modes, ids, MODE_NAMES, scalars, decimals)
    if jsonfmt._kernel is not None:
        assert declined([1.5], cols, modes, ids, scalars, decimals) == []


def test_small_numbers_zero_and_negative_zero_as_msgspec_writes_them() -> None:
    values = [0.0001, 0.001, -0.001, 0.01, 28.0, -0.0, 0.0, -0.0004, 0.0004, 123456.5, 2.5, 3.5, -2.5, 1e-5]
    n = len(values)
    cols = np.zeros((1, 5, n))
    cols[0, 0] = values  # 4 decimals
    cols[0, 1] = values  # 3 decimals
    cols[0, 2] = values  # 0 decimals
    cols[0, 3] = values  # 5 decimals
    cols[0, 4] = values  # 1 decimal
    kw = {"mode_names": ("M",), "scalars": ("a", "b", "c"), "decimals": np.array([4, 3, 0, 5, 1])}
    ids = [str(i) for i in range(n)]
    modes = np.zeros((1, n), dtype=np.int64)
    (got,) = jsonfmt.fleet_messages([0.25], cols, modes, ids=ids, **kw)
    assert [got] == reference([0.25], cols, modes, ids, ("M",), ("a", "b", "c"), kw["decimals"])
    assert b'"a":[0.0001,0.001,-0.001,0.01,28.0,-0.0,0.0,-0.0004,0.0004,123456.5,2.5,3.5,-2.5,0.0]' in got
    assert b'"c":[0.0,0.0,-0.0,0.0,28.0,-0.0,0.0,-0.0,0.0,123456.0,2.0,4.0,-2.0,0.0]' in got
    assert got.endswith(b'[-2.5,-2.5],[0.00001,0.0]]}')  # 1e-5 at 5 decimals, fixed notation


def test_json_loads_of_the_output_equals_the_rounded_values() -> None:
    t_s, cols, modes, ids = random_fleet(np.random.default_rng(7), 5, 9)
    for k, message in enumerate(encode(t_s, cols, modes, ids)):
        obj = json.loads(message)
        assert obj["t_s"] == t_s[k]
        assert obj["id"] == ids
        assert obj["mode"] == [MODE_NAMES[c] for c in modes[k]]
        assert list(obj) == ["t_s", "id", "mode", *FLEET_SCALARS, "target"]
        for r, name in enumerate((*FLEET_SCALARS, "target_x", "target_y")):
            s = 10.0 ** DECIMALS[r]
            want = (np.rint(cols[k, r] * s) / s).tolist()
            got = obj[name] if r < len(FLEET_SCALARS) else [p[r - len(FLEET_SCALARS)] for p in obj["target"]]
            for g, w in zip(got, want, strict=True):
                if math.isfinite(w):
                    assert g == w and math.copysign(1.0, g) == math.copysign(1.0, w)
                else:
                    assert g is None


def test_the_fallback_without_the_kernel_gives_the_same_bytes(monkeypatch: pytest.MonkeyPatch) -> None:
    t_s, cols, modes, ids = random_fleet(np.random.default_rng(3), 6, 8)
    compiled = encode(t_s, cols, modes, ids)
    monkeypatch.setattr(jsonfmt, "_kernel", None)
    assert encode(t_s, cols, modes, ids) == compiled == reference(t_s, cols, modes, ids)


def test_without_numba_installed_the_module_still_gives_the_same_bytes(tmp_path: Path) -> None:
    t_s, cols, modes, ids = random_fleet(np.random.default_rng(13), 3, 4)
    code = (
        "import sys; sys.modules['numba'] = None\n"  # `import numba` raises ImportError
        "import numpy as np; from rsv_engine.log import jsonfmt; assert jsonfmt._kernel is None\n"
        "from rsv_engine.log.logfile import FLEET_DECIMALS, FLEET_SCALARS; from rsv_engine.control.modes import Mode\n"
        "d = np.array([FLEET_DECIMALS[s] for s in (*FLEET_SCALARS, 'target', 'target')])\n"
        "a = np.load(sys.argv[1]); out = jsonfmt.fleet_messages(a['t'].tolist(), a['cols'], a['modes'],"
        " ids=[f'rsv{i}' for i in range(a['cols'].shape[2])], mode_names=[m.name for m in Mode],"
        " scalars=FLEET_SCALARS, decimals=d)\n"
        "sys.stdout.buffer.write(b'\\n'.join(out))\n"
    )
    root = Path(__file__).resolve().parents[2]
    path = tmp_path / "fleet.npz"
    np.savez(path, t=np.array(t_s), cols=cols, modes=modes)
    env = {**os.environ, "PYTHONPATH": str(root)}
    proc = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, env=env, timeout=120,
                          cwd=root, check=True)
    assert proc.stdout.split(b"\n") == reference(t_s, cols, modes, ids)


def test_huge_values_fall_back_to_the_reference_exactly() -> None:
    rng = np.random.default_rng(5)
    t_s, cols, modes, ids = random_fleet(rng, 4, 6)
    # Message 1 and 3 hold values the kernel cannot write exactly (beyond 2**43 at 3 decimals, 1e15, 1e300);
    # the others stay compiled. The output is the reference's for all of them.
    cols[1, 0, 2] = 9.5e12 + 0.123
    cols[1, 9, 0] = 3.3e14  # E: 1 decimal
    cols[3, 5, 5] = -1.2345678e300
    cols[3, 22, 1] = 1e18  # target x
    got = encode(t_s, cols, modes, ids)
    assert got == reference(t_s, cols, modes, ids)
    assert b"-1.2345678e300" in got[3] and b"[1e18," in got[3]
    if jsonfmt._kernel is not None:
        assert declined(t_s, cols, modes, ids) == [1, 3]


def test_out_of_range_modes_and_unsupported_layouts_match_the_reference() -> None:
    t_s, cols, modes, ids = random_fleet(np.random.default_rng(9), 3, 4)
    modes[1, 2] = -1  # the reference indexes the names as Python does
    assert encode(t_s, cols, modes, ids) == reference(t_s, cols, modes, ids)
    modes[1, 2] = len(MODE_NAMES)
    with pytest.raises(IndexError):
        encode(t_s, cols, modes, ids)
    modes[1, 2] = 0
    # Decimals the kernel does not take (negative, > 5) go to the reference as a whole.
    decimals = DECIMALS.copy()
    decimals[0], decimals[1] = -1, 7
    got = encode(t_s, cols, modes, ids, decimals=decimals)
    assert got == reference(t_s, cols, modes, ids, decimals=decimals)


def test_times_and_ids_encoded_as_msgspec_does() -> None:
    _, cols, modes, _ = random_fleet(np.random.default_rng(4), 4, 3)
    ids = ['a"b', "ü\\", "x" * 40]
    t_s = [0, 1e-7, 123456789.123456789, np.float64(0.1)]
    got = encode(t_s, cols, modes, ids)
    assert got == reference([0, 1e-7, 123456789.123456789, 0.1], cols, modes, ids)
    assert got[0].startswith(b'{"t_s":0,"id":["a\\"b"') and got[1].startswith(b'{"t_s":1e-7,')
    assert encode([], cols[:0], modes[:0], ids) == []


def test_warm_up_compiles_and_then_costs_nothing() -> None:
    assert jsonfmt.warm_up() >= 0.0
    assert jsonfmt.warm_up() < 0.5


@needs_numba
def test_one_kernel_signature_whatever_the_input_dtypes_and_flags() -> None:
    # A new signature would compile (seconds) inside the caller's writer thread.
    jsonfmt.warm_up()
    t_s, cols, modes, ids = random_fleet(np.random.default_rng(8), 3, 5)
    want = reference(t_s, cols, modes, ids)
    ro = cols.copy()
    ro.flags.writeable = False
    for c, m in [(ro, modes.astype(np.int8)), (np.asfortranarray(cols), modes.astype(np.uint8)),
                 (cols[:, :, ::-1][:, :, ::-1], modes.astype(np.int32))]:
        assert encode(np.array(t_s), c, m, ids) == want
    assert len(jsonfmt._kernel.signatures) == 1


def test_times_that_are_not_numbers_still_give_the_reference() -> None:
    _, cols, modes, ids = random_fleet(np.random.default_rng(6), 3, 2)
    t_s: list[Any] = ["1,5", [1.0, 2.0], None]
    assert encode(t_s, cols, modes, ids) == reference(t_s, cols, modes, ids)


def point_inserted(m: int, d: int) -> str:
    digits = str(abs(m)).rjust(d + 1, "0")
    return f"{'-' if m < 0 else ''}{digits[: len(digits) - d]}.{digits[len(digits) - d :].rstrip('0') or '0'}"


def test_past_the_bound_where_inserting_the_point_would_be_wrong_the_reference_writes() -> None:
    # At 3 decimals above 2**43 (ulp >= 1e-3) msgspec's shortest text often differs from the digits of m with a
    # point: the kernel must decline those; just below its bound (2**42) it writes them and matches.
    rng = np.random.default_rng(12)
    n = 200
    cols = np.zeros((2, 3, n))
    cols[0, 0] = rng.uniform(2.0**43, 2.0**44, size=n)
    cols[1, 0] = rng.uniform(2.0**41, 0.999 * 2.0**42, size=n) * rng.choice([-1.0, 1.0], size=n)
    m = np.rint(cols[0, 0] * 1e3).tolist()
    wrong = [v for v in m if msgspec.json.encode(v / 1e3).decode() != point_inserted(int(v), 3)]
    assert len(wrong) > 10
    assert all(msgspec.json.encode(v / 1e3).decode() == point_inserted(int(v), 3)
               for v in np.rint(cols[1, 0] * 1e3).tolist())
    kw = {"mode_names": MODE_NAMES, "scalars": ("x",), "decimals": np.array([3, 3, 3])}
    ids = [f"v{i}" for i in range(n)]
    modes = np.zeros((2, n), dtype=np.int64)
    got = jsonfmt.fleet_messages([0.0, 0.2], cols, modes, ids=ids, **kw)
    assert got == reference([0.0, 0.2], cols, modes, ids, MODE_NAMES, ("x",), kw["decimals"])
    if jsonfmt._kernel is not None:
        assert declined([0.0, 0.2], cols, modes, ids, ("x",), kw["decimals"]) == [0]
