"""Review routes: series and frames read from the run's MCAP log through a cached index, for any status."""

from __future__ import annotations

import numpy as np
from fastapi.testclient import TestClient
from rsv_server_testing import start_run, wait_for, wait_status

from rsv_engine.log.logfile import load_log
from server.runs.review import build_index, downsample


def test_series_and_frames_match_the_log(client: TestClient) -> None:
    """A finished batch run: series equal the log's samples, a frame at t is the last /fleet at or before t."""
    run = start_run(client, mode="batch", duration_s=12.0)
    rid = run["id"]
    wait_status(client, rid, {"finished"})
    log = load_log(client.app.state.manager.log_path(rid))

    s = client.get(f"/api/runs/{rid}/series", params={"max_points": 50}).json()
    assert s["ids"] == log.ids and len(s["t"]) == 50 and s["t"][0] == 0.0 and s["t"][-1] == round(log.t[-1], 3)
    assert s["n_samples"] == len(log.t) and s["t_end_s"] == log.t_end_s
    k = int(np.searchsorted(log.t, s["t"][17]))
    assert abs(s["E"][2][17] - log.vehicles[log.ids[2]].E[k]) < 0.01
    assert abs(s["h_en"][4][17] - log.vehicles[log.ids[4]].h_en[k]) < 0.01
    assert s["H0"] == log.coverage[0]["H"] and len(s["H"]) == len(s["H_t"]) <= 50
    assert len(s["events"]) == log.counts.get("/events", 0) and s["edits"] == []
    assert client.get(f"/api/runs/{rid}/series", params={"max_points": 1}).status_code == 422

    t = 7.3333
    f = client.get(f"/api/runs/{rid}/frame", params={"t": t, "trail_s": 5}).json()
    k = int(np.searchsorted(log.t, t, side="right")) - 1
    assert f["t_s"] == round(log.t[k], 6) and f["t_s"] <= t
    v = f["vehicles"][1]
    assert v["id"] == log.ids[1] and v["x"] == log.vehicles[v["id"]].x[k] and v["mode"] == log.vehicles[v["id"]].mode[k]
    assert v["station"] == [s_["position"] for s_ in f["stations"] if s_["id"] == "base2"][0]
    assert len(f["cells"]) == 6 and all(c["rings"] for c in f["cells"])
    cov = [c for c in log.coverage if c["t_s"] <= t][-1]
    assert f["H"] == cov["H"]
    trail = f["trails"][log.ids[0]]
    assert 2 <= len(trail) <= 60 and trail[-1] == [round(float(log.vehicles[log.ids[0]].x[k]), 2),
                                                    round(float(log.vehicles[log.ids[0]].y[k]), 2)]  # fmt: skip
    # Beyond the end: the last state; before the start: the first.
    assert client.get(f"/api/runs/{rid}/frame", params={"t": 1e6}).json()["t_s"] == round(log.t[-1], 6)
    assert client.get(f"/api/runs/{rid}/frame", params={"t": 0}).json()["t_s"] == 0.0
    assert client.get(f"/api/runs/{rid}/frame", params={"t": "nan"}).status_code == 422

    # Built once: the sidecar exists, and a second cache (a restarted server) loads it instead of rebuilding.
    path = client.app.state.manager.log_path(rid)
    assert path.with_name(path.name + ".review.npz").exists()
    from server.runs.review import ReviewCache

    idx = ReviewCache().get(path)
    assert idx.ids == log.ids and np.array_equal(idx.t, build_index(path).t)
    client.delete(f"/api/runs/{rid}")
    assert not path.with_name(path.name + ".review.npz").exists()


def test_review_of_a_live_run_and_its_edits(client: TestClient) -> None:
    """An active run is reviewed from a copy of its log; edits show up with their time; density at t follows."""
    run = start_run(client, speed=4.0, duration_s=120.0)
    rid = run["id"]
    wait_for(lambda: client.get(f"/api/runs/{rid}").json()["sim_time_s"] > 1.0, 20, what="the run under way")
    hotspot = {"mean": [50, 50], "sigma": [9, 9], "weight": 3}
    r = client.patch(f"/api/runs/{rid}/params", json={"add_gaussians": [hotspot]})
    assert r.status_code == 200, r.text

    def reviewed() -> dict | None:
        r = client.get(f"/api/runs/{rid}/series", params={"max_points": 100})
        return r.json() if r.status_code == 200 and r.json()["edits"] else None

    s = wait_for(reviewed, 20, period=0.5, what="the live run's log holding the edit")
    t_edit = s["edits"][0]["t_s"]
    before = client.get(f"/api/runs/{rid}/frame", params={"t": max(t_edit - 0.05, 0)}).json()
    after = client.get(f"/api/runs/{rid}/frame", params={"t": t_edit}).json()
    assert t_edit > 1.0
    assert before["density"]["kind"] == "uniform" and after["density"]["kind"] == "gaussian_mixture"
    client.post(f"/api/runs/{rid}/stop")
    wait_status(client, rid, {"stopped"})
    s2 = client.get(f"/api/runs/{rid}/series").json()
    assert s2["edits"][0]["t_s"] == t_edit and s2["t_end_s"] >= s["t_end_s"]


def test_downsample_keeps_the_ends() -> None:
    assert downsample(5, 10).tolist() == [0, 1, 2, 3, 4]
    pick = downsample(1001, 11)
    assert pick.tolist() == list(range(0, 1001, 100))


def test_logs_with_per_vehicle_fleet_records_index_and_frame_the_same(client: TestClient, tmp_path) -> None:
    """A log written before the columnar /fleet (one record per vehicle) is reviewed as its columnar twin."""
    from rsv_testing import rewrite_fleet_as_records

    from server.runs.review import frame_at

    run = start_run(client, mode="batch", duration_s=4.0)
    wait_status(client, run["id"], {"finished"})
    path = client.app.state.manager.log_path(run["id"])
    old = tmp_path / "records.mcap"
    rewrite_fleet_as_records(path, old)
    a, b = build_index(path), build_index(old)
    assert a.ids == b.ids and np.array_equal(a.t, b.t)
    for name in ("x", "y", "E", "h_en", "mode"):
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
    fa, fb = frame_at(a, 2.26), frame_at(b, 2.26)
    assert fa["vehicles"] == fb["vehicles"] and fa["vehicles"][0]["psi_b"] is not None
