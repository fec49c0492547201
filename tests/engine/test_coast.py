"""Coastlines from real data: GIS files (pyogrio/GDAL) -> water regions, simplified inside the real water."""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np
import pyogrio
import pyogrio.tests
import pytest
import shapely
from shapely.geometry import Point, Polygon

from rsv_engine.mission.geo import GeoFrame
from rsv_engine.mission.scenario import Scenario
from rsv_engine.world.coast import CoastError, import_coast, read_polygons, water_region

FIXTURES = Path(os.path.dirname(pyogrio.tests.__file__)) / "fixtures"
NATURAL_EARTH = FIXTURES / "naturalearth_lowres" / "naturalearth_lowres.shp"

LON0, LAT0 = 10.70, 59.88  # a box of ~1.1 km x 1.1 km
BBOX = (LON0, LAT0, LON0 + 0.02, LAT0 + 0.01)


def _wiggly_land() -> list[Polygon]:
    """A ragged mainland along the south of the box (4000 vertices), a big island, a 4 m2 rock (lon/lat)."""
    t = np.linspace(0.0, 1.0, 4000)
    lon = LON0 - 0.005 + 0.03 * t
    lat = LAT0 + 0.002 + 0.0006 * np.sin(t * 90) + 0.0003 * np.sin(t * 517)
    mainland = Polygon(np.column_stack([np.r_[lon, lon[-1], lon[0]], np.r_[lat, LAT0 - 0.01, LAT0 - 0.01]]))
    a = np.linspace(0, 2 * np.pi, 300, endpoint=False)
    island = Polygon(np.column_stack([LON0 + 0.01 + 0.002 * np.cos(a) * (1 + 0.1 * np.sin(7 * a)),
                                      LAT0 + 0.0065 + 0.001 * np.sin(a)]))
    rock = Point(LON0 + 0.004, LAT0 + 0.008).buffer(0.00002)  # ~ 2 m across
    return [mainland, island, rock]


def _real_water(land: list[Polygon], result_geo: dict) -> shapely.Geometry:
    frame = GeoFrame.from_dict(result_geo)
    area = shapely.transform(shapely.segmentize(shapely.box(*BBOX), 0.0005), frame.to_xy)
    local = shapely.union_all([shapely.transform(shapely.segmentize(g, 0.0005), frame.to_xy) for g in land])
    return area.difference(local)


def test_conservative_simplification_stays_in_the_real_water() -> None:
    """4300 vertices to at most 300: islands become holes, the rock is dropped, and the simplified water lies
    inside the real water (measured: no area and no vertex outside it), losing only a thin strip."""
    land = _wiggly_land()
    r = water_region(land, BBOX, kind="land", min_area_m2=50.0, max_vertices=300)
    assert r.n_vertices <= 300 and r.tolerance_m > 0
    assert len(r.region["holes"]) == 1 and r.dropped_islands == 1  # the island kept, the rock dropped
    real = _real_water(land, r.geo)
    simplified = Polygon(r.region["exterior"], r.region["holes"])
    assert simplified.is_valid
    # None of it on land but the dropped rock (up to the 1 mm rounding of the output).
    rock = shapely.transform(land[2], GeoFrame.from_dict(r.geo).to_xy)
    assert abs(simplified.difference(real).area - rock.area) < 1e-3 * rock.area + 1e-3
    real_but_rock = real.union(rock)
    assert simplified.difference(real_but_rock).area < 1e-6 * simplified.area
    worst = max(real_but_rock.exterior.distance(Point(p)) if not real_but_rock.contains(Point(p)) else 0.0
                for ring in [r.region["exterior"], *r.region["holes"]] for p in ring)
    assert worst < 2e-3  # vertices rounded to 1 mm
    assert 0 < r.lost_m2 < 0.05 * r.water_m2
    # The region plans and runs (a short run: boats on both sides of the island, one dock).
    inner = simplified.buffer(-20.0)
    ring = inner.exterior if inner.geom_type == "Polygon" else None
    pts = [ring.interpolate(f, normalized=True) for f in (0.1, 0.4, 0.7)] if ring is not None else []
    pts = [list(p.coords[0]) for p in (pts or [simplified.representative_point()] * 3)]
    sc = Scenario.model_validate({
        "region": r.region, "geo": r.geo, "duration_s": 3.0,
        "stations": [{"id": "d", "position": pts[0]}],
        "vehicles": [{"id": f"b{k}", "position": p, "station": "d", "energy_mv": 4000.0} for k, p in enumerate(pts)],
    })
    assert sc.n_region_vertices() == r.n_vertices
    from rsv_engine.sim.simulation import Simulation

    summary = Simulation(sc).run()
    assert summary["invariants"]["max_outside_m"] <= 1e-6 if "invariants" in summary else summary


@pytest.mark.parametrize("fmt", ["GeoJSON", "GPKG", "ESRI Shapefile", "KML"])
def test_every_format_gives_the_same_water(tmp_path: Path, fmt: str) -> None:
    """The land written as GeoJSON, GeoPackage, a zipped Shapefile and KML reads back to the same water."""
    land = _wiggly_land()
    ext = {"GeoJSON": "geojson", "GPKG": "gpkg", "ESRI Shapefile": "shp", "KML": "kml"}[fmt]
    path = tmp_path / f"land.{ext}"
    wkb = np.array(shapely.to_wkb(shapely.geometry.MultiPolygon(land) if fmt == "ESRI Shapefile" else land,
                                  output_dimension=2), dtype=object)
    if wkb.ndim == 0:
        wkb = wkb.reshape(1)
    pyogrio.raw.write(path, wkb, [], [], driver=fmt, crs="EPSG:4326", geometry_type="MultiPolygon"
                      if fmt == "ESRI Shapefile" else "Polygon")
    if fmt == "ESRI Shapefile":
        z = tmp_path / "land.zip"
        with zipfile.ZipFile(z, "w") as zf:
            for f in tmp_path.glob("land.*"):
                if f.suffix != ".zip":
                    zf.write(f, f.name)
        path = z
    r = import_coast(path, BBOX, min_area_m2=50.0, max_vertices=300)
    ref = water_region(land, BBOX, min_area_m2=50.0, max_vertices=300)
    assert abs(r.kept_m2 - ref.kept_m2) < 1e-4 * ref.kept_m2
    assert len(r.region["holes"]) == len(ref.region["holes"]) == 1


def test_natural_earth_coast_of_denmark() -> None:
    """Natural Earth's low-resolution countries (a pyogrio test fixture, a Shapefile in its own CRS): the water
    around Zealand and Funen, the islands holes, the region inside the real water."""
    bbox = (9.0, 54.5, 13.0, 57.0)
    land = read_polygons(NATURAL_EARTH, bbox=bbox)
    r = water_region(land, bbox, min_area_m2=1e6, max_vertices=40)
    assert r.n_vertices <= 40 and r.region["holes"]  # Zealand at least
    real = Polygon(r.region["exterior"], r.region["holes"])
    frame = GeoFrame.from_dict(r.geo)
    local_land = shapely.union_all([shapely.transform(shapely.segmentize(g, 0.0005), frame.to_xy) for g in land])
    # No land in the water but the islands dropped for being under 1 km2 each.
    assert real.intersection(local_land).area < r.dropped_islands * 1e6 + 1e-6 * real.area
    assert 1e9 < r.kept_m2 <= r.water_m2


def test_errors_say_what_is_wrong(tmp_path: Path) -> None:
    with pytest.raises(CoastError, match="no such file"):
        read_polygons(tmp_path / "missing.gpkg")
    (tmp_path / "junk.geojson").write_text("not json")
    with pytest.raises(CoastError, match="cannot read"):
        read_polygons(tmp_path / "junk.geojson")
    with pytest.raises(CoastError, match="bbox"):
        water_region(_wiggly_land(), (1.0, 1.0, 0.0, 2.0))
    with pytest.raises(CoastError, match="no water"):
        water_region([shapely.box(LON0 - 1, LAT0 - 1, LON0 + 1, LAT0 + 1)], BBOX)


def test_cli_import_coast(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`rsv import-coast FILE --bbox ... --base PRESET`: a scenario on the new water; bad input: one line, exit 2."""
    import json

    from rsv_engine.cli.main import main

    out = tmp_path / "water.json"
    assert main(["import-coast", str(NATURAL_EARTH), "--bbox", "9,54.5,13,57", "--min-area-m2", "1e6",
                 "--max-vertices", "60", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert set(doc) == {"region", "geo"} and doc["region"]["holes"]
    assert "vertices" in capsys.readouterr().err
    assert main(["import-coast", str(NATURAL_EARTH), "--bbox", "9,54.5,13"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--bbox" in err[0]
    assert main(["import-coast", str(tmp_path / "none.gpkg"), "--bbox", "9,54.5,13,57"]) == 2
    # A base whose docks are not in the new water is refused, naming why.
    assert main(["import-coast", str(NATURAL_EARTH), "--bbox", "9,54.5,13,57", "--base", "paper"]) == 2
    assert "--base" in capsys.readouterr().err
