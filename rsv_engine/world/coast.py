"""Coastlines from real data: land or water polygons in a GIS file -> a scenario region in local metres.

Files are read with pyogrio, whose wheels ship GDAL itself (no system GDAL, no geopandas): one reader for
GeoJSON, GeoPackage, a zipped Shapefile, KML and every other vector format GDAL knows, with the file's CRS,
reprojected to lon/lat with pyproj. Then, in the local metric frame around the chosen box:

- water = the box minus the land (or the box intersected with the water polygons), the largest connected
  piece kept (boats work in one body of water); islands inside it become holes;
- islands and water slivers below `min_area_m2` are dropped (a rock of 2 m2 is no planning obstacle);
- the rings are simplified to at most `max_vertices` vertices CONSERVATIVELY: the water is first shrunk by
  the simplification tolerance, then simplified by it (Douglas-Peucker moves no point further than the
  tolerance), so the simplified water lies inside the real water and a clearance held against the simplified
  coast holds against the real one. What is given up is measured and returned (`lost_m2`, `tolerance_m`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon, box
from shapely.geometry.base import BaseGeometry

from rsv_engine.mission.geo import GeoFrame

__all__ = ["CoastError", "CoastResult", "read_polygons", "water_region"]

Kind = Literal["land", "water"]


class CoastError(ValueError):
    """The file or the box gives no usable water (the message says why, for a 422 or a CLI line)."""


@dataclass
class CoastResult:
    """The region (exterior and holes in local metres), its origin and what the import did."""

    region: dict[str, Any]
    geo: dict[str, Any]
    n_vertices: int
    tolerance_m: float  # the simplification tolerance used (and the shrink: the water lost at most this wide)
    water_m2: float  # the real water in the box (largest piece, small islands filled)
    kept_m2: float  # the simplified water
    dropped_islands: int
    dropped_pieces: int
    notes: list[str] = field(default_factory=list)

    @property
    def lost_m2(self) -> float:
        return self.water_m2 - self.kept_m2

    def to_dict(self) -> dict[str, Any]:
        return {"region": self.region, "geo": self.geo, "n_vertices": self.n_vertices,
                "tolerance_m": self.tolerance_m, "water_m2": self.water_m2, "kept_m2": self.kept_m2,
                "lost_m2": self.lost_m2, "dropped_islands": self.dropped_islands,
                "dropped_pieces": self.dropped_pieces, "notes": self.notes}


def _gdal_path(path: Path) -> str:
    # A zipped Shapefile (or any zipped dataset) is read in place through GDAL's virtual file system.
    return f"/vsizip/{path}" if path.suffix.lower() == ".zip" else str(path)


def read_polygons(
    path: str | Path, *, bbox: Sequence[float] | None = None, layer: str | int | None = None
) -> list[BaseGeometry]:
    """The polygons of `path` (every layer's, or `layer`'s), in lon/lat (EPSG:4326). `bbox` (lon0, lat0, lon1,
    lat1) keeps those that reach it (read through the file's spatial index where it has one)."""
    import pyogrio
    from pyproj import CRS, Transformer

    p = Path(path)
    if not p.exists():
        raise CoastError(f"{p}: no such file")
    src = _gdal_path(p)
    try:
        layers = [layer] if layer is not None else [name for name, _ in pyogrio.list_layers(src)]
    except Exception as exc:  # GDAL's own message: unknown format, broken zip, ...
        raise CoastError(f"{p.name}: cannot read ({exc})") from None
    out: list[BaseGeometry] = []
    for name in layers:
        try:
            info = pyogrio.read_info(src, layer=name)
            crs = CRS.from_user_input(info["crs"]) if info.get("crs") else CRS.from_epsg(4326)
            to_ll = None if crs.equals(CRS.from_epsg(4326)) else Transformer.from_crs(crs, 4326, always_xy=True)
            query = None
            if bbox is not None:
                to_src = Transformer.from_crs(4326, crs, always_xy=True)
                query = tuple(bbox) if to_ll is None else to_src.transform_bounds(bbox[0], bbox[1], bbox[2], bbox[3])
            _, _, wkb, _ = pyogrio.raw.read(src, layer=name, bbox=query, read_geometry=True, columns=[])
        except Exception as exc:
            raise CoastError(f"{p.name}: cannot read layer {name!r} ({exc})") from None
        geoms = shapely.from_wkb(wkb[[w is not None for w in wkb]]) if len(wkb) else []
        for g in geoms:
            g = shapely.force_2d(g)
            if to_ll is not None:
                g = shapely.transform(g, lambda a, t=to_ll: np.column_stack(t.transform(a[:, 0], a[:, 1])))
            for part in getattr(g, "geoms", [g]):
                if isinstance(part, Polygon | MultiPolygon) and not part.is_empty:
                    out.append(shapely.make_valid(part))
    if not out:
        raise CoastError(f"{p.name}: no polygons" + (" in the box" if bbox is not None else ""))
    return out


SEGMENT_DEG = 0.002  # long edges are cut to ~200 m before projecting (a straight edge in lon/lat is a curve in m)


def _to_local(g: BaseGeometry, frame: GeoFrame) -> BaseGeometry:
    return shapely.transform(shapely.segmentize(g, SEGMENT_DEG), lambda a: frame.to_xy(a))


def _polygons(g: BaseGeometry) -> list[Polygon]:
    return [p for p in getattr(g, "geoms", [g]) if isinstance(p, Polygon) and not p.is_empty]


def _largest(g: BaseGeometry) -> Polygon | None:
    parts = _polygons(g)
    return max(parts, key=lambda p: p.area) if parts else None


def _fill_small_holes(p: Polygon, min_area_m2: float) -> tuple[Polygon, int]:
    keep = [h for h in p.interiors if Polygon(h).area >= min_area_m2]
    return Polygon(p.exterior, keep), len(p.interiors) - len(keep)


def _n_vertices(p: Polygon) -> int:
    return len(p.exterior.coords) - 1 + sum(len(h.coords) - 1 for h in p.interiors)


def conservative_simplify(water: Polygon, max_vertices: int, *, min_area_m2: float = 0.0) -> tuple[Polygon, float]:
    """`water` with at most `max_vertices` vertices and inside `water`: shrunk by tol, simplified by tol, the
    largest piece; tol doubles from a fraction of the size until the vertex count fits. Returns (polygon, tol)."""
    if _n_vertices(water) <= max_vertices:
        return water, 0.0
    size = float(np.sqrt(water.area))
    tol = size * 1e-4
    for _ in range(40):
        shrunk = water.buffer(-tol, join_style="mitre", mitre_limit=4.0)
        piece = _largest(shrunk.simplify(tol, preserve_topology=True))
        if piece is not None:
            piece, _ = _fill_small_holes(piece, min_area_m2)
            piece = shapely.make_valid(piece)
            piece = _largest(piece) if not isinstance(piece, Polygon) else piece
        if piece is not None and _n_vertices(piece) <= max_vertices:
            # Douglas-Peucker keeps every point within tol of the shrunk ring, so this holds; checked anyway.
            if not piece.within(water.buffer(1e-7 * size)):
                piece = _largest(piece.intersection(water))
            if piece is not None and _n_vertices(piece) <= max_vertices:
                return piece, tol
        tol *= 1.5
    raise CoastError(f"cannot simplify the water to {max_vertices} vertices")


def water_region(
    polygons: Sequence[BaseGeometry], bbox: Sequence[float], *, kind: Kind = "land", min_area_m2: float = 100.0,
    max_vertices: int = 500, projection: Literal["aeqd", "tmerc"] = "aeqd",
) -> CoastResult:
    """The water of `bbox` (lon0, lat0, lon1, lat1) given land (or water) polygons in lon/lat."""
    lon0, lat0, lon1, lat1 = (float(v) for v in bbox)
    if not (lon0 < lon1 and lat0 < lat1):
        raise CoastError("bbox: lon0 < lon1 and lat0 < lat1 (lon0,lat0,lon1,lat1 in degrees)")
    frame = GeoFrame.around([(lon0, lat0), (lon1, lat1)], projection=projection)
    area = _to_local(box(lon0, lat0, lon1, lat1), frame).buffer(0)  # its sides are curves in the local frame
    clip = box(lon0, lat0, lon1, lat1).buffer(1e-6)
    local = [_to_local(g.intersection(clip), frame) for g in polygons if g.intersects(clip)]
    union = shapely.union_all(local) if local else Polygon()
    water_all = area.difference(union) if kind == "land" else area.intersection(union)
    pieces = [p for p in _polygons(water_all) if p.area > 0]
    if not pieces:
        raise CoastError("no water in the box" if kind == "land" else "no water polygon in the box")
    pieces.sort(key=lambda p: p.area, reverse=True)
    water = pieces[0]
    notes = []
    dropped_pieces = len(pieces) - 1
    if dropped_pieces:
        notes.append(f"kept the largest body of water ({water.area:.0f} m2); {dropped_pieces} smaller ones dropped")
    if water.area < min_area_m2:
        raise CoastError(f"the water in the box is {water.area:.0f} m2, below min_area_m2 = {min_area_m2:g}")
    water, dropped_islands = _fill_small_holes(water, min_area_m2)
    if dropped_islands:
        notes.append(f"{dropped_islands} islands below {min_area_m2:g} m2 dropped")
    simplified, tol = conservative_simplify(water, max_vertices, min_area_m2=min_area_m2)
    simplified = shapely.geometry.polygon.orient(simplified, 1.0)
    if tol:
        notes.append(f"simplified inside the real water (tolerance {tol:.2f} m)")

    def pts(coords: Any) -> list[list[float]]:
        return [[round(x, 3), round(y, 3)] for x, y in list(coords)[:-1]]

    region = {"exterior": pts(simplified.exterior.coords), "holes": [pts(h.coords) for h in simplified.interiors]}
    return CoastResult(region=region, geo=frame.origin_dict(), n_vertices=_n_vertices(simplified), tolerance_m=tol,
                       water_m2=float(water.area), kept_m2=float(simplified.area), dropped_islands=dropped_islands,
                       dropped_pieces=dropped_pieces, notes=notes)


def import_coast(
    path: str | Path, bbox: Sequence[float], *, kind: Kind = "land", layer: str | int | None = None,
    min_area_m2: float = 100.0, max_vertices: int = 500,
) -> CoastResult:
    """`read_polygons` then `water_region`."""
    return water_region(read_polygons(path, bbox=bbox, layer=layer), bbox, kind=kind, min_area_m2=min_area_m2,
                        max_vertices=max_vertices)
