"""Configured limits: 422 naming the field, 413 for large bodies, 429 for too many runs, WS clients per run."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from rsv_server_testing import make_settings
from starlette.testclient import WebSocketDenialResponse

from rsv_engine.mission.presets import get_preset, random_fleet
from server.main import create_app


@pytest.fixture
def tight(tmp_path: Path) -> Any:
    settings = make_settings(
        tmp_path / "data",
        max_vehicles=4,
        max_duration_s=100.0,
        max_density_components=1,
        max_polygon_vertices=5,
        max_body_bytes=20_000,
        max_concurrent_runs=2,
        max_ws_clients=2,
        max_speed=10.0,
    )
    with TestClient(create_app(settings)) as c:
        yield c


def scenario(**update: Any) -> dict[str, Any]:
    return {**get_preset("paper").model_dump(mode="json"), "duration_s": 10.0, **update}


def locs(r: Any) -> list[list[Any]]:
    assert r.status_code == 422, r.text
    return [d["loc"] for d in r.json()["detail"]]


def test_vehicles_limit(tight: TestClient) -> None:
    r = tight.post("/api/runs", json={"scenario": scenario()})  # six vehicles, four allowed
    assert ["body", "scenario", "vehicles"] in locs(r)


def test_duration_limit(tight: TestClient) -> None:
    small = random_fleet(3, size_m=100.0).model_dump(mode="json")
    r = tight.post("/api/runs", json={"scenario": {**small, "duration_s": 500.0}})
    assert ["body", "scenario", "duration_s"] in locs(r)
    r = tight.post("/api/runs", json={"scenario": small, "duration_s": 500.0})
    assert ["body", "scenario", "duration_s"] in locs(r)


def test_density_components_limit(tight: TestClient) -> None:
    small = random_fleet(3, size_m=100.0, mixture=True).model_dump(mode="json")
    r = tight.post("/api/runs", json={"scenario": {**small, "duration_s": 10.0}})
    assert ["body", "scenario", "density", "components"] in locs(r)


def test_polygon_vertices_limit(tight: TestClient) -> None:
    small = random_fleet(3, size_m=100.0).model_dump(mode="json")
    hexagon = [[0, 0], [50, -10], [100, 0], [100, 100], [50, 110], [0, 100]]
    r = tight.post("/api/runs", json={"scenario": {**small, "region": hexagon, "duration_s": 10.0}})
    assert ["body", "scenario", "region"] in locs(r)


def test_speed_limit(tight: TestClient) -> None:
    small = random_fleet(3, size_m=100.0).model_dump(mode="json")
    r = tight.post("/api/runs", json={"scenario": {**small, "duration_s": 10.0}, "speed": 11.0})
    assert ["body", "speed"] in locs(r)


@pytest.mark.parametrize(
    ("body", "loc"),
    [
        ({"preset": "nope"}, ["body", "preset"]),
        ({}, ["body"]),
        ({"preset": "paper", "scenario": scenario()}, ["body"]),
        ({"preset": "paper", "mode": "fast"}, ["body", "mode"]),
        ({"preset": "paper", "speed": -1}, ["body", "speed"]),
        ({"preset": "paper", "speed": "fast"}, ["body", "speed"]),
        ({"preset": "paper", "duration_s": 0}, ["body", "duration_s"]),
        ({"preset": "paper", "extra": 1}, ["body", "extra"]),
        ({"scenario": scenario(vehicles=[])}, ["body", "scenario", "vehicles"]),
        ({"scenario": scenario(dt_s=True)}, ["body", "scenario", "dt_s"]),
        ({"scenario": scenario(region=[[0, 0], [100, 100], [100, 0], [0, 100]])}, ["body", "scenario", "region"]),
    ],
)
def test_invalid_fields_are_422_naming_them(client: TestClient, body: dict[str, Any], loc: list[Any]) -> None:
    r = client.post("/api/runs", json=body)
    assert loc in locs(r)


def test_vehicle_outside_region_names_the_vehicle(client: TestClient) -> None:
    sc = scenario()
    sc["vehicles"][2]["position"] = [500.0, 500.0]
    assert ["body", "scenario", "vehicles", 2, "position"] in locs(client.post("/api/runs", json={"scenario": sc}))


def test_body_size_is_413(tight: TestClient) -> None:
    r = tight.post("/api/runs", json={"scenario": scenario(name="x" * 30_000)})
    assert r.status_code == 413 and "detail" in r.json()

    def chunks() -> Any:  # no Content-Length: the stream is counted
        for _ in range(30):
            yield b" " * 1000

    r = tight.post("/api/runs", content=chunks(), headers={"content-type": "application/json"})
    assert r.status_code == 413


def test_concurrent_runs_is_429(tight: TestClient) -> None:
    small = random_fleet(3, size_m=100.0).model_dump(mode="json")
    body = {"scenario": {**small, "duration_s": 100.0}, "speed": 1.0}
    ids = [tight.post("/api/runs", json=body).json()["id"] for _ in range(2)]
    r = tight.post("/api/runs", json=body)
    assert r.status_code == 429 and "Retry-After" in r.headers
    tight.post(f"/api/runs/{ids[0]}/stop")
    assert tight.post("/api/runs", json=body).status_code == 201


def test_stream_clients_per_run(tight: TestClient) -> None:
    small = random_fleet(3, size_m=100.0).model_dump(mode="json")
    rid = tight.post("/api/runs", json={"scenario": {**small, "duration_s": 100.0}, "speed": 1.0}).json()["id"]
    with tight.websocket_connect(f"/api/runs/{rid}/stream") as a, tight.websocket_connect(f"/api/runs/{rid}/stream"):
        assert a.receive_json()["type"] == "frame"
        with pytest.raises(WebSocketDenialResponse) as info:
            with tight.websocket_connect(f"/api/runs/{rid}/stream"):
                pass
        assert info.value.status_code == 429
    tight.post(f"/api/runs/{rid}/stop")
