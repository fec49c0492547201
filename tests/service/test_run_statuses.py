"""Run statuses tell the truth on a real `rsv serve`: `queued` until a worker starts the run, `interrupted`
with its cause, and a summary served whenever the run's log holds one."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rsv_server_testing import start_run, wait_for

from rsv_engine.log.logfile import log_info


def _status(c: Any, rid: str) -> str:
    return str(c.get(f"/api/runs/{rid}").json()["status"])


def test_batch_run_is_queued_until_a_worker_starts_it(server_factory: Any) -> None:
    srv = server_factory(env={"RSV_BATCH_WORKERS": "1"})
    with srv.client() as c:
        first = start_run(c, mode="batch", duration_s=3600.0)["id"]
        wait_for(lambda: _status(c, first) == "running", 30.0)
        # The pool hands the second run to its call queue at once (its future says "running"): no worker has it.
        second = start_run(c, mode="batch", duration_s=3600.0)["id"]
        for _ in range(10):
            assert _status(c, second) == "queued"
        assert [r["id"] for r in c.get("/api/runs", params={"status": "queued"}).json()["items"]] == [second]
        assert c.get(f"/api/runs/{second}").json()["sim_time_s"] == 0.0
        c.post(f"/api/runs/{first}/stop")
        wait_for(lambda: _status(c, second) == "running", 30.0)
        assert _status(c, first) == "stopped"
        c.post(f"/api/runs/{second}/stop")


def test_killed_server_batch_run_keeps_its_summary(server_factory: Any, tmp_path: Path) -> None:
    data = tmp_path / "data"
    srv = server_factory(data)
    with srv.client() as c:
        rid = start_run(c, mode="batch", duration_s=3600.0)["id"]
        wait_for(lambda: _status(c, rid) == "running", 30.0)
    srv.kill()
    # The worker notices its server's death and finishes its log, summary included (server/runs/executor.py).
    path = data / "logs" / f"{rid}.mcap"

    def finished() -> bool:
        try:
            return bool(log_info(path)["finished"])
        except Exception:
            return False

    wait_for(finished, 20.0, period=0.2, what="the orphaned worker finished its log")
    assert log_info(path)["summary"] is not None
    srv2 = server_factory(data)
    with srv2.client() as c:
        run = c.get(f"/api/runs/{rid}").json()
        assert run["status"] == "interrupted" and "without a clean shutdown" in run["error"], run
        r = c.get(f"/api/runs/{rid}/summary")
        assert r.status_code == 200, r.text  # was 409: the summary is in the log
        assert r.json()["sim_time_s"] == log_info(path)["summary"]["sim_time_s"]
