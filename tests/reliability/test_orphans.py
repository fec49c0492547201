"""No process of ours outlives a killed server: batch pool workers (busy or idle) and the resource tracker."""

from __future__ import annotations

import random
import time
from pathlib import Path
from typing import Any

from rsv_fault_testing import descendants, wait_gone
from rsv_testing import wait_for

from rsv_engine.log.logfile import load_log

EXIT_WITHIN_S = 5.0  # every descendant gone within this after the kill
SEED = 6  # the kill comes at a seeded random moment of the long run


def test_sigkill_leaves_no_worker_and_the_busy_worker_finishes_its_log(server_factory: Any, tmp_path: Path) -> None:
    data = tmp_path / "data"
    srv = server_factory(data, env={"RSV_BATCH_EXECUTOR": "process", "RSV_BATCH_WORKERS": "2"})
    assert srv.proc is not None
    with srv.client() as c:
        body = {"preset": "paper", "mode": "batch"}
        short = c.post("/api/runs", json={**body, "duration_s": 0.5}).json()["id"]
        long = c.post("/api/runs", json={**body, "duration_s": 3600.0}).json()["id"]
        wait_for(lambda: c.get(f"/api/runs/{short}").json()["status"] == "finished", timeout=60, what="short run")
        wait_for(lambda: c.get(f"/api/runs/{long}").json()["sim_time_s"] > 1.0, timeout=60, what="long run")
        time.sleep(random.Random(SEED).uniform(0.0, 1.5))
        reached = c.get(f"/api/runs/{long}").json()["sim_time_s"]  # the worker's last progress report
    procs = descendants(srv.proc.pid)
    workers = [p for p in procs if "multiprocessing" in p.cmdline and "resource_tracker" not in p.cmdline]
    assert len(workers) == 2, procs  # one busy, one idle (the short run's)
    assert any("resource_tracker" in p.cmdline for p in procs), procs
    srv.kill()
    waited, left = wait_gone(procs, timeout=EXIT_WITHIN_S + 5)
    assert not left and waited <= EXIT_WITHIN_S, (waited, left)
    # The busy worker stopped its run and finished the log before leaving.
    log = load_log(data / "logs" / f"{long}.mcap", require_finished=True)
    assert log.finished and log.summary is not None and log.t_end_s >= reached  # nothing it had reported is lost
    srv2 = server_factory(data)
    with srv2.client() as c:
        run = c.get(f"/api/runs/{long}").json()
        assert run["status"] == "interrupted" and run["sim_time_s"] >= log.t[-1] - 1.0
