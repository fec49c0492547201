"""Health, config and presets."""

from __future__ import annotations

import numpy as np
from fastapi.testclient import TestClient

from rsv_engine.control.modes import MARGIN_COLORS, MARGIN_DANGER_MV, MARGIN_WARN_MV, MODE_LABELS, Mode, mode_hex
from rsv_engine.mission.presets import preset_names
from server.viewer import battery_colors, vehicle_color


def test_health(client: TestClient) -> None:
    r = client.get("/api/health")
    assert r.status_code == 200 and r.json()["status"] == "ok"


def test_config_names_limits_and_ports(client: TestClient) -> None:
    body = client.get("/api/config").json()
    assert {"viser_port", "auth_required", "limits", "version"} <= set(body)
    assert body["auth_required"] is False
    assert {"max_vehicles", "max_duration_s", "max_concurrent_runs", "max_ws_clients"} <= set(body["limits"])


def test_config_serves_the_one_definition_of_modes_colours_and_thresholds(client: TestClient) -> None:
    display = client.get("/api/config").json()["display"]
    assert display["modes"] == [m.name for m in Mode]  # a log's mode code indexes this list
    assert set(display["mode_colors"]) == set(display["modes"])
    assert display["mode_colors"]["COVER"] == mode_hex("COVER") and mode_hex("COVER").startswith("#")
    assert len({*display["mode_colors"].values()}) == len(Mode)  # each mode its own colour
    assert display["margin_warn_mv"] == MARGIN_WARN_MV > display["margin_danger_mv"] == MARGIN_DANGER_MV
    assert display["mode_labels"] == MODE_LABELS and set(MODE_LABELS) == set(display["modes"])
    assert display["margin_colors"] == MARGIN_COLORS and set(MARGIN_COLORS) == {"ok", "warn", "danger"}
    # The 3D view draws what the page is told: the same palette and battery colours.
    assert display["vehicle_palette"] == ["#{:02x}{:02x}{:02x}".format(*vehicle_color(i)) for i in range(12)]
    assert "#{:02x}{:02x}{:02x}".format(*battery_colors(np.array([-1.0]))[0]) == MARGIN_COLORS["danger"]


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
