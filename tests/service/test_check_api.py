"""Plan-time checks over HTTP (a real `rsv serve`): every validation error at once, feasibility findings,
runs refused when infeasible unless allow_infeasible."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from rsv_server_testing import ServerProcess

from rsv_engine.mission.presets import get_preset

SQUARE = [[0.0, 0.0], [100.0, 0.0], [100.0, 100.0], [0.0, 100.0]]
ISLAND = [[40.0, 40.0], [60.0, 40.0], [60.0, 60.0], [40.0, 60.0]]


def lake(vehicles: list[dict[str, Any]], **kw: Any) -> dict[str, Any]:
    d = {"region": {"exterior": SQUARE, "holes": [ISLAND]},
         "stations": [{"id": "dock_a", "position": [10.0, 10.0]}], "vehicles": vehicles, "duration_s": 5.0}
    d.update(kw)
    return d


def boat(id_: str, xy: list[float], energy: float = 4000.0) -> dict[str, Any]:
    return {"id": id_, "position": xy, "energy_mv": energy, "station": "dock_a"}


@pytest.fixture
def server(tmp_path: Path) -> Iterator[ServerProcess]:
    # A generous start-up: the server imports the engine (numba) on a shared, loaded machine.
    srv = ServerProcess(tmp_path / "data").start(timeout=120.0)
    try:
        yield srv
    finally:
        srv.stop()


def test_check_returns_every_error_and_every_finding(server: ServerProcess) -> None:
    with server.client() as c:
        c.timeout = httpx.Timeout(120.0)  # a loaded machine: the check builds the navigation mesh
        # One boat on the island, one outside the area, a dock too near the coast: three errors at once.
        bad = lake([boat("rsv1", [20.0, 20.0]), boat("rsv3", [50.0, 50.0]), boat("rsv4", [150.0, 50.0])],
                   stations=[{"id": "dock_a", "position": [1.42, 10.0]}])
        r = c.post("/api/scenarios/check", json={"scenario": bad})
        assert r.status_code == 422, r.text
        errs = {tuple(e["loc"]): e["msg"] for e in r.json()["detail"]}
        assert errs[("body", "scenario", "vehicles", 1, "position")] == "boat rsv3 is on land (on an island)"
        assert "not in the water" in errs[("body", "scenario", "vehicles", 2, "position")]
        assert errs[("body", "scenario", "stations", 0, "position")].startswith(
            "dock dock_a is 1.42 m from land; the clearance is 2 m")
        assert len(errs) == 3
        r = c.post("/api/scenarios/check", json={"scenario": lake([], stations=[])})
        assert r.status_code == 422
        msgs = {tuple(e["loc"]): e["msg"] for e in r.json()["detail"]}
        assert msgs[("body", "scenario", "stations")] == "add at least one dock"
        assert msgs[("body", "scenario", "vehicles")] == "add at least one boat"

        # Valid but infeasible: a boat far from its dock with little energy; the check answers 200 with it.
        far = lake([boat("rsv1", [20.0, 20.0]), boat("low", [90.0, 90.0], 3540.0)])
        r = c.post("/api/scenarios/check", json={"scenario": far})
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["feasible"] is False and body["availability"] is not None
        f = body["findings"][0]
        assert f["severity"] == "infeasible" and f["code"] == "start_below_reserve" and f["subject"] == "low"
        assert f["loc"] == ["vehicles", 1, "energy_mv"] and f["location"] == [90.0, 90.0]

        # Runs: refused with the finding at the field, accepted with allow_infeasible (the finding a warning).
        r = c.post("/api/runs", json={"scenario": far, "mode": "batch"})
        assert r.status_code == 422, r.text
        d = r.json()["detail"]
        assert d[0]["loc"] == ["body", "scenario", "vehicles", 1, "energy_mv"] and d[0]["type"] == "infeasible"
        assert "allow_infeasible" in d[0]["msg"] and c.get("/api/runs").json()["total"] == 0
        r = c.post("/api/runs", json={"scenario": far, "mode": "batch", "allow_infeasible": True})
        assert r.status_code == 201, r.text
        assert [w["code"] for w in r.json()["warnings"]][:1] == ["start_below_reserve"]

        # A feasible plan with a one-way channel: 200, the segment drawn, the run's warnings carry it.
        ext = [[0.0, 0.0], [50.0, 0.0], [50.0, 22.0], [90.0, 22.0], [90.0, 0.0], [140.0, 0.0], [140.0, 50.0],
               [90.0, 50.0], [90.0, 28.0], [50.0, 28.0], [50.0, 50.0], [0.0, 50.0]]
        ch = {"region": ext, "stations": [{"id": "dock_a", "position": [5.0, 25.0]}],
              "vehicles": [boat("rsv1", [120.0, 25.0])], "duration_s": 5.0}
        r = c.post("/api/scenarios/check", json={"scenario": ch})
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["feasible"] is True and len(body["one_way"]) == 1 and body["one_way"][0]["needed_m"] == 7.0
        assert [f["code"] for f in body["findings"]] == ["one_way_channel"]
        r = c.post("/api/runs", json={"scenario": ch, "mode": "batch"})
        assert r.status_code == 201, r.text
        assert [w["code"] for w in r.json()["warnings"]] == ["one_way_channel"]
        # The presets run as before, without warnings.
        r = c.post("/api/runs", json={"preset": "paper", "mode": "batch", "duration_s": 5.0})
        assert r.status_code == 201 and r.json()["warnings"] == []
        assert get_preset("paper").name == "paper"


def _star(n: int) -> list[list[float]]:
    """A star-shaped coast of `n` vertices: 3.5 n reflex corners after the clearance (n = 100: ~350)."""
    import math

    return [[round((500.0 if k % 2 == 0 else 420.0) * math.cos(2 * math.pi * k / n), 3),
             round((500.0 if k % 2 == 0 else 420.0) * math.sin(2 * math.pi * k / n), 3)] for k in range(n)]


def test_a_costly_check_is_the_runs_first_step_not_the_requests(server: ServerProcess) -> None:
    """Water above RSV_SYNC_CHECK_MAX_PATH_NODES (200) reflex corners: the check would hold the request for
    seconds, so the run is accepted (`checking`) and runs the check before any step; infeasible, it ends
    `failed` with the findings, at t = 0. Cheap geometry keeps the 422 (the test above)."""
    from rsv_engine.mission.scenario import Scenario
    from server.core.limits import path_graph_nodes

    star = {"region": _star(100), "stations": [{"id": "dock_a", "position": [0.0, 0.0]}],
            "vehicles": [boat("rsv1", [10.0, 0.0]), boat("low", [400.0, 0.0], 3540.0)], "duration_s": 5.0}
    assert path_graph_nodes(Scenario.model_validate(star)) > 200
    with server.client() as c:
        c.timeout = httpx.Timeout(120.0)
        ids = {}
        for mode in ("live", "batch"):
            r = c.post("/api/runs", json={"scenario": star, "mode": mode, "speed": 0.0})
            assert r.status_code == 201, r.text
            assert r.json()["checking"] is True and r.json()["warnings"] == []
            ids[mode] = r.json()["id"]
        for mode, rid in ids.items():
            run = wait_ended(c, rid)
            assert run["status"] == "failed", (mode, run)
            assert "infeasible (start_below_reserve)" in run["error"], run["error"]
            assert "scenario.vehicles.1.energy_mv" in run["error"]
            assert "allow_infeasible" in run["error"] and run["sim_time_s"] == 0.0
        # Allowed: no check at all, the run simulates.
        r = c.post("/api/runs", json={"scenario": star, "mode": "batch", "allow_infeasible": True})
        assert r.status_code == 201 and r.json()["checking"] is False, r.text
        run = wait_ended(c, r.json()["id"])
        assert run["status"] == "finished" and run["sim_time_s"] == pytest.approx(5.0), run
        # Feasible costly water: checked first, then run to its end.
        fine = {**star, "vehicles": [boat("rsv1", [10.0, 0.0])]}
        r = c.post("/api/runs", json={"scenario": fine, "mode": "batch"})
        assert r.status_code == 201 and r.json()["checking"] is True, r.text
        assert wait_ended(c, r.json()["id"])["status"] == "finished"


def wait_ended(c: httpx.Client, rid: str) -> dict[str, Any]:
    from rsv_server_testing import wait_for

    return wait_for(lambda: (run := c.get(f"/api/runs/{rid}").json())["status"] not in ("queued", "running", "paused")
                    and run, 300, period=0.5, what=f"run {rid} ended")
