"""The one numba set-up (rsv_engine._jit): kernel groups, their readiness, the warm-up entry."""

from __future__ import annotations

import subprocess
import sys

import pytest

from rsv_engine import _jit

pytestmark = pytest.mark.skipif(not _jit.available(), reason="numba is not installed")


def test_each_compiled_module_registers_its_group_and_it_becomes_ready() -> None:
    from rsv_engine.coverage import cvt
    from rsv_engine.log import jsonscene
    from rsv_engine.sim import compiled
    from rsv_engine.world import navigation  # noqa: F401 - registers its group

    groups = _jit.groups()
    assert {"partition", "log", "control", "navigation"} <= set(groups)
    for name in ("partition", "log", "control", "navigation"):
        groups[name].warm()
        assert _jit.ready(name) and groups[name].ready()
        assert groups[name].warm() == 0.0, "warmed once per process"
        assert groups[name].cached(), "warm() left the kernels in numba's cache"
    assert cvt.tabulation_ready() and jsonscene.available() and compiled.is_ready()
    assert not _jit.ready("no such group")


def test_chunked_covers_every_item_once_whatever_the_threads() -> None:
    import numpy as np

    @_jit.njit
    def mark(lo, hi, out):  # noqa: ANN001, ANN202 - a numba kernel
        for i in range(lo, hi):
            out[i] += i + 1

    for n in (0, 1, 5, 1000):
        out = np.zeros(n, dtype=np.int64)
        _jit.chunked(mark, n, out, min_per_thread=1)
        assert np.array_equal(out, np.arange(1, n + 1))


@pytest.mark.slow
def test_warmup_entry_prints_each_group_as_it_starts_and_ends() -> None:
    out = subprocess.run([sys.executable, "-m", "rsv_engine.warmup", "--only", "log"], capture_output=True,
                         text=True, timeout=600, check=True).stdout
    assert "[1/1] log: compiling ..." in out
    assert "[1/1] log: ready in" in out and "kernels ready in" in out
    bad = subprocess.run([sys.executable, "-m", "rsv_engine.warmup", "--only", "nothing"], capture_output=True,
                         text=True, timeout=600)
    assert bad.returncode == 2 and "invalid choice" in bad.stderr


def test_chunked_works_in_a_forked_child() -> None:
    import multiprocessing

    import numpy as np

    @_jit.njit
    def mark(lo, hi, out):  # noqa: ANN001, ANN202 - a numba kernel
        for i in range(lo, hi):
            out[i] = 1

    _jit.chunked(mark, 1000, np.zeros(1000, dtype=np.int64), min_per_thread=1)  # the parent's pool exists

    def child(q):  # noqa: ANN001, ANN202
        out = np.zeros(1000, dtype=np.int64)
        _jit.chunked(mark, 1000, out, min_per_thread=1)
        q.put(int(out.sum()))

    ctx = multiprocessing.get_context("fork")
    q = ctx.Queue()
    proc = ctx.Process(target=child, args=(q,))
    proc.start()
    proc.join(120)
    assert proc.exitcode == 0 and q.get(timeout=5) == 1000
