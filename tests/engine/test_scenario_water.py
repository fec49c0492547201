"""Scenario schema of real waters: regions with holes, clearance, docks' capacity, GeoJSON in lon/lat."""

import math

import numpy as np
import pytest
from pydantic import ValidationError

from rsv_engine.mission.geo import GeoFrame
from rsv_engine.mission.presets import get_preset
from rsv_engine.mission.scenario import RegionSpec, Scenario

SQUARE = [[0.0, 0.0], [100.0, 0.0], [100.0, 100.0], [0.0, 100.0]]
ISLAND = [[40.0, 40.0], [60.0, 40.0], [60.0, 60.0], [40.0, 60.0]]


def lake(**update):
    d = {
        "region": {"exterior": SQUARE, "holes": [ISLAND]},
        "stations": [{"id": "dock", "position": [10.0, 10.0]}],
        "vehicles": [{"id": "b1", "position": [20.0, 20.0], "energy_mv": 4000.0, "station": "dock"}],
    }
    d.update(update)
    return d


def message(data) -> str:
    with pytest.raises(ValidationError) as info:
        Scenario.model_validate(data)
    return info.value.errors()[0]["msg"]


def located(data) -> str:
    """The first error as 'loc: msg' (the field in the loc, the reason in the message)."""
    with pytest.raises(ValidationError) as info:
        Scenario.model_validate(data)
    err = info.value.errors()[0]
    return ".".join(str(p) for p in err["loc"]) + ": " + err["msg"]


def test_plain_vertex_list_still_means_no_holes():
    sc = get_preset("paper")
    assert isinstance(sc.region, list) and sc.holes() == []
    poly = sc.polygon()
    assert poly.area == pytest.approx(1e4) and len(poly.interiors) == 0


def test_region_with_a_hole_is_water_minus_island():
    sc = Scenario.model_validate(lake())
    assert isinstance(sc.region, RegionSpec)
    poly = sc.polygon()
    assert poly.area == pytest.approx(1e4 - 400.0)
    assert len(poly.interiors) == 1
    assert poly.exterior.is_ccw and not poly.interiors[0].is_ccw
    assert not poly.contains(__import__("shapely").Point(50, 50))
    assert Scenario.model_validate_json(sc.model_dump_json()) == sc
    assert sc.clearance_m == 2.0 and sc.d_safe_m == 2.0 and sc.stations[0].capacity == 1


@pytest.mark.parametrize(
    ("data", "prefix"),
    [
        (lake(region={"exterior": SQUARE, "holes": [[[90, 90], [120, 90], [120, 120]]]}), "region.holes.0:"),
        (lake(region={"exterior": SQUARE, "holes": [[[0, 10], [10, 20], [0, 30]]]}), "region.holes.0:"),  # touches
        (lake(region={"exterior": SQUARE, "holes": [ISLAND, [[50, 50], [70, 50], [70, 70], [50, 70]]]}),
         "region.holes.1:"),
        (lake(region={"exterior": SQUARE, "holes": [[[10, 10], [20, 20], [20, 10], [10, 20]]]}), "region.holes.0:"),
        (lake(region={"exterior": [[0, 0], [10, 10], [10, 0], [0, 10]]}), "region.exterior:"),
        (lake(vehicles=[{"id": "b1", "position": [50.0, 50.0], "energy_mv": 4000.0, "station": "dock"}]),
         "vehicles.0.position:"),  # on the island
        (lake(vehicles=[{"id": "b1", "position": [39.0, 50.0], "energy_mv": 4000.0, "station": "dock"}]),
         "vehicles.0.position:"),  # 1 m from the island, clearance 2 m
        (lake(stations=[{"id": "dock", "position": [1.0, 50.0]}]), "stations.0.position:"),  # 1 m from the coast
        (lake(density={"kind": "gaussian_mixture", "components": [{"mean": [50, 50], "sigma": [5, 5], "weight": 1}]}),
         "density.components.0.mean:"),
    ],
)
def test_invalid_waters_name_the_field(data, prefix):
    assert located(data).startswith(prefix)


def test_clearance_and_capacity_ranges():
    assert "capacity" in str(Scenario.model_validate(lake()).model_json_schema()["$defs"]["StationSpec"]["properties"])
    with pytest.raises(ValidationError) as info:
        Scenario.model_validate(lake(stations=[{"id": "dock", "position": [10.0, 10.0], "capacity": 0}]))
    assert info.value.errors()[0]["loc"][:3] == ("stations", 0, "capacity")
    with pytest.raises(ValidationError) as info:
        Scenario.model_validate(lake(clearance_m=-1.0))
    assert info.value.errors()[0]["loc"] == ("clearance_m",)


def test_paper_docks_sit_exactly_at_the_default_clearance():
    d = get_preset("paper").model_dump(mode="json")
    assert min(s["position"][0] for s in d["stations"]) == 2.0
    Scenario.model_validate(d)  # exactly 2 m from the coast: valid
    assert located({**d, "clearance_m": 2.5}).startswith("stations.0.position:")
    Scenario.model_validate({**d, "clearance_m": 0.0})


def _lonlat_square(lon0, lat0, side_m):
    """A side_m x side_m square (approximately) with a square island, as a GeoJSON Polygon."""
    dlat = side_m / 111_320.0
    dlon = dlat / math.cos(math.radians(lat0))
    ext = [[lon0, lat0], [lon0 + dlon, lat0], [lon0 + dlon, lat0 + dlat], [lon0, lat0 + dlat], [lon0, lat0]]
    isl = [[lon0 + f * dlon, lat0 + g * dlat] for f, g in ((0.4, 0.4), (0.4, 0.6), (0.6, 0.6), (0.6, 0.4), (0.4, 0.4))]
    return {"type": "Polygon", "coordinates": [ext, isl]}


def test_geojson_region_is_projected_and_the_origin_recorded():
    gj = _lonlat_square(10.75, 59.9, 1000.0)  # a 1 km harbour near Oslo
    sc = Scenario.model_validate(lake(region=gj, stations=[{"id": "dock", "position": [-400.0, -400.0]}],
                                      vehicles=[{"id": "b1", "position": [-300.0, -300.0], "energy_mv": 4000.0,
                                                 "station": "dock"}]))
    assert sc.geo is not None and sc.geo.projection == "aeqd"
    assert len(sc.holes()) == 1 and len(sc.exterior()) == 4
    poly = sc.polygon()
    assert poly.area == pytest.approx(1e6 * (1 - 0.04), rel=5e-3)
    assert abs(poly.centroid.x) < 5 and abs(poly.centroid.y) < 5  # the frame is centred on the area
    # Back to lon/lat: a 1 km harbour round-trips within 1 cm (1e-7 deg of latitude is 1.1 cm).
    frame = GeoFrame.from_dict(sc.geo)
    back = frame.to_lonlat(np.array(sc.exterior()))
    again = frame.to_xy(back)
    assert np.abs(again - np.array(sc.exterior())).max() < 0.01
    src = np.array(gj["coordinates"][0][:-1])
    err_m = np.abs(back - src) * [111_320.0 * math.cos(math.radians(59.9)), 111_320.0]
    assert err_m.max() < 0.01
    # The stored scenario is in metres and re-validates to itself (no second projection).
    assert Scenario.model_validate_json(sc.model_dump_json()) == sc


def test_geojson_with_a_given_origin_and_tmerc():
    gj = _lonlat_square(-70.0, 41.5, 500.0)
    sc = Scenario.model_validate(lake(region=gj, geo={"lon_deg": -70.0, "lat_deg": 41.5, "projection": "tmerc"},
                                      stations=[{"id": "dock", "position": [50.0, 50.0]}],
                                      vehicles=[{"id": "b1", "position": [60.0, 60.0], "energy_mv": 4000.0,
                                                 "station": "dock"}]))
    assert sc.geo.projection == "tmerc"
    assert np.allclose(sc.exterior()[0], (0.0, 0.0), atol=1e-6)


@pytest.mark.parametrize(
    ("region", "prefix"),
    [
        ({"type": "Polygon", "coordinates": []}, "region.coordinates:"),
        ({"type": "Polygon", "coordinates": [[[200, 0], [201, 0], [201, 1], [200, 0]]]}, "region.coordinates.0:"),
        ({"type": "Polygon", "coordinates": [[[0, 0], [1, 0], [0, 0]]]}, "region.coordinates.0:"),
        ({"type": "Feature", "geometry": {"type": "Point", "coordinates": [0, 0]}}, "region:"),
    ],
)
def test_bad_geojson_names_the_field(region, prefix):
    assert prefix in message(lake(region=region))


def test_export_geojson_round_trips_a_1km_harbour_within_1cm(tmp_path, capsys):
    import json

    from rsv_engine.cli.main import main
    from rsv_engine.mission.geojson import export_geojson
    from rsv_engine.sim.simulation import Simulation

    gj = _lonlat_square(10.75, 59.9, 1000.0)
    data = lake(region=gj, stations=[{"id": "dock", "position": [-400.0, -400.0], "capacity": 2}],
                vehicles=[{"id": "b1", "position": [-300.0, -300.0], "energy_mv": 4000.0, "station": "dock"}])
    sc = Scenario.model_validate(data)
    doc = export_geojson(sc)
    water = doc["features"][0]["geometry"]
    assert water["type"] == "Polygon" and len(water["coordinates"]) == 2
    scale = np.array([111_320.0 * math.cos(math.radians(59.9)), 111_320.0])
    for got, src in zip(water["coordinates"], gj["coordinates"], strict=True):
        got, src = np.array(got), np.array(src)
        # Same vertices (orientation may be normalised to RFC 7946), within 1 cm.
        d = np.hypot(*((got[:-1, None, :] - src[None, :-1, :]) * scale).transpose(2, 0, 1)).min(axis=1)
        assert d.max() < 0.01
    again = Scenario.model_validate({**data, "region": water, "geo": None})
    assert np.abs(np.array(again.exterior()) - np.array(sc.exterior())).max() < 0.01
    dock = next(f for f in doc["features"] if f["id"] == "dock:dock")
    assert dock["properties"]["capacity"] == 2
    # The CLI, from a scenario file and from a run's log (tracks as LineStrings).
    path = tmp_path / "harbour.json"
    path.write_text(sc.model_dump_json(), encoding="utf-8")
    assert main(["export-geojson", str(path), "--out", str(tmp_path / "a.geojson")]) == 0
    assert json.loads((tmp_path / "a.geojson").read_text())["features"][0]["id"] == "water"
    from rsv_engine.log.recorder import McapRecorder

    run = tmp_path / "run"
    run.mkdir()
    short = sc.model_copy(update={"duration_s": 1.0})
    with McapRecorder(run / "run.mcap") as rec:
        Simulation(short, observers=[rec]).run()
    assert main(["export-geojson", str(run)]) == 0
    out = json.loads(capsys.readouterr().out)
    track = next(f for f in out["features"] if f["id"] == "vehicle:b1")["geometry"]
    assert track["type"] == "LineString" and len(track["coordinates"]) > 5
    assert abs(track["coordinates"][0][0] - 10.75) < 0.02


def test_export_geojson_needs_an_origin_for_a_metric_scenario(tmp_path, capsys):
    from rsv_engine.cli.main import main

    path = tmp_path / "paper.json"
    path.write_text(get_preset("paper").model_dump_json(), encoding="utf-8")
    assert main(["export-geojson", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--origin" in err
    assert main(["export-geojson", str(path), "--origin", "10.0,59.0"]) == 0


def test_the_service_names_the_ring_in_the_422_loc():
    from server.api.errors import clean_errors

    bad = lake(region={"exterior": SQUARE, "holes": [ISLAND, [[50, 50], [70, 50], [70, 70], [50, 70]]]})
    with pytest.raises(ValidationError) as info:
        Scenario.model_validate(bad)
    err = clean_errors(info.value.errors(), prefix=("body", "scenario"))[0]
    assert err["loc"] == ["body", "scenario", "region", "holes", 1]
