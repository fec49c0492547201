"""A scenario as GeoJSON: the water (islands as holes), docks and boats, for GIS tools and re-upload."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rsv_engine.scenario import Scenario

__all__ = ["scenario_to_geojson"]

Transform = Callable[[float, float], tuple[float, float]]


def _rings(scenario: Scenario) -> list[list[tuple[float, float]]]:
    region: Any = scenario.region
    if hasattr(region, "exterior"):
        return [list(region.exterior), *(list(h) for h in region.holes)]
    return [list(region)]


def _to_lonlat(scenario: Scenario) -> Transform | None:
    """Local metres -> lon/lat of the scenario's geographic origin (None without one, or without pyproj)."""
    geo = getattr(scenario, "geo", None)
    if geo is None:
        return None
    try:
        from pyproj import Transformer
    except ImportError:  # pragma: no cover - pyproj comes with the GeoJSON region input
        return None
    proj = f"+proj={geo.projection} +lat_0={geo.lat_deg} +lon_0={geo.lon_deg} +datum=WGS84 +units=m +no_defs"
    tr = Transformer.from_crs(proj, "EPSG:4326", always_xy=True)
    return lambda x, y: tuple(tr.transform(x, y))  # type: ignore[return-value]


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
         "geometry": {"type": "Polygon", "coordinates": [ring(r) for r in _rings(scenario)]}},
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
