"""Sweeps over REST on a real server with RSV_EXECUTOR=dask (an embedded LocalCluster): 422 naming the axis,
progress, the table as JSON/CSV/Parquet, plots, a row re-run as a batch run on the same Dask executor (equal
metrics: the engine is deterministic), cancel, delete."""

from __future__ import annotations

import io

import pytest

from tests.rsv_testing import wait_for


@pytest.fixture(scope="module")
def dask_server(tmp_path_factory):
    from tests.rsv_testing import ServerProcess

    srv = ServerProcess(tmp_path_factory.mktemp("sweeps") / "data", clean_env=True,
                        env={"RSV_EXECUTOR": "dask", "RSV_BATCH_WORKERS": "2"}).start()
    yield srv
    srv.stop()


def _sweep(axes, duration_s=5.0, **kw):
    # random phases on: a seed axis is refused where it cannot change a result
    return {"name": "api", "base": {"preset": "paper"},
            "set": {"duration_s": duration_s, "disturbance.random_phase": True}, "axes": axes, **kw}


def _ended(c, sid, timeout=120):
    def ended():
        s = c.get(f"/api/sweeps/{sid}").json()
        return s if s["status"] not in ("queued", "running") else None

    return wait_for(ended, timeout, period=0.2, what="sweep end")


def test_invalid_sweeps_are_422_naming_the_axis(dask_server):
    with dask_server.client() as c:
        r = c.post("/api/sweeps", json=_sweep([{"path": "vehicles.count", "values": [2]},
                                               {"path": "gains.barrier.alpha_per_s", "values": [0.5, -1.0]}]))
        assert r.status_code == 422
        err = r.json()["detail"][0]
        assert err["loc"] == ["body", "axes", 1] and "alpha_per_s = -1.0" in err["msg"]
        r = c.post("/api/sweeps", json=_sweep([{"path": "vehicles.count", "values": [500]}]))
        assert r.status_code == 422 and "RSV_MAX_VEHICLES" in r.json()["detail"][0]["msg"]
        r = c.post("/api/sweeps", json=_sweep([{"path": "seed", "values": [1]}], mode="lhs"))
        assert r.status_code == 422 and "samples" in str(r.json()["detail"])
        r = c.post("/api/sweeps", json={**_sweep([{"path": "seed", "values": [1]}]), "base": {"plan": "0" * 32}})
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "base", "plan"]
        assert c.get("/api/sweeps").json()["total"] == 0  # nothing recorded


def test_a_sweep_runs_on_dask_and_its_rows_reopen_as_identical_runs(dask_server):
    import pyarrow.parquet as pq

    from rsv_engine.mission.presets import get_preset

    with dask_server.client() as c:
        # The base is a saved plan (POST /api/scenarios).
        paper = get_preset("paper").model_dump(mode="json")
        plan = c.post("/api/scenarios", json={"name": "paper plan", "scenario": paper})
        assert plan.status_code == 201, plan.text
        sweep = _sweep([{"path": "vehicles.count", "values": [2, 3]}, {"path": "seed", "values": [0, 1]}])
        sweep["base"] = {"plan": plan.json()["id"]}
        r = c.post("/api/sweeps", json=sweep)
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        assert r.headers["location"] == f"/api/sweeps/{sid}" and r.json()["total"] == 4
        s = _ended(c, sid)
        assert (s["status"], s["done"], s["failed"]) == ("finished", 4, 0), s
        rows = c.get(f"/api/sweeps/{sid}/results").json()
        assert [r["n_vehicles"] for r in rows] == [2, 2, 3, 3] and {r["status"] for r in rows} == {"ok"}
        assert all(0.0 <= r["availability"] <= 1.0 and r["survived"] for r in rows)
        csv = c.get(f"/api/sweeps/{sid}/results", params={"format": "csv"})
        assert csv.headers["content-type"].startswith("text/csv") and len(csv.text.strip().splitlines()) == 5
        table = pq.read_table(io.BytesIO(c.get(f"/api/sweeps/{sid}/results", params={"format": "parquet"}).content))
        assert table.column("availability").to_pylist() == [r["availability"] for r in rows]
        plots = c.get(f"/api/sweeps/{sid}/plots").json()
        assert "heatmap_vehicles_count_seed.png" in plots
        png = c.get(f"/api/sweeps/{sid}/plots/{plots[0]}")
        assert png.content[:4] == b"\x89PNG"
        assert c.get(f"/api/sweeps/{sid}/plots/nope.png").status_code == 404
        # A row re-run as a service batch run (on the DaskExecutor) has the same metrics.
        run = c.post(f"/api/sweeps/{sid}/runs/3/open")
        assert run.status_code == 201, run.text
        rid = run.json()["id"]
        wait_for(lambda: c.get(f"/api/runs/{rid}").json()["status"] == "finished", 60, what="batch run")
        metrics = c.get(f"/api/runs/{rid}/summary").json()["metrics"]
        assert metrics == c.get(f"/api/sweeps/{sid}/runs/3/summary").json()["metrics"]
        listed = c.get("/api/sweeps").json()
        assert sid in [i["id"] for i in listed["items"]]


def test_delete_cancels_outstanding_runs_resume_finishes_them_then_delete_removes(dask_server):
    with dask_server.client() as c:
        r = c.post("/api/sweeps", json=_sweep([{"path": "seed", "values": list(range(6))}], duration_s=4.0))
        sid = r.json()["id"]
        wait_for(lambda: c.get(f"/api/sweeps/{sid}").json()["done"] >= 1, 60, what="a first run")
        s = c.delete(f"/api/sweeps/{sid}")
        assert s.status_code == 200 and s.json()["status"] == "cancelled", s.text
        assert s.json()["done"] < 6
        rows = c.get(f"/api/sweeps/{sid}/results").json()
        assert "cancelled" in {r["status"] for r in rows} and "ok" in {r["status"] for r in rows}
        kept = {r["key"] for r in rows if r["status"] == "ok"}
        assert c.post(f"/api/sweeps/{sid}/resume").status_code == 200
        s = _ended(c, sid)
        assert (s["status"], s["done"], s["failed"]) == ("finished", 6, 0), s
        rows = c.get(f"/api/sweeps/{sid}/results").json()
        assert {r["status"] for r in rows} == {"ok"} and kept <= {r["key"] for r in rows}
        assert c.delete(f"/api/sweeps/{sid}").status_code == 204
        assert c.get(f"/api/sweeps/{sid}").status_code == 404


def test_plan_docks_over_rest_beats_the_papers_docks(dask_server):
    """Budget: 6 docks, popsize 1, maxiter 0 -> 12 candidates + the paper's layout, 5 s each (as the CLI test)."""
    from rsv_engine.mission.presets import get_preset

    paper = get_preset("paper")
    low = paper.model_copy(update={"vehicles": [v.model_copy(update={"energy_mv": 3545.0}) for v in paper.vehicles]})
    with dask_server.client() as c:
        bad = c.post("/api/plan-docks", json={"base": {"preset": "paper"}, "docks": 6, "maxiter": 100,
                                             "popsize": 50})
        assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["body", "maxiter"]
        r = c.post("/api/plan-docks", json={"base": {"scenario": low.model_dump(mode="json")}, "docks": 6,
                                           "duration_s": 5.0, "popsize": 1, "maxiter": 0})
        assert r.status_code == 201, r.text
        jid = r.json()["id"]
        state = wait_for(lambda: (s := c.get(f"/api/plan-docks/{jid}").json())["status"] != "running" and s,
                         120, period=0.3, what="dock plan")
        assert state["status"] == "finished", state
        res = state["result"]
        assert res["n_evaluations"] == 13 and res["best"] > res["baseline"]
        best = c.get(f"/api/plan-docks/{jid}/scenario").json()
        assert len(best["stations"]) == 6
        assert c.get(f"/api/plan-docks/{jid}/convergence.png").content[:4] == b"\x89PNG"
