"""Disk bounds on a real `rsv serve`: the log size is estimated at submission (422 naming duration_s above
RSV_MAX_LOG_MB), new runs get 507 below RSV_MIN_FREE_MB, and a run whose log reaches the cap while it runs stops
as `failed` with a finished log."""

from __future__ import annotations

from typing import Any

from rsv_testing import ServerProcess, wait_for

from rsv_engine.log.logfile import log_info
from rsv_engine.mission.presets import random_fleet
from server.core.config import LOG_MB_PER_VEHICLE_MINUTE


def _ended(c: Any, rid: str) -> dict[str, Any]:
    def check() -> dict[str, Any] | None:
        body = c.get(f"/api/runs/{rid}").json()
        return body if body["status"] not in ("queued", "running", "paused") else None

    return wait_for(check, 60.0, period=0.1, what="run end")


def test_log_estimate_and_free_space_refuse_new_runs(server_factory: Any) -> None:
    # RSV_MAX_LOG_MB 2048 (default); RSV_MIN_FREE_MB above any disk: what would fit gets 507.
    srv: ServerProcess = server_factory(env={"RSV_MIN_FREE_MB": str(10**12)})
    with srv.client() as c:
        # The case: 200 boats for a day (~118 GB) was one accepted request.
        fleet = random_fleet(200, size_m=2000.0).model_dump(mode="json")
        r = c.post("/api/runs", json={"scenario": fleet, "mode": "batch", "duration_s": 86_400.0})
        assert r.status_code == 422, r.text
        (err,) = r.json()["detail"]
        assert err["loc"][-1] == "duration_s" and "RSV_MAX_LOG_MB" in err["msg"]
        expected_mb = LOG_MB_PER_VEHICLE_MINUTE * 200 * 1440
        assert f"~{expected_mb:.0f} MB" in err["msg"]
        # A preset with a duration override: the override is what is named.
        # (12 boats for a day ~ 2.2 GB at the measured rate; the paper's 6 boats for a day fit in 2048 MB.)
        r = c.post("/api/runs", json={"preset": "archipelago", "mode": "batch", "duration_s": 86_400.0})
        assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "duration_s"
        # What fits (6 boats x 10 min ~ 25 MB) meets the free-space floor: 507, for both modes.
        for mode in ("live", "batch"):
            r = c.post("/api/runs", json={"preset": "paper", "mode": mode, "duration_s": 600.0})
            assert r.status_code == 507, r.text
            assert "RSV_MIN_FREE_MB" in r.json()["detail"]
        assert c.get("/api/runs").json()["total"] == 0  # nothing started
        assert c.get("/api/health").status_code == 200


def test_a_run_reaching_the_cap_fails_with_a_finished_log(server_factory: Any) -> None:
    # A cap of 0.3 MB and an estimate made optimistic on purpose, so the runs start and meet the cap while running.
    srv: ServerProcess = server_factory(
        env={"RSV_MAX_LOG_MB": "0.3", "RSV_LOG_MB_PER_VEHICLE_MINUTE": "0.0001", "RSV_BATCH_WORKERS": "1"}
    )
    with srv.client() as c:
        ids = {}
        for mode in ("live", "batch"):
            r = c.post("/api/runs", json={"preset": "paper", "mode": mode, "speed": 0, "duration_s": 700.0})
            assert r.status_code == 201, r.text
            ids[mode] = r.json()["id"]
        for mode, rid in ids.items():
            run = _ended(c, rid)
            assert run["status"] == "failed", (mode, run)
            assert "RSV_MAX_LOG_MB" in (run["error"] or ""), (mode, run)
            # Stopped long before its 700 s. (How far it got depends on the machine: the file grows at each ~1 s
            # wall-time flush, and a fast engine covers 100-200 s of simulation in that second.)
            assert run["sim_time_s"] < 350.0
            path = srv.data_dir / "logs" / f"{rid}.mcap"
            size_mb = path.stat().st_size / 2**20
            assert 0.3 < size_mb < 1.5, (mode, size_mb)  # stopped at the cap (plus ~1.5 s of wall-time data at most)
            assert log_info(path)["finished"] is True  # a finished file: summary written, index and footer
            r = c.get(f"/api/runs/{rid}/log.mcap")
            assert r.status_code == 200 and len(r.content) == path.stat().st_size
