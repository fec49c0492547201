"""`python -m rsv_engine.warmup`: compile every kernel group (rsv_engine._jit) into numba's on-disk cache.

Run by `make install`. Each group is compiled in its own process, `--jobs` at a time (default: one per core,
at most 2), and a line is printed as each starts and ends, so a slow (loaded) machine shows where it is. A
group already in the cache loads in about a second. `--only` compiles some groups in this process.
"""

from __future__ import annotations

import argparse
import importlib
import os
import subprocess
import sys
import time
from collections.abc import Sequence

__all__ = ["GROUP_MODULES", "main", "warm"]

# The module that registers each group, imported only when its group is warmed; the longest first (measured
# CPU: control ~1.2x partition ~ log), so two processes end together.
GROUP_MODULES = {
    "control": "rsv_engine.sim.compiled",
    "partition": "rsv_engine.coverage.cvt",
    "log": "rsv_engine.log.jsonscene",
    "navigation": "rsv_engine.world.navigation",
}


def warm(name: str, *, others_elsewhere: bool = False) -> float:
    """Compile (or load) the group `name` in this process; returns seconds. `others_elsewhere`: the other
    groups are being compiled by other processes at the same time, so this one does not compile them on the
    way (the control group's tiny simulation would otherwise compile the partition kernels too)."""
    module = importlib.import_module(GROUP_MODULES[name])
    from rsv_engine import _jit
    from rsv_engine.coverage import cvt as coverage

    if name == "control" and others_elsewhere:
        was, coverage._USE_COMPILED = coverage._USE_COMPILED, False
        try:
            return _jit.get(name).warm()
        finally:
            coverage._USE_COMPILED = was
    del module
    return _jit.get(name).warm()


def _default_jobs() -> int:
    return max(1, min(2, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1))


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m rsv_engine.warmup", description=__doc__)
    parser.add_argument("--only", nargs="+", choices=list(GROUP_MODULES), help="these groups, in this process")
    parser.add_argument("--jobs", type=int, default=_default_jobs(), help="groups compiled at once (processes)")
    parser.add_argument("--sibling", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    from rsv_engine import _jit

    if not _jit.available():  # pragma: no cover
        print("numba is not installed: runs use the numpy step and the Python writers")
        return
    names = list(GROUP_MODULES)
    t0 = time.perf_counter()
    if args.only or args.jobs <= 1:
        todo = args.only or names
        for i, name in enumerate(todo, 1):
            prefix = "" if args.sibling else f"[{i}/{len(todo)}] "
            if not args.sibling:
                print(f"{prefix}{name}: compiling ...", flush=True)
            cpu0 = time.process_time()
            seconds = warm(name, others_elsewhere=args.sibling)
            print(f"{prefix}{name}: ready in {seconds:.1f} s, {time.process_time() - cpu0:.1f} s CPU "
                  f"({_jit.get(name).description})", flush=True)
        if not args.sibling:
            print(f"kernels ready in {time.perf_counter() - t0:.1f} s (numba cache: {_cache_dir()})", flush=True)
        return
    # One process per group, `jobs` at a time: numba compiles with the GIL held, so threads would not overlap.
    pending = list(names)
    running: dict[str, tuple[subprocess.Popen[str], float]] = {}
    done = 0
    failed = []
    while pending or running:
        while pending and len(running) < args.jobs:
            name = pending.pop(0)
            print(f"[{done + len(running) + 1}/{len(names)}] {name}: compiling ...", flush=True)
            proc = subprocess.Popen([sys.executable, "-m", "rsv_engine.warmup", "--only", name, "--sibling"],
                                    stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            running[name] = (proc, time.perf_counter())
        time.sleep(0.05)
        for name, (proc, started) in list(running.items()):
            if proc.poll() is None:
                continue
            del running[name]
            done += 1
            out = (proc.stdout.read() if proc.stdout else "").strip()
            if proc.returncode:
                failed.append(name)
                print(f"  {name}: failed (exit {proc.returncode}):\n{out}", flush=True)
            else:
                line = out.splitlines()[-1] if out else f"{name}: ready"
                print(f"  done {done}/{len(names)}: {line} (wall {time.perf_counter() - started:.1f} s)", flush=True)
    if failed:
        raise SystemExit(f"warm-up failed for: {', '.join(failed)}")
    print(f"kernels ready in {time.perf_counter() - t0:.1f} s (numba cache: {_cache_dir()})", flush=True)


def _cache_dir() -> str:
    from rsv_engine import _jit
    from rsv_engine.sim import compiled

    return _jit.cache_dir(compiled.advance if compiled.numba is not None else None)


if __name__ == "__main__":
    main()
