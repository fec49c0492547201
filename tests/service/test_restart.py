"""Restart safety: the registry survives, a run killed mid-flight is `interrupted` with a readable log."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from rsv_server_testing import start_run, wait_for

from rsv_engine.log.logfile import load_log


def _sim_time(c: Any, rid: str) -> float:
    return float(c.get(f"/api/runs/{rid}").json()["sim_time_s"])


def test_sigkill_mid_run_then_restart(server_factory: Any, tmp_path: Path) -> None:
    data = tmp_path / "data"
    srv = server_factory(data)
    with srv.client() as c:
        done = start_run(c, duration_s=1.0)["id"]
        wait_for(lambda: c.get(f"/api/runs/{done}").json()["status"] == "finished")
        rid = start_run(c, speed=4.0, duration_s=3600.0)["id"]
        wait_for(lambda: _sim_time(c, rid) > 6.0, timeout=30)  # several flushes (every second of wall time)
    srv.kill()
    assert (data / "logs" / f"{rid}.mcap").exists()

    srv2 = server_factory(data)
    with srv2.client() as c:
        run = c.get(f"/api/runs/{rid}").json()
        assert run["status"] == "interrupted" and "server stopped" in run["error"]
        assert run["sim_time_s"] > 3.0  # learnt from the recovered log
        assert c.get(f"/api/runs/{done}").json()["status"] == "finished"  # the registry survived
        assert {r["id"] for r in c.get("/api/runs").json()["items"]} == {rid, done}
        r = c.get(f"/api/runs/{rid}/log.mcap")
        assert r.status_code == 200
        assert c.get(f"/api/runs/{rid}/summary").status_code == 409
    path = tmp_path / "recovered.mcap"
    path.write_bytes(r.content)
    log = load_log(path, require_finished=True)
    assert log.finished and log.t[-1] > 3.0 and log.scenario is not None


def test_sigterm_finishes_every_open_log(server_factory: Any, tmp_path: Path) -> None:
    data = tmp_path / "data"
    srv = server_factory(data)
    with srv.client() as c:
        live = start_run(c, speed=2.0, duration_s=3600.0)["id"]
        batch = start_run(c, mode="batch", duration_s=3600.0)["id"]
        wait_for(lambda: _sim_time(c, live) > 1.0 and c.get(f"/api/runs/{batch}").json()["status"] == "running")
    assert srv.terminate() in (0, -15)  # uvicorn re-raises SIGTERM after a graceful shutdown
    for rid in (live, batch):
        log = load_log(data / "logs" / f"{rid}.mcap", require_finished=True)  # finished by the lifespan
        assert log.finished and log.summary is not None
    srv2 = server_factory(data)
    with srv2.client() as c:
        for rid in (live, batch):
            run = c.get(f"/api/runs/{rid}").json()
            assert run["status"] == "interrupted" and "SIGTERM" in run["error"], run  # the cause
            assert c.get(f"/api/runs/{rid}/summary").status_code == 200


@pytest.mark.parametrize("content", [b"", b"not an mcap file at all"])
def test_unrecoverable_logs_do_not_block_start_up(tmp_path: Path, content: bytes) -> None:
    from rsv_server_testing import make_settings

    from server.runs.manager import RunManager
    from server.runs.registry import RunRecord, utcnow

    settings = make_settings(tmp_path / "data")
    m = RunManager(settings)
    now = utcnow()
    rid = "ab" * 16
    m.registry.put(RunRecord(id=rid, mode="live", status="running", name="x", created=now, updated=now,
                             speed=1.0, duration_s=10.0, scenario={}))  # fmt: skip
    m.log_path(rid).write_bytes(content)
    m.registry.close()
    m2 = RunManager(settings)
    assert m2.start() == 1
    rec = m2.registry.get(rid)
    assert rec is not None and rec.status == "interrupted" and "could not be recovered" in (rec.error or "")
    assert not m2.log_path(rid).exists()
    m2.shutdown()
