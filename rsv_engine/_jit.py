"""The one numba set-up of the engine: compile flags, the on-disk cache, and kernel groups with readiness.

Every compiled module decorates its kernels with `njit` (the shared flags: cached on disk, no GIL, numpy's
error model, no bounds checks) and registers one `KernelGroup` (`group`): a name, a `warm` function that
compiles the group's kernels (or loads them from numba's cache) on a tiny input of the real argument types,
and readiness (`ready`: calling the kernels now costs no compilation). Compiling happens on first use, or
ahead of it by `python -m rsv_engine.warmup` (`make install`) or a background thread (`start_background`, a
server start). Without numba, `njit` returns the plain function and no group is ever ready (callers take
their numpy / Python reference paths).

The cache lives in `__pycache__` next to each module, or under NUMBA_CACHE_DIR if set.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

numba: Any
try:
    import numba
except ImportError:  # pragma: no cover - numba is a dependency; the reference paths still work without it
    numba = None

__all__ = [
    "FLAGS",
    "KernelGroup",
    "available",
    "cache_dir",
    "chunked",
    "get",
    "group",
    "groups",
    "njit",
    "parallel_threads",
    "ready",
    "start_background",
]

# The flags of every kernel: cached on disk, callable from threads without the GIL, numpy's float semantics
# (1 / 0 = inf, no ZeroDivisionError), no bounds checks (the kernels index what they allocated).
FLAGS: dict[str, Any] = {"cache": True, "nogil": True, "error_model": "numpy", "boundscheck": False}


def available() -> bool:
    """numba is importable."""
    return numba is not None


def njit(fn: Callable[..., Any] | None = None, **extra: Any) -> Any:
    """`numba.njit` with FLAGS (and `extra`: inline, fastmath, parallel), as `@njit` or `njit(**extra)(fn)`;
    without numba the function itself."""
    def wrap(f: Callable[..., Any]) -> Any:
        if numba is None:  # pragma: no cover
            return f
        return numba.njit(**{**FLAGS, **extra})(f)

    return wrap if fn is None else wrap(fn)


def parallel_threads() -> int:
    """The threads to split a large kernel between: what `numba.set_num_threads` set (on this thread), else
    NUMBA_NUM_THREADS (the cores); 1 without numba. numba's own thread pool is not started for it (an OpenMP
    pool in the process would make a later fork unsafe)."""
    if numba is None:  # pragma: no cover
        return 1
    from numba.np.ufunc import parallel

    if getattr(parallel, "_is_initialized", True):
        return int(numba.get_num_threads())
    return int(numba.config.NUMBA_NUM_THREADS)  # type: ignore[attr-defined]  # set at import, not in stubs


_pool: Any = None
_pool_lock = threading.Lock()


def _forget_pool() -> None:
    # A forked child has none of the parent's threads: its first `chunked` starts a pool of its own.
    global _pool, _pool_lock
    _pool, _pool_lock = None, threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool)


def chunked(kernel: Callable[..., object], n: int, *args: Any, min_per_thread: int = 128) -> None:
    """kernel(lo, hi, *args) over [0, n) in `parallel_threads()` contiguous chunks (fewer when n is small:
    at least `min_per_thread` items each), the first on this thread, the others on a shared pool. The kernel
    must release the GIL (nogil) and write only its own items: the results do not depend on the number of
    threads. Threads rather than numba's parallel loops: callable from many threads at once (live runs each
    have their own), with no threading layer to choose."""
    chunks = max(1, min(parallel_threads(), n // max(1, min_per_thread)))
    if chunks == 1:
        kernel(0, n, *args)
        return
    global _pool
    if _pool is None:
        with _pool_lock:
            if _pool is None:
                from concurrent.futures import ThreadPoolExecutor

                _pool = ThreadPoolExecutor(max_workers=max(1, (os.cpu_count() or 2) - 1),
                                           thread_name_prefix="rsv-kernel")
    bounds = [n * c // chunks for c in range(chunks + 1)]
    futures = [_pool.submit(kernel, bounds[c], bounds[c + 1], *args) for c in range(1, chunks)]
    kernel(bounds[0], bounds[1], *args)
    for f in futures:
        f.result()


def cache_dir(dispatcher: Any = None) -> str:
    """Where numba keeps a compiled kernel (or, without one, the default place)."""
    try:
        return str(dispatcher._cache._cache_path)
    except AttributeError:
        return os.environ.get("NUMBA_CACHE_DIR") or os.path.join(os.path.dirname(__file__), "__pycache__")


@dataclass(eq=False)
class KernelGroup:
    """Kernels compiled together: `warm()` compiles them or loads them from the cache (once per process)."""

    name: str
    description: str
    _warm: Callable[[], object]
    kernels: Callable[[], list[Any]] = field(default=lambda: [])
    """The group's dispatchers (for `cached`): a function, as they may be made on first use."""
    _ready: threading.Event = field(default_factory=threading.Event)
    _lock: threading.Lock = field(default_factory=threading.Lock)
    seconds: float = 0.0
    """How long this process's `warm()` took (compiling, or loading from the cache)."""

    def ready(self) -> bool:
        """The kernels can be called without compiling now."""
        return self._ready.is_set()

    def warm(self) -> float:
        """Compile (or load) the kernels now; returns the seconds it took (0 if ready already)."""
        if numba is None or self._ready.is_set():
            return 0.0
        with self._lock:
            if self._ready.is_set():
                return 0.0
            t0 = time.perf_counter()
            self._warm()
            self.seconds = time.perf_counter() - t0
            self._ready.set()
        return self.seconds

    def cached(self) -> bool:
        """numba's on-disk cache holds an index for every kernel of the group (a `warm()` only loads them)."""
        try:
            return all(os.path.exists(k._cache._cache_file._index_path) for k in self.kernels())
        except AttributeError:  # pragma: no cover - numba internals moved: assume it is there
            return True


_groups: dict[str, KernelGroup] = {}
_threads: dict[str, threading.Thread] = {}
_threads_lock = threading.Lock()


def group(name: str, warm: Callable[[], object], description: str,
          kernels: Callable[[], list[Any]] | None = None) -> KernelGroup:
    """Register (or return, on a re-import) the kernel group `name`."""
    g = _groups.get(name)
    if g is None:
        g = _groups[name] = KernelGroup(name, description, warm, kernels or (lambda: []))
    return g


def groups() -> dict[str, KernelGroup]:
    """The groups registered so far (a module registers its group when imported)."""
    return dict(_groups)


def get(name: str) -> KernelGroup:
    return _groups[name]


def ready(name: str) -> bool:
    """The group `name` is registered and ready."""
    g = _groups.get(name)
    return g is not None and g.ready()


def start_background(*names: str) -> threading.Thread | None:
    """Warm the groups `names` in order, in one daemon thread (none if all are ready or numba is missing)."""
    todo = [n for n in names if not _groups[n].ready()]
    if numba is None or not todo:
        return None
    key = ",".join(todo)
    with _threads_lock:
        t = _threads.get(key)
        if t is None or not t.is_alive():
            t = threading.Thread(target=lambda: [_groups[n].warm() for n in todo], name=f"rsv-compile-{key}",
                                 daemon=True)
            _threads[key] = t
            t.start()
    return t


def warming(name: str) -> bool:
    """A `start_background` thread is still warming the group `name`."""
    with _threads_lock:
        return any(t.is_alive() and name in key.split(",") for key, t in _threads.items())
