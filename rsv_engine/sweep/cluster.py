"""Dask clusters for sweeps and dock planning: an embedded LocalCluster by default, or an existing scheduler."""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Iterator
from typing import Any

__all__ = ["LOOPBACK_ANY_PORT", "SCHEDULER_ENV", "dask_client"]

SCHEDULER_ENV = "RSV_DASK_SCHEDULER"  # address of an existing scheduler, e.g. tcp://10.0.0.5:8786
# The scheduler's and workers' HTTP servers (health, metrics; the dashboard needs bokeh) bind 0.0.0.0:8787 by
# default, even with the dashboard off: keep them on loopback, on free ports.
LOOPBACK_ANY_PORT = "127.0.0.1:0"

# A worker's periodic callbacks wake its event-loop thread, which then competes for the GIL with the run's
# thread. The statistical profiler (a stack sample every 10 ms) cost ~10 % of a pure-Python run (1.97 s vs
# 1.74 s); with the profiler off, the system and memory monitors still cost ~15 % of a compiled paper run
# (0.88-0.95 s in a worker vs 0.73-0.82 s in-process, 120 s runs, median of 7, quiet 2-core machine); with
# them slowed down or off (below) a run takes 0.78 s in a worker against 0.73-0.79 s in-process. Sweep runs
# are small and short, so the embedded cluster gives up memory spilling/pausing. For `dask worker` processes
# the same settings are environment variables, e.g. DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED=False.
EMBEDDED_WORKER_CONFIG: dict[str, object] = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.memory.monitor-interval": "5s",
    "distributed.admin.tick.interval": "1s",
    "distributed.worker.memory.target": False,
    "distributed.worker.memory.spill": False,
    "distributed.worker.memory.pause": False,
    "distributed.worker.memory.terminate": False,
}


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, *, workers: int | None = None) -> Iterator[Any]:
    """A `distributed.Client`: to `scheduler` (or $RSV_DASK_SCHEDULER) if given, else to an embedded
    LocalCluster on 127.0.0.1 with `workers` single-threaded worker processes (default: one per core).

    A simulation holds the GIL, so one thread per worker process; everything of the embedded cluster listens on
    127.0.0.1 only, and it is closed with the context.
    """
    import dask
    from distributed import Client, LocalCluster

    address = scheduler or os.environ.get(SCHEDULER_ENV) or None
    if address:
        client = Client(address, timeout="20s")
        try:
            yield client
        finally:
            client.close()
        return
    n = workers or os.cpu_count() or 1
    # Quiet the cluster's start-up INFO lines on the CLI's stderr (warnings stay).
    for name in ("distributed", "distributed.scheduler", "distributed.nanny", "distributed.core"):
        logging.getLogger(name).setLevel(logging.WARNING)
    with dask.config.set(EMBEDDED_WORKER_CONFIG):
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                               scheduler_port=0,
                               dashboard_address=LOOPBACK_ANY_PORT, worker_dashboard_address=LOOPBACK_ANY_PORT,
                               silence_logs=logging.WARNING)
    client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        cluster.close()
