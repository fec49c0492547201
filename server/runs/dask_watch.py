"""Preloaded into every worker of the server's embedded Dask cluster: the worker dies with the server.

The workers are forked from a forkserver the server starts (executor.py), which exits as soon as the server is
gone. Dask's own parent watch is a Python thread, which a compiled kernel holding the GIL keeps waiting (workers
busy with a sweep were measured leaving 3-5.6 s after a SIGKILL of the server); here the kernel's parent-death
signal (Linux) kills the worker at once, GIL or not, when its parent (the forkserver's main thread) is gone.
Elsewhere the pool workers' watchdog thread (executor.py) is the fallback. A batch run cut this way leaves its log
readable up to its last flush (the restart marks the run `interrupted`).
"""

from __future__ import annotations

import os
import signal
import threading
from typing import Any

__all__ = ["dask_setup"]


def dask_setup(worker: Any) -> None:
    from server.runs.executor import _Orphan, _request_parent_death_signal, _watch_parent

    parent = os.getppid()
    if _request_parent_death_signal(signal.SIGKILL) and os.getppid() != parent:
        os._exit(0)  # the server died before the request took effect
    _Orphan.idle.set()
    threading.Thread(target=_watch_parent, args=(parent,), name="rsv-parent-watch", daemon=True).start()
