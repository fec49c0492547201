"""GeoJSON out: a scenario's water, docks and (from a run log) vehicle tracks in lon/lat (RFC 7946)."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from rsv_engine.mission.geo import GeoFrame
from rsv_engine.mission.scenario import Scenario

__all__ = ["export_geojson"]

FloatArray = npt.NDArray[np.float64]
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
