"""Disk bounds on a real `rsv serve`: the log size is estimated at submission (422 naming duration_s above
RSV_MAX_LOG_MB), new runs get 507 below RSV_MIN_FREE_MB, and a run whose log reaches the cap while it runs stops
as `failed` with a finished log."""

from __future__ import annotations

from typing import Any

import pytest
from rsv_testing import ServerProcess, wait_for

from rsv_engine.logfile import log_info
from rsv_engine.presets import random_fleet
from server.core.config import LOG_MB_PER_VEHICLE_MINUTE


def _ended(c: Any, rid: str) -> dict[str, Any]:
    def check() -> dict[str, Any] | None:
        body = c.get(f"/api/runs/{rid}").json()
        return body if body["status"] not in ("queued", "running", "paused") else None

    return wait_for(check, 60.0, period=0.1, what="run end")


def test_log_estimate_refuses_what_would_not_fit(server_factory: Any) -> None:
    srv: ServerProcess = server_factory()  # RSV_MAX_LOG_MB 2048 (default)
    with srv.client() as c:
        # The case: 200 boats for a day (~118 GB) is one accepted request today.
        fleet = random_fleet(200, size_m=2000.0).model_dump(mode="json")
        r = c.post("/api/runs", json={"scenario": fleet, "mode": "batch", "duration_s": 86_400.0})
        assert r.status_code == 422, r.text
        (err,) = r.json()["detail"]
        assert err["loc"][-1] == "duration_s" and "RSV_MAX_LOG_MB" in err["msg"]
        expected_mb = LOG_MB_PER_VEHICLE_MINUTE * 200 * 1440
        assert f"~{expected_mb:.0f} MB" in err["msg"]
        # A preset with a duration override: the override is what is named.
        r = c.post("/api/runs", json={"preset": "paper", "mode": "batch", "duration_s": 86_400.0})
        assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "duration_s"
        assert c.get("/api/runs").json()["total"] == 0  # nothing started
        # What fits is accepted (6 boats x 10 min ~ 25 MB).
        r = c.post("/api/runs", json={"preset": "paper", "mode": "live", "speed": 1.0, "duration_s": 600.0})
        assert r.status_code == 201
        c.delete(f"/api/runs/{r.json()['id']}")


def test_low_free_space_is_507(server_factory: Any) -> None:
    srv: ServerProcess = server_factory(env={"RSV_MIN_FREE_MB": str(10**12)})  # more than any disk has
    with srv.client() as c:
        for mode in ("live", "batch"):
            r = c.post("/api/runs", json={"preset": "paper", "mode": mode, "duration_s": 5.0})
            assert r.status_code == 507, r.text
            assert "RSV_MIN_FREE_MB" in r.json()["detail"]
        assert c.get("/api/runs").json()["total"] == 0
        assert c.get("/api/health").status_code == 200


@pytest.mark.parametrize("mode", ["live", "batch"])
def test_a_run_reaching_the_cap_fails_with_a_finished_log(server_factory: Any, mode: str) -> None:
    # A cap of 0.3 MB and an estimate made optimistic on purpose, so the run starts and meets the cap while running.
    srv: ServerProcess = server_factory(
        env={"RSV_MAX_LOG_MB": "0.3", "RSV_LOG_MB_PER_VEHICLE_MINUTE": "0.0001", "RSV_BATCH_WORKERS": "1"}
    )
    with srv.client() as c:
        r = c.post("/api/runs", json={"preset": "paper", "mode": mode, "speed": 0, "duration_s": 700.0})
        assert r.status_code == 201, r.text
        rid = r.json()["id"]
        run = _ended(c, rid)
        assert run["status"] == "failed", run
        assert "RSV_MAX_LOG_MB" in run["error"] and run["sim_time_s"] < 100.0
        path = srv.data_dir / "logs" / f"{rid}.mcap"
        size_mb = path.stat().st_size / 2**20
        assert 0.3 < size_mb < 1.5, size_mb  # stopped at the cap (plus at most ~1.5 s of wall-time data)
        info = log_info(path)
        assert info["finished"] is True  # a finished file: summary written, index and footer
        r = c.get(f"/api/runs/{rid}/log.mcap")
        assert r.status_code == 200 and len(r.content) == path.stat().st_size
