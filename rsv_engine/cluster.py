"""Dask clusters for sweeps and dock planning: an embedded LocalCluster by default, or an existing scheduler."""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Iterator
from typing import Any

__all__ = ["SCHEDULER_ENV", "dask_client"]

SCHEDULER_ENV = "RSV_DASK_SCHEDULER"  # address of an existing scheduler, e.g. tcp://10.0.0.5:8786


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, *, workers: int | None = None) -> Iterator[Any]:
    """A `distributed.Client`: to `scheduler` (or $RSV_DASK_SCHEDULER) if given, else to an embedded
    LocalCluster on 127.0.0.1 with `workers` single-threaded worker processes (default: one per core).

    A simulation holds the GIL, so one thread per worker process; the embedded cluster has no dashboard (it
    would need bokeh) and is closed with the context.
    """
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
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address=None, scheduler_port=0, silence_logs=logging.WARNING)
    client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        cluster.close()
