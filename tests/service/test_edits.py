"""PATCH /api/runs/{id}/params: applied at the next step, echoed in frames, logged to /params, 422 naming the field."""

from __future__ import annotations

import math
from typing import Any

import pytest
from fastapi.testclient import TestClient
from rsv_server_testing import start_run as start
from rsv_server_testing import wait_status

from rsv_engine.log.logfile import load_log

HOTSPOT = {"mean": [90.0, 90.0], "sigma": [8.0, 8.0], "weight": 50.0}


def frames_until(ws: Any, pred: Any, limit: int = 400) -> dict[str, Any]:
    """Read frames until `pred(frame)`."""
    for _ in range(limit):
        frame = ws.receive_json()
        assert frame["type"] == "frame", frame
        if pred(frame):
            return frame
    raise AssertionError("no such frame")


def mean_target_distance(frame: dict[str, Any], point: list[float]) -> float:
    covering = [v for v in frame["vehicles"] if v["mode"] == "COVER"]
    return sum(math.dist(v["target"], point) for v in covering) / len(covering)


def test_hotspot_and_station_move_reach_frames_and_log(client: TestClient, tmp_path: Any) -> None:
    run = start(client, speed=1.0, duration_s=600.0)
    rid = run["id"]
    with client.websocket_connect(f"/api/runs/{rid}/stream") as ws:
        before = frames_until(ws, lambda f: f["t_s"] > 0.5 and f["cells"])
        r = client.patch(f"/api/runs/{rid}/params", json={"add_gaussians": [HOTSPOT]})
        assert r.status_code == 200, r.text
        assert r.json()["scenario"]["density"]["kind"] == "gaussian_mixture"
        echoed = frames_until(ws, lambda f: f["n_edits"] >= 1)
        assert echoed["edits"][-1]["edit"]["add_gaussians"][0]["weight"] == 50.0
        assert echoed["density"]["components"][0]["mean"] == [90.0, 90.0]
        after = frames_until(ws, lambda f: f["t_s"] > echoed["t_s"] + 0.3)
        # The centroids (and so the targets) are pulled toward the hotspot by many metres.
        assert mean_target_distance(after, HOTSPOT["mean"]) < mean_target_distance(before, HOTSPOT["mean"]) - 3.0

        r = client.patch(
            f"/api/runs/{rid}/params", json={"stations": [{"id": "base1", "position": [10.0, 50.0], "radius_m": 2.0}]}
        )
        assert r.status_code == 200, r.text
        moved = frames_until(ws, lambda f: f["n_edits"] >= 2)
        base1 = next(s for s in moved["stations"] if s["id"] == "base1")
        assert base1["position"] == [10.0, 50.0] and base1["radius_m"] == 2.0
        rsv1 = next(v for v in moved["vehicles"] if v["id"] == "rsv1")
        assert rsv1["station"] == [10.0, 50.0]
    client.post(f"/api/runs/{rid}/stop")
    wait_status(client, rid, {"stopped"})
    path = tmp_path / "edited.mcap"
    path.write_bytes(client.get(f"/api/runs/{rid}/log.mcap").content)
    log = load_log(path, require_finished=True)
    assert [list(e["edit"]) for e in log.edits] == [["add_gaussians"], ["stations"]]


def test_speed_edit_changes_pacing(client: TestClient) -> None:
    import time

    run = start(client, speed=0.5, duration_s=600.0)
    rid = run["id"]

    def rate(seconds: float) -> float:
        t0, w0 = client.get(f"/api/runs/{rid}").json()["sim_time_s"], time.monotonic()
        time.sleep(seconds)
        return (client.get(f"/api/runs/{rid}").json()["sim_time_s"] - t0) / (time.monotonic() - w0)

    time.sleep(0.3)
    assert rate(1.0) == pytest.approx(0.5, abs=0.15)
    r = client.patch(f"/api/runs/{rid}/params", json={"speed": 2.0})
    assert r.status_code == 200 and r.json()["run"]["speed"] == 2.0
    time.sleep(0.2)
    # 2x real time paced (a loaded machine may fall a little short; 0.5x would be far off).
    assert 1.4 < rate(1.5) < 2.6
    client.post(f"/api/runs/{rid}/stop")


@pytest.mark.parametrize(
    ("edit", "loc"),
    [
        ({"stations": [{"id": "nope", "position": [1.0, 1.0]}]}, ["body", "stations", 0, "id"]),
        ({"stations": [{"id": "base1", "position": [500.0, 1.0]}]}, ["body", "stations", 0, "position"]),
        ({"stations": [{"id": "base1", "radius_m": -1.0}]}, ["body", "stations", 0, "radius_m"]),
        ({"gains": {"guidance": {"nope": 1.0}}}, ["body", "gains", "guidance", "nope"]),
        ({"gains": {"guidance": {"k_q_m_per_s": -1.0}}}, ["body", "gains", "guidance", "k_q_m_per_s"]),
        ({"remove_gaussians": [3]}, ["body", "remove_gaussians"]),
        ({"add_gaussians": [{"mean": [900.0, 900.0], "sigma": [1.0, 1.0], "weight": 1.0}]},
         ["body", "density", "components", 0, "mean"]),
        ({"speed": -1.0}, ["body", "speed"]),
        ({"speed": 1e9}, ["body", "speed"]),
        ({"speed": False}, ["body", "speed"]),
        ({"bogus": 1}, ["body", "bogus"]),
        ({}, ["body"]),
    ],
)  # fmt: skip
def test_invalid_edits_are_422_naming_the_field(
    client: TestClient, edit: dict[str, Any], loc: list[Any], request: pytest.FixtureRequest
) -> None:
    run = start(client, speed=1.0, duration_s=600.0)
    rid = run["id"]
    r = client.patch(f"/api/runs/{rid}/params", json=edit)
    assert r.status_code == 422, r.text
    locs = [d["loc"] for d in r.json()["detail"]]
    assert loc in locs, locs
    # The previous values are kept.
    sc = client.app.state.manager.scenario(rid)  # type: ignore[attr-defined]
    assert sc.stations[0].position == (2.0, 85.0) and sc.density.kind == "uniform"
    client.post(f"/api/runs/{rid}/stop")


def test_density_components_limit_applies_to_edits(tmp_path: Any) -> None:
    from rsv_server_testing import make_settings

    from server.main import create_app

    with TestClient(create_app(make_settings(tmp_path / "d", max_density_components=2))) as c:
        rid = start(c, speed=1.0, duration_s=600.0)["id"]
        g = {"mean": [50.0, 50.0], "sigma": [5.0, 5.0], "weight": 1.0}
        assert c.patch(f"/api/runs/{rid}/params", json={"add_gaussians": [g, g]}).status_code == 200
        r = c.patch(f"/api/runs/{rid}/params", json={"add_gaussians": [g]})
        assert r.status_code == 422
        assert r.json()["detail"][0]["loc"] == ["body", "density", "components"]
        c.post(f"/api/runs/{rid}/stop")


def test_edits_on_ended_runs_are_409(client: TestClient) -> None:
    run = start(client, duration_s=0.5)
    wait_status(client, run["id"], {"finished"})
    assert client.patch(f"/api/runs/{run['id']}/params", json={"speed": 2.0}).status_code == 409
