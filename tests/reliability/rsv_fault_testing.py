"""Helpers of the fault suite: the processes a server left behind (from /proc), run polling."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

__all__ = ["Proc", "descendants", "survivors", "wait_gone"]


@dataclass(frozen=True)
class Proc:
    """A process identified by pid and start time (so a reused pid is not mistaken for it)."""

    pid: int
    start: int  # clock ticks after boot (/proc/<pid>/stat field 22)
    cmdline: str


def _stat(pid: int) -> tuple[str, int, int] | None:
    """(state, ppid, start time) of `pid`, None if it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    rest = text[text.rindex(")") + 2 :].split()  # after "pid (comm) "
    return rest[0], int(rest[1]), int(rest[19])


def descendants(root: int) -> list[Proc]:
    """Every live descendant of `root` (children, grandchildren, ...), from /proc."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit() and (st := _stat(int(entry))) is not None:
            children.setdefault(st[1], []).append(int(entry))
    out: list[Proc] = []
    todo = list(children.get(root, []))
    while todo:
        pid = todo.pop()
        st = _stat(pid)
        if st is None or st[0] == "Z":
            continue
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
        except OSError:
            continue
        out.append(Proc(pid, st[2], cmd))
        todo += children.get(pid, [])
    return out


def survivors(procs: list[Proc]) -> list[Proc]:
    """Those of `procs` still running (a zombie has exited: only its parent's reaping is pending)."""
    alive = []
    for p in procs:
        st = _stat(p.pid)
        if st is not None and st[2] == p.start and st[0] != "Z":
            alive.append(p)
    return alive


def wait_gone(procs: list[Proc], timeout: float) -> tuple[float, list[Proc]]:
    """Wait until none of `procs` runs; returns (seconds waited, those still running at the timeout)."""
    t0 = time.monotonic()
    while True:
        left = survivors(procs)
        waited = time.monotonic() - t0
        if not left or waited > timeout:
            return waited, left
        time.sleep(0.05)
