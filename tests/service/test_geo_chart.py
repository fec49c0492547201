"""GET /api/geo/chart (the page's web-mercator chart of a plan's frame) and the basemap settings."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient
from pyproj import Transformer

from rsv_engine.mission.geo import GeoFrame
from server.api.routes.geo import _terms
from server.core.config import Settings
from server.main import create_app


@pytest.mark.parametrize("projection", ["aeqd", "tmerc"])
def test_chart_agrees_with_pyproj(client: TestClient, projection: str) -> None:
    """The polynomials the page draws with put local metres where pyproj puts them on web mercator (checked
    here on points the fit never saw), and back; the error the server reports bounds what is measured."""
    lon0, lat0, box = 10.75, 59.9, (-1800.0, -900.0, 2200.0, 1300.0)
    r = client.get("/api/geo/chart", params={"lon_deg": lon0, "lat_deg": lat0, "projection": projection,
                                             "bbox": ",".join(map(str, box))})
    assert r.status_code == 200, r.text
    c = r.json()
    rng = np.random.default_rng(1)
    xy = np.column_stack([rng.uniform(box[0], box[2], 200), rng.uniform(box[1], box[3], 200)])
    lonlat = GeoFrame(lon0, lat0, projection).to_lonlat(xy)  # type: ignore[arg-type]
    merc = np.column_stack(Transformer.from_crs("EPSG:4326", "EPSG:3857", always_xy=True).transform(*lonlat.T))
    u = (xy - c["local_center"]) / c["local_scale_m"]
    fit = np.array(c["merc_center"]) + c["merc_scale_m"] * (_terms(u[:, 0], u[:, 1]) @ np.array(c["forward"]).T)
    err_m = np.hypot(*(fit - merc).T).max() * np.cos(np.radians(lat0))  # web-mercator metres -> true metres
    assert err_m < 1e-3 and err_m <= c["max_error_m"] * 1.5 + 1e-9
    w = (merc - c["merc_center"]) / c["merc_scale_m"]
    back = np.array(c["local_center"]) + c["local_scale_m"] * (_terms(w[:, 0], w[:, 1]) @ np.array(c["inverse"]).T)
    assert np.hypot(*(back - xy).T).max() < 1e-3
    assert c["scale_factor"] == pytest.approx(1 / np.cos(np.radians(lat0)))


def test_chart_refuses_bad_input(client: TestClient) -> None:
    r = client.get("/api/geo/chart", params={"lon_deg": 10, "lat_deg": 60, "bbox": "1,2,3"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "bbox"]
    r = client.get("/api/geo/chart", params={"lon_deg": 10, "lat_deg": 89, "bbox": "0,0,1,1"})
    assert r.status_code == 422 and "lat_deg" in r.text


def test_basemap_settings_reach_the_page(settings: Settings) -> None:
    """OpenStreetMap's standard tiles by default; RSV_BASEMAP_URL=none turns the basemap off."""
    with TestClient(create_app(settings)) as c:
        cfg = c.get("/api/config").json()
    assert cfg["basemap_url"] == "https://tile.openstreetmap.org/{z}/{x}/{y}.png"
    assert "OpenStreetMap" in cfg["basemap_attribution"]
    with TestClient(create_app(settings.model_copy(update={"basemap_url": "none"}))) as c:
        assert c.get("/api/config").json()["basemap_url"] is None
