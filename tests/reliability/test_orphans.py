"""No process of ours outlives a killed server: batch pool workers (busy or idle), the resource tracker, and the
embedded Dask cluster's workers (RSV_EXECUTOR=dask)."""

from __future__ import annotations

import os
import random
import time
import uuid
from pathlib import Path
from typing import Any

import pytest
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


def _sweep_running(c: Any) -> str:
    body = {"name": "orphans", "base": {"preset": "paper"},
            "set": {"duration_s": 600.0, "disturbance.random_phase": True},
            "axes": [{"path": "seed", "values": [0, 1, 2, 3]}]}
    r = c.post("/api/sweeps", json=body)
    assert r.status_code == 201, r.text
    return str(r.json()["id"])


def _workers(pid: int) -> list[Any]:
    return [p for p in descendants(pid) if "multiprocessing" in p.cmdline and "resource_tracker" not in p.cmdline]


# Where the sweep's runs execute: the local process pool, or the embedded Dask cluster (worker processes spawned by
# nannies inside the server process).
EXECUTORS = [pytest.param({"RSV_BATCH_EXECUTOR": "process"}, id="process"),
             pytest.param({"RSV_EXECUTOR": "dask"}, id="dask")]


@pytest.mark.parametrize("executor", EXECUTORS)
def test_sigkill_during_a_sweep_and_a_live_run_leaves_no_process(server_factory: Any, executor: dict[str, str]
                                                                 ) -> None:
    srv = server_factory(env={**executor, "RSV_BATCH_WORKERS": "2"})
    assert srv.proc is not None
    with srv.client() as c:
        live = c.post("/api/runs", json={"preset": "paper", "mode": "live", "speed": 1.0, "duration_s": 600.0})
        assert live.status_code == 201, live.text
        _sweep_running(c)
        wait_for(lambda: len(_workers(srv.proc.pid)) >= 2, 120, period=0.2, what="the sweep's workers")
    procs = descendants(srv.proc.pid)  # listed by pid (and start time) before the kill
    srv.kill()
    waited, left = wait_gone(procs, timeout=EXIT_WITHIN_S + 5)
    assert not left and waited <= EXIT_WITHIN_S, (waited, left)
    print(f"{executor}: SIGKILL, {len(procs)} descendants gone in {waited:.2f} s")


@pytest.mark.parametrize("executor", EXECUTORS)
def test_an_early_sigterm_after_a_sweep_leaves_no_process(server_factory: Any, executor: dict[str, str]) -> None:
    # Every process started for this server inherits this mark in its environment: found after the server is gone
    # (orphans are re-parented, so no longer its descendants), whoever started them (pool, forkserver, nanny).
    mark = f"rsv-orphan-test-{uuid.uuid4().hex}"
    srv = server_factory(env={**executor, "RSV_BATCH_WORKERS": "2", "ORPHAN_TEST_MARK": mark})
    assert srv.proc is not None
    with srv.client() as c:
        _sweep_running(c)
    time.sleep(0.5)  # within a second of the submission: the pool may still be spawning its workers
    procs = descendants(srv.proc.pid)
    marked = len(_marked(mark))  # the server itself and what it started so far
    srv.proc.send_signal(15)
    srv.proc.wait(60)
    # Workers spawned after the listing are children of the server too: list again from what is left.
    waited, left = wait_gone(procs, timeout=EXIT_WITHIN_S + 5)
    assert not left and waited <= EXIT_WITHIN_S, (waited, left)
    print(f"{executor}: early SIGTERM, {len(procs)} descendants listed ({marked} marked processes), gone "
          f"{waited:.2f} s after the server's exit")
    t0 = time.monotonic()
    while (strays := _marked(mark)) and time.monotonic() - t0 < EXIT_WITHIN_S:
        time.sleep(0.1)
    assert not strays, strays


def _marked(mark: str) -> list[str]:
    """Running processes (pid and command line) whose environment holds `mark`."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        proc = Path("/proc") / entry
        try:
            if mark.encode() not in (proc / "environ").read_bytes():
                continue
            stat = (proc / "stat").read_text()
            cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if stat[stat.rindex(")") + 2] != "Z":
            found.append(f"{entry} {cmd[:120]}")
    return found
