"""Saved plans (/api/scenarios), run names/sources/search, the run's scenario with its edits, plan warnings."""

from __future__ import annotations

import sqlite3
from typing import Any

from fastapi.testclient import TestClient
from rsv_server_testing import UNKNOWN_ID, start_run, wait_status

from rsv_engine.mission.presets import get_preset
from server.main import create_app


def _paper() -> dict[str, Any]:
    return get_preset("paper").model_dump(mode="json")


def test_plan_crud_and_run_from_plan(client: TestClient) -> None:
    """Create, list/search, read, replace, run (live and batch), delete; 422 and 404 name the problem."""
    sc = _paper()
    r = client.post("/api/scenarios", json={"name": "harbour A", "scenario": sc})
    assert r.status_code == 201, r.text
    plan = r.json()
    assert r.headers["Location"] == f"/api/scenarios/{plan['id']}"
    assert plan["scenario"]["region"] == sc["region"] and plan["n_vehicles"] == 6 and plan["warnings"] == []
    client.post("/api/scenarios", json={"name": "other", "scenario": sc})
    listed = client.get("/api/scenarios", params={"search": "harb"}).json()
    assert listed["total"] == 1 and listed["items"][0]["id"] == plan["id"] and "scenario" not in listed["items"][0]
    assert client.get("/api/scenarios").json()["total"] == 2

    # Replace the scenario: a boat below its return threshold is a plan-time warning located at the boat.
    sc2 = {**sc, "vehicles": [dict(v) for v in sc["vehicles"]]}
    sc2["vehicles"][2]["energy_mv"] = 3100.0
    r = client.put(f"/api/scenarios/{plan['id']}", json={"name": "harbour B", "scenario": sc2})
    assert r.status_code == 200, r.text
    updated = r.json()
    assert updated["name"] == "harbour B" and updated["updated"] >= plan["updated"]
    assert [w["loc"] for w in updated["warnings"]] == [["vehicles", 2]]
    assert updated["warnings"][0]["level"] == "danger" and "h_en(0)" in updated["warnings"][0]["msg"]

    # Invalid scenario: 422 naming the field; nothing changed.
    bad = {**sc, "vehicles": [{**sc["vehicles"][0], "energy_mv": 9999.0}, *sc["vehicles"][1:]]}
    r = client.put(f"/api/scenarios/{plan['id']}", json={"scenario": bad})
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"] == ["body", "scenario", "vehicles", 0, "energy_mv"]
    assert client.get(f"/api/scenarios/{plan['id']}").json()["name"] == "harbour B"

    # Run it as batch: refused while a boat starts below its reserve (the finding at its field), run when
    # allowed; the run is named after the plan and says where it came from.
    r = client.post("/api/runs", json={"plan": plan["id"], "mode": "batch", "duration_s": 2.0})
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"] == ["body", "scenario", "vehicles", 2, "energy_mv"]
    r = client.post("/api/runs", json={"plan": plan["id"], "mode": "batch", "duration_s": 2.0,
                                       "allow_infeasible": True})
    assert r.status_code == 201, r.text
    run = r.json()
    assert run["name"] == "harbour B" and run["source"] == f"plan:{plan['id']}" and run["source_name"] == "harbour B"
    wait_status(client, run["id"], {"finished"})
    r = client.post("/api/runs", json={"plan": UNKNOWN_ID, "mode": "batch"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "plan"]

    # GeoJSON export: the water polygon, docks and boats, and the scenario for a lossless re-upload.
    gj = client.get(f"/api/scenarios/{plan['id']}/geojson").json()
    kinds = [f["properties"]["kind"] for f in gj["features"]]
    assert kinds.count("water") == 1 and kinds.count("dock") == 6 and kinds.count("boat") == 6
    ring = gj["features"][0]["geometry"]["coordinates"][0]
    assert ring[0] == ring[-1] and gj["scenario"]["vehicles"][2]["energy_mv"] == 3100.0

    assert client.delete(f"/api/scenarios/{plan['id']}").status_code == 204
    assert client.get(f"/api/scenarios/{plan['id']}").status_code == 404
    assert client.delete(f"/api/scenarios/{plan['id']}").status_code == 404
    assert client.get("/api/scenarios/not-an-id").status_code == 404
    # The run outlives its plan.
    assert client.get(f"/api/runs/{run['id']}").json()["source_name"] == "(deleted plan)"


def test_check_and_schema(client: TestClient) -> None:
    """POST /check gives warnings without saving (far dock: out of range); the schema carries ranges."""
    sc = _paper()
    sc["battery"] = {**sc["battery"], "e_max_mv": 3560.0}  # 36 mV usable: 90 m of range
    sc["vehicles"] = [{**v, "energy_mv": 3560.0} for v in sc["vehicles"]]
    r = client.post("/api/scenarios/check", json={"scenario": sc})
    assert r.status_code == 200, r.text
    locs = [w["loc"] for w in r.json()["warnings"]]
    assert ["stations", 0] in locs, r.json()
    assert client.get("/api/scenarios").json()["total"] == 0
    schema = client.get("/api/scenarios/schema").json()
    k3 = schema["$defs"]["DifferentiatorGains"]["properties"]["k3"]
    assert k3["exclusiveMinimum"] == 2 and k3["default"] == 2.5


def test_run_detail_scenario_edits_rename_search(client: TestClient) -> None:
    """Detail carries the submitted scenario and every edit; /scenario applies them; names are editable."""
    run = start_run(client, speed=1.0, duration_s=60.0)
    rid = run["id"]
    assert run["source"] == "preset:paper" and run["source_name"] == "paper"
    r = client.patch(f"/api/runs/{rid}/params", json={"gains": {"guidance": {"k_q_m_per_s": 1.7}}})
    assert r.status_code == 200, r.text
    r = client.patch(f"/api/runs/{rid}/params", json={"stations": [{"id": "base1", "radius_m": 2.5}]})
    assert r.status_code == 200, r.text

    def applied() -> bool:
        return len(client.get(f"/api/runs/{rid}").json()["edits"]) == 2

    from rsv_server_testing import wait_for

    wait_for(applied, 15, what="both edits applied")
    client.post(f"/api/runs/{rid}/stop")
    detail = wait_status(client, rid, {"stopped"})
    assert detail["scenario"]["gains"]["guidance"]["k_q_m_per_s"] == 1.0  # as submitted
    assert [e["edit"] for e in detail["edits"]] == [
        {"gains": {"guidance": {"k_q_m_per_s": 1.7}}},
        {"stations": [{"id": "base1", "radius_m": 2.5}]},
    ]
    current = client.get(f"/api/runs/{rid}/scenario").json()
    assert current["gains"]["guidance"]["k_q_m_per_s"] == 1.7 and current["stations"][0]["radius_m"] == 2.5

    # Run again from it: the new run says so.
    r = client.post("/api/runs", json={"scenario": current, "mode": "batch", "duration_s": 1.0, "source": f"run:{rid}"})
    assert r.status_code == 201 and r.json()["source_name"] == "paper", r.text

    r = client.patch(f"/api/runs/{rid}", json={"name": "  windy morning  "})
    assert r.status_code == 200 and r.json()["name"] == "windy morning"
    assert client.patch(f"/api/runs/{rid}", json={"name": ""}).status_code == 422
    assert client.patch(f"/api/runs/{UNKNOWN_ID}", json={"name": "x"}).status_code == 404
    found = client.get("/api/runs", params={"search": "windy"}).json()
    assert found["total"] == 1 and found["items"][0]["id"] == rid
    assert client.get("/api/runs", params={"search": rid[:10]}).json()["total"] == 1
    assert client.get("/api/runs", params={"search": "100%_"}).json()["total"] == 0
    assert client.get("/api/runs", params={"status": "stopped", "search": "windy"}).json()["total"] == 1
    assert client.get("/api/runs", params={"status": "failed", "search": "windy"}).json()["total"] == 0


def test_registry_from_an_older_version_gains_the_new_columns(settings: Any) -> None:
    """A runs.sqlite3 without the source/edits columns opens, and its runs read back (no source, no edits)."""
    path = settings.registry_path
    path.parent.mkdir(parents=True, exist_ok=True)
    db = sqlite3.connect(path)
    db.executescript(
        "CREATE TABLE runs (id TEXT PRIMARY KEY, mode TEXT NOT NULL, status TEXT NOT NULL, name TEXT NOT NULL,"
        " created TEXT NOT NULL, updated TEXT NOT NULL, speed REAL NOT NULL, sim_time_s REAL NOT NULL DEFAULT 0,"
        " duration_s REAL NOT NULL, scenario TEXT NOT NULL, error TEXT, summary TEXT, metrics TEXT, events TEXT,"
        " n_events INTEGER NOT NULL DEFAULT 0, n_edits INTEGER NOT NULL DEFAULT 0);"
    )
    import json

    db.execute(
        "INSERT INTO runs (id, mode, status, name, created, updated, speed, duration_s, scenario) VALUES"
        " (?, 'batch', 'finished', 'old', '2026-01-01T00:00:00+00:00', '2026-01-01T00:00:00+00:00', 1, 5, ?)",
        (UNKNOWN_ID, json.dumps(_paper())),
    )
    db.commit()
    db.close()
    with TestClient(create_app(settings)) as c:
        d = c.get(f"/api/runs/{UNKNOWN_ID}").json()
        assert d["name"] == "old" and d["source"] is None and d["edits"] == [] and d["scenario"]["name"] == "paper"


def test_geojson_import_and_export_round_trip(client: TestClient) -> None:
    """GeoJSON in lon/lat (water with an island, a dock, a boat) becomes a scenario in local metres with a
    geographic origin; saved and exported again, the coordinates come back in lon/lat."""
    lon0, lat0, d = 10.0, 59.9, 0.001  # ~56 m east-west, ~111 m north-south per 0.001 deg
    ring = [[lon0, lat0], [lon0 + d, lat0], [lon0 + d, lat0 + d], [lon0, lat0 + d], [lon0, lat0]]
    hole = [[lon0 + 0.4 * d, lat0 + 0.4 * d], [lon0 + 0.6 * d, lat0 + 0.4 * d], [lon0 + 0.5 * d, lat0 + 0.6 * d],
            [lon0 + 0.4 * d, lat0 + 0.4 * d]]  # fmt: skip
    doc = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {}, "geometry": {"type": "Polygon", "coordinates": [ring, hole]}},
        {"type": "Feature", "properties": {"kind": "dock", "id": "quay"},
         "geometry": {"type": "Point", "coordinates": [lon0 + 0.1 * d, lat0 + 0.1 * d]}},
        {"type": "Feature", "properties": {"kind": "boat", "id": "b1", "station": "quay"},
         "geometry": {"type": "Point", "coordinates": [lon0 + 0.2 * d, lat0 + 0.8 * d]}},
    ]}  # fmt: skip
    r = client.post("/api/scenarios/geojson", json={"geojson": doc, "name": "fjord"})
    assert r.status_code == 200, r.text
    sc = r.json()["scenario"]
    assert sc["name"] == "fjord" and sc["geo"]["lon_deg"] == round(lon0 + d / 2, 7)
    ext = sc["region"]["exterior"]
    width = max(p[0] for p in ext) - min(p[0] for p in ext)
    height = max(p[1] for p in ext) - min(p[1] for p in ext)
    assert abs(width - 55.8) < 1.0 and abs(height - 111.3) < 1.0  # metres at 59.9 deg N
    assert len(sc["region"]["holes"]) == 1 and [v["id"] for v in sc["vehicles"]] == ["b1"]
    plan = client.post("/api/scenarios", json={"name": "fjord", "scenario": sc}).json()
    gj = client.get(f"/api/scenarios/{plan['id']}/geojson").json()
    assert gj["properties"]["crs"] == "EPSG:4326"
    dock = next(f for f in gj["features"] if f["properties"]["kind"] == "dock")
    assert abs(dock["geometry"]["coordinates"][0] - (lon0 + 0.1 * d)) < 1e-6
    assert abs(dock["geometry"]["coordinates"][1] - (lat0 + 0.1 * d)) < 1e-6
    # Not a polygon: 422 naming the document.
    r = client.post("/api/scenarios/geojson", json={"geojson": {"type": "FeatureCollection", "features": []}})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][:2] == ["body", "geojson"]
