"""A scenario as GeoJSON and back: the one module that converts between scenarios and GeoJSON.

Out: `export_geojson` (lon/lat, RFC 7946 ring orientation, optional vehicle tracks from a run log, for GIS
tools) and `scenario_to_geojson` (the plan download: lon/lat when the scenario has an origin, else local
metres, with the full scenario embedded so that re-uploading it gives the same plan). In:
`geojson_to_scenario` (a water polygon, docks and boats as Points, in lon/lat).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from rsv_engine.mission.geo import GeoFrame
from rsv_engine.mission.scenario import Scenario

__all__ = ["GeoJSONError", "export_geojson", "geojson_to_scenario", "scenario_to_geojson"]

FloatArray = npt.NDArray[np.float64]
Transform = Callable[[float, float], tuple[float, float]]
LONLAT_DIGITS = 9  # 1e-9 deg is ~0.1 mm: the round trip stays far below 1 cm


def _ring(frame: GeoFrame, ring: list[tuple[float, float]], *, ccw: bool) -> list[list[float]]:
    ll = np.round(frame.to_lonlat(np.asarray(ring, dtype=float)), LONLAT_DIGITS)
    area2 = float(np.sum(ll[:, 0] * np.roll(ll[:, 1], -1) - np.roll(ll[:, 0], -1) * ll[:, 1]))
    if (area2 > 0) != ccw:  # RFC 7946: exterior counter-clockwise, holes clockwise
        ll = ll[::-1]
    return [*ll.tolist(), ll[0].tolist()]


def export_geojson(
    scenario: Scenario, *, frame: GeoFrame | None = None, tracks: dict[str, FloatArray] | None = None,
) -> dict[str, Any]:
    """A FeatureCollection: the water (Polygon with the islands as holes), each dock (Point), and each
    vehicle's track (LineString, from `tracks` {id: (K, 2) positions in m}) or start position (Point).

    `frame` defaults to the scenario's recorded origin (`scenario.geo`); a scenario drawn in metres needs one.
    """
    if frame is None:
        if scenario.geo is None:
            raise ValueError("the scenario has no geographic origin (geo); give one")
        frame = GeoFrame.from_dict(scenario.geo)
    feats: list[dict[str, Any]] = [{
        "type": "Feature", "id": "water",
        "properties": {"kind": "water", "name": scenario.name, "clearance_m": scenario.clearance_m},
        "geometry": {"type": "Polygon", "coordinates": [
            _ring(frame, scenario.exterior(), ccw=True), *(_ring(frame, h, ccw=False) for h in scenario.holes())]},
    }]
    for s in scenario.stations:
        lon, lat = np.round(frame.to_lonlat(np.array([s.position]))[0], LONLAT_DIGITS)
        feats.append({"type": "Feature", "id": f"dock:{s.id}",
                      "properties": {"kind": "dock", "id": s.id, "radius_m": s.radius_m, "capacity": s.capacity},
                      "geometry": {"type": "Point", "coordinates": [float(lon), float(lat)]}})
    for v in scenario.vehicles:
        track = None if tracks is None else tracks.get(v.id)
        if track is not None and len(track) >= 2:
            ok = np.isfinite(track).all(axis=1)
            ll = np.round(frame.to_lonlat(track[ok]), LONLAT_DIGITS)
            geom: dict[str, Any] = {"type": "LineString", "coordinates": ll.tolist()}
        else:
            lon, lat = np.round(frame.to_lonlat(np.array([v.position]))[0], LONLAT_DIGITS)
            geom = {"type": "Point", "coordinates": [float(lon), float(lat)]}
        feats.append({"type": "Feature", "id": f"vehicle:{v.id}",
                      "properties": {"kind": "track" if geom["type"] == "LineString" else "vehicle", "id": v.id,
                                     "station": v.station}, "geometry": geom})
    return {"type": "FeatureCollection", "features": feats,
            "properties": {"origin": frame.origin_dict()}}




def _to_lonlat(scenario: Scenario) -> Transform | None:
    """Local metres -> lon/lat of the scenario's geographic origin (None without one)."""
    if scenario.geo is None:
        return None
    frame = GeoFrame.from_dict(scenario.geo)

    def to(x: float, y: float) -> tuple[float, float]:
        lon, lat = frame.to_lonlat(np.array([(x, y)]))[0]
        return float(lon), float(lat)

    return to


def scenario_to_geojson(scenario: Scenario) -> dict[str, Any]:
    """A FeatureCollection: one Polygon "water" (exterior + islands as holes), Points "dock" and "boat".

    Coordinates are lon/lat (RFC 7946) when the scenario has a geographic origin, else local metres; the
    collection's `properties.crs` says which ("EPSG:4326" or "local-metres"), and its `scenario` member is the
    full scenario, so uploading the file back gives the same plan.
    """
    to = _to_lonlat(scenario)

    def pt(p: tuple[float, float] | list[float]) -> list[float]:
        x, y = float(p[0]), float(p[1])
        return list(to(x, y)) if to is not None else [x, y]

    def ring(points: list[tuple[float, float]]) -> list[list[float]]:
        out = [pt(p) for p in points]
        return out + [out[0]] if out and out[0] != out[-1] else out

    features: list[dict[str, Any]] = [
        {"type": "Feature", "properties": {"kind": "water", "name": scenario.name},
         "geometry": {"type": "Polygon", "coordinates": [ring(r) for r in [scenario.exterior(), *scenario.holes()]]}},
    ]  # fmt: skip
    for s in scenario.stations:
        features.append({"type": "Feature", "properties": {"kind": "dock", "id": s.id, "radius_m": s.radius_m},
                         "geometry": {"type": "Point", "coordinates": pt(s.position)}})  # fmt: skip
    for v in scenario.vehicles:
        features.append({"type": "Feature",
                         "properties": {"kind": "boat", "id": v.id, "energy_mv": v.energy_mv, "station": v.station},
                         "geometry": {"type": "Point", "coordinates": pt(v.position)}})  # fmt: skip
    return {
        "type": "FeatureCollection",
        "properties": {"crs": "EPSG:4326" if to is not None else "local-metres", "name": scenario.name},
        "features": features,
        "scenario": scenario.model_dump(mode="json"),
    }


class GeoJSONError(ValueError):
    """A GeoJSON document that cannot become a scenario; the message starts with the offending path."""


MAX_FEATURES = 10_000  # features read from one document (the body-size limit bounds them too)


def _lonlat(c: Any, where: str) -> tuple[float, float]:
    """A [lon, lat] position: two finite numbers in degrees (lon in [-180, 180], lat in [-90, 90])."""
    if not isinstance(c, list | tuple) or len(c) < 2:
        raise GeoJSONError(f"{where}: a position is [lon, lat]")
    if any(isinstance(v, bool) or not isinstance(v, int | float) for v in c[:2]):
        raise GeoJSONError(f"{where}: [lon, lat] numbers are needed")
    lon, lat = float(c[0]), float(c[1])
    if not (math.isfinite(lon) and math.isfinite(lat)):
        raise GeoJSONError(f"{where}: ({c[0]}, {c[1]}) is not finite")
    if not (-180.0 <= lon <= 180.0 and -90.0 <= lat <= 90.0):
        raise GeoJSONError(f"{where}: ({lon:g}, {lat:g}) is outside lon [-180, 180], lat [-90, 90] degrees")
    return lon, lat


def _number(props: dict[str, Any], key: str, default: float, where: str) -> float:
    v = props.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(float(v)):
        raise GeoJSONError(f"{where}.properties.{key}: a finite number is needed")
    return float(v)


def geojson_to_scenario(doc: dict[str, Any], base: Scenario, *, name: str | None = None) -> dict[str, Any]:
    """A scenario (JSON, not yet validated) from GeoJSON in lon/lat: the first Polygon is the water (its holes
    the islands); Points with `properties.kind` "dock" / "boat" are docks and boats; the rest comes from `base`.

    Without docks, one is put at a point inside the water; without boats, one per dock. Our own export (with
    its `scenario` member) round-trips exactly.
    """
    import shapely
    from shapely.geometry import Polygon

    if doc.get("type") == "FeatureCollection" and isinstance(doc.get("scenario"), dict):
        return dict(doc["scenario"])
    features = doc.get("features") if doc.get("type") == "FeatureCollection" else [doc]
    if not isinstance(features, list):
        raise GeoJSONError("geojson.features: a list is needed")
    polygon: list[list[tuple[float, float]]] | None = None
    points: list[tuple[str, dict[str, Any], tuple[float, float]]] = []
    if len(features) > MAX_FEATURES:
        raise GeoJSONError(f"geojson.features: at most {MAX_FEATURES} features")
    for k, f in enumerate(features):
        geom = f.get("geometry") if isinstance(f, dict) and f.get("type") == "Feature" else f
        props = f.get("properties") if isinstance(f, dict) else None
        props = props if isinstance(props, dict) else {}
        if not isinstance(geom, dict):
            continue
        coords = geom.get("coordinates")
        where = f"geojson.features.{k}.geometry.coordinates"
        if geom.get("type") == "Polygon" and polygon is None:
            if not isinstance(coords, list) or not all(isinstance(r, list) for r in coords):
                raise GeoJSONError(f"{where}: a Polygon is a list of rings of [lon, lat] positions")
            polygon = [[_lonlat(c, f"{where}.{i}.{j}") for j, c in enumerate(ring)] for i, ring in enumerate(coords)]
        elif geom.get("type") == "Point":
            points.append((str(props.get("kind", "")), {**props, "_where": f"geojson.features.{k}"},
                           _lonlat(coords, where)))
    if polygon is None or not polygon or len(polygon[0]) < 3:
        raise GeoJSONError("geojson: no Polygon (the water) found")
    if any(len(r) < 3 for r in polygon):
        raise GeoJSONError("geojson: every ring of the water needs at least 3 positions")
    rings = [r[:-1] if len(r) > 1 and r[0] == r[-1] else r for r in polygon]
    frame = GeoFrame.around(rings[0])
    xy_rings = [[(round(x, 3), round(y, 3)) for x, y in frame.to_xy(r).tolist()] for r in rings]
    water = Polygon(xy_rings[0], xy_rings[1:])
    if not water.is_valid or water.is_empty:
        raise GeoJSONError(f"geojson: the water polygon is invalid ({shapely.is_valid_reason(water)})")
    sc = base.model_dump(mode="json")
    sc["name"] = (name or sc["name"])[:64]
    sc["region"] = {"exterior": xy_rings[0], "holes": xy_rings[1:]} if len(xy_rings) > 1 else xy_rings[0]
    sc["geo"] = frame.origin_dict()
    sc["density"] = {"kind": "uniform", "floor": sc["density"].get("floor", 1.0)}

    def local(p: tuple[float, float]) -> list[float]:
        return [round(v, 3) for v in frame.to_xy([p])[0].tolist()]

    docks = [(props, local(p)) for kind, props, p in points if kind == "dock"]
    boats = [(props, local(p)) for kind, props, p in points if kind == "boat"]
    if not docks:
        inside = shapely.get_coordinates(water.representative_point())[0]
        docks = [({}, [round(float(inside[0]), 3), round(float(inside[1]), 3)])]
    sc["stations"] = [
        {"id": str(props.get("id") or f"dock{k + 1}"), "position": p,
         "radius_m": _number(props, "radius_m", 1.0, str(props.get("_where", "geojson")))}
        for k, (props, p) in enumerate(docks)
    ]
    e_max = float(sc["battery"]["e_max_mv"])
    if boats:
        sc["vehicles"] = [{"id": str(props.get("id") or f"rsv{k + 1}"), "position": p,
                           "energy_mv": _number(props, "energy_mv", e_max, str(props["_where"])),
                           "station": str(props.get("station") or sc["stations"][0]["id"])}
                          for k, (props, p) in enumerate(boats)]  # fmt: skip
    else:
        sc["vehicles"] = [{"id": f"rsv{k + 1}", "position": s["position"], "energy_mv": e_max, "station": s["id"]}
                          for k, s in enumerate(sc["stations"])]  # fmt: skip
    return sc
