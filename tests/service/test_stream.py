"""WS /api/runs/{id}/stream: frame format, rate, the end message, already-ended runs."""

from __future__ import annotations

import time

from fastapi.testclient import TestClient
from rsv_server_testing import start_run as start
from rsv_server_testing import wait_status

VEHICLE_KEYS = {"id", "x", "y", "psi_b", "psi", "U", "E", "mode", "h_en", "target", "station"}
FRAME_KEYS = {
    "type", "run_id", "status", "t_s", "H", "H0", "vehicles", "cells", "centroids", "stations", "density", "battery",
    "n_events", "events", "n_edits", "edits",
}  # fmt: skip


def test_frames_follow_the_contract_at_about_20_hz(client: TestClient) -> None:
    rid = start(client, speed=1.0, duration_s=600.0)["id"]
    with client.websocket_connect(f"/api/runs/{rid}/stream") as ws:
        first = ws.receive_json()
        t0 = time.monotonic()
        frames = [ws.receive_json() for _ in range(20)]
        rate = 20 / (time.monotonic() - t0)
    client.post(f"/api/runs/{rid}/stop")
    assert FRAME_KEYS <= set(first) and first["run_id"] == rid and first["type"] == "frame"
    last = frames[-1]
    assert len(last["vehicles"]) == 6 and VEHICLE_KEYS <= set(last["vehicles"][0])
    assert last["cells"] and {"id", "rings"} <= set(last["cells"][0])
    assert last["centroids"] and len(last["centroids"][0]["p"]) == 2
    assert last["stations"][0]["id"] == "base1" and last["density"]["kind"] == "uniform"
    assert [f["t_s"] for f in frames] == sorted(f["t_s"] for f in frames)
    assert 12.0 < rate < 30.0, rate
    # H0, the 100 % the pages show H against, is the run's first coverage cost, the same in every frame.
    h0 = {f["H0"] for f in frames}
    assert len(h0) == 1 and next(iter(h0)) > 0, h0
    wait_status(client, rid, {"stopped"})
    series = client.get(f"/api/runs/{rid}/series?max_points=50").json()
    assert series["H0"] == next(iter(h0))


def test_stream_ends_with_the_status(client: TestClient) -> None:
    rid = start(client, speed=1.0, duration_s=600.0)["id"]
    with client.websocket_connect(f"/api/runs/{rid}/stream") as ws:
        ws.receive_json()
        client.post(f"/api/runs/{rid}/stop")
        while (msg := ws.receive_json())["type"] == "frame":
            last = msg
        assert msg == {"type": "end", "run_id": rid, "status": "stopped"}
        assert last["status"] == "stopped"


def test_stream_of_an_ended_run_just_ends(client: TestClient) -> None:
    rid = start(client, duration_s=0.5)["id"]
    wait_status(client, rid, {"finished"})
    with client.websocket_connect(f"/api/runs/{rid}/stream") as ws:
        assert ws.receive_json() == {"type": "end", "run_id": rid, "status": "finished"}


def test_paused_runs_keep_sending_frames(client: TestClient) -> None:
    rid = start(client, speed=1.0, duration_s=600.0)["id"]
    client.post(f"/api/runs/{rid}/pause")
    with client.websocket_connect(f"/api/runs/{rid}/stream") as ws:
        frames = [ws.receive_json() for _ in range(3)]
    assert {f["status"] for f in frames[1:]} == {"paused"}
    client.post(f"/api/runs/{rid}/stop")
