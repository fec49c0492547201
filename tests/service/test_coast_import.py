"""POST /api/coast/import: a coastline file from the browser becomes a water region."""

from __future__ import annotations

import base64
import json

import shapely
from fastapi.testclient import TestClient
from shapely.geometry import Polygon

LON0, LAT0 = 10.70, 59.88
BBOX = [LON0, LAT0, LON0 + 0.01, LAT0 + 0.005]


def _land() -> dict:
    island = shapely.box(LON0 + 0.004, LAT0 + 0.002, LON0 + 0.006, LAT0 + 0.003)
    shore = shapely.box(LON0 - 0.01, LAT0 - 0.01, LON0 + 0.02, LAT0 + 0.001)
    return {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {}, "geometry": shapely.geometry.mapping(g)} for g in (island, shore)]}


def test_upload_gives_water_with_the_island_as_a_hole(client: TestClient) -> None:
    data = base64.b64encode(json.dumps(_land()).encode()).decode()
    r = client.post("/api/coast/import", json={"filename": "harbour.geojson", "data_base64": data, "bbox": BBOX})
    assert r.status_code == 200, r.text
    out = r.json()
    water = Polygon(out["region"]["exterior"], out["region"]["holes"])
    assert water.is_valid and len(out["region"]["holes"]) == 1
    assert 0.9 * out["water_m2"] < water.area <= out["water_m2"] + 5e-4 * water.length  # vertices to 1 mm
    assert out["geo"]["lon_deg"] == round(LON0 + 0.005, 7)
    # The scenario check accepts the region with a dock and a boat in the water.
    p = list(water.representative_point().coords[0])
    sc = {"region": out["region"], "geo": out["geo"], "stations": [{"id": "d", "position": p}],
          "vehicles": [{"id": "b", "position": p, "station": "d", "energy_mv": 4000.0}]}
    assert client.post("/api/scenarios/check", json={"scenario": sc}).status_code == 200


def test_upload_errors_name_the_field(client: TestClient) -> None:
    r = client.post("/api/coast/import", json={"filename": "x.txt", "data_base64": "AAAA", "bbox": BBOX})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "filename"]
    r = client.post("/api/coast/import", json={"filename": "x.geojson", "data_base64": "@@@@", "bbox": BBOX})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "data_base64"]
    junk = base64.b64encode(b"not a map").decode()
    r = client.post("/api/coast/import", json={"filename": "x.geojson", "data_base64": junk, "bbox": BBOX})
    assert r.status_code == 422 and "cannot read" in r.text
    land = base64.b64encode(json.dumps(_land()).encode()).decode()
    r = client.post("/api/coast/import", json={"filename": "x.geojson", "data_base64": land, "bbox": [1, 1, 0, 2]})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "bbox"]
