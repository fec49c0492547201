"""Health, config and presets."""

from __future__ import annotations

from fastapi.testclient import TestClient

from rsv_engine.mission.presets import preset_names


def test_health(client: TestClient) -> None:
    r = client.get("/api/health")
    assert r.status_code == 200 and r.json()["status"] == "ok"


def test_config_names_limits_and_ports(client: TestClient) -> None:
    body = client.get("/api/config").json()
    assert {"viser_port", "auth_required", "limits", "version"} <= set(body)
    assert body["auth_required"] is False
    assert {"max_vehicles", "max_duration_s", "max_concurrent_runs", "max_ws_clients"} <= set(body["limits"])


def test_presets_list_and_read(client: TestClient) -> None:
    items = client.get("/api/presets").json()["items"]
    assert [p["name"] for p in items] == preset_names()
    paper = client.get("/api/presets/paper").json()
    assert paper["name"] == "paper" and len(paper["vehicles"]) == 6


def test_unknown_preset_is_404(client: TestClient) -> None:
    assert client.get("/api/presets/nope").status_code == 404


def test_openapi_lists_every_route(client: TestClient) -> None:
    paths = client.get("/openapi.json").json()["paths"]
    for p in ("/api/health", "/api/presets", "/api/runs", "/api/runs/{run_id}", "/api/runs/{run_id}/params"):
        assert p in paths
    assert client.get("/docs").status_code == 200
