"""GET /api/geo/chart: how the page lays a plan's metric frame over a web-mercator basemap.

pyproj (rsv_engine.mission.geo) stays the one place that projects. The page never projects: it draws in the
plan's local metres and asks here, once per area, for a chart of that frame in web-mercator metres (EPSG:3857,
the frame of XYZ tiles), a cubic polynomial each way fitted to points pyproj projected, with its measured
error. Over a harbour the error is far below a millimetre, so what the page sends back stays in the plan's
frame and lines up with the tiles.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, HTTPException, Query
from pyproj import Transformer

from rsv_engine.mission.geo import GeoFrame

__all__ = ["chart", "router"]

router = APIRouter(prefix="/api/geo", tags=["scenarios"])

FIT_SPAN = 3.0  # the fit covers the area's box grown to 3x its size around its centre (panning round it)
FIT_GRID = 17  # points per side fitted
CHECK_GRID = 41  # points per side where the error is measured
MAX_HALF_SPAN_M = 200_000.0  # beyond a few hundred km a local frame is not a harbour's any more

Lon = Annotated[float, Query(ge=-180, le=180, allow_inf_nan=False, description="origin longitude, degrees")]
Lat = Annotated[float, Query(ge=-85, le=85, allow_inf_nan=False, description="origin latitude, degrees")]


def _terms(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.stack([np.ones_like(u), u, v, u * u, u * v, v * v, u**3, u * u * v, u * v * v, v**3], axis=-1)


@lru_cache(maxsize=64)
def chart(lon_deg: float, lat_deg: float, projection: str, bbox: tuple[float, float, float, float]) -> dict[str, Any]:
    """The chart of the local frame around (lon, lat) over `bbox` (xmin, ymin, xmax, ymax in m)."""
    frame = GeoFrame(lon_deg, lat_deg, projection)  # type: ignore[arg-type]
    merc = Transformer.from_crs("EPSG:4326", "EPSG:3857", always_xy=True)
    cx, cy = (bbox[0] + bbox[2]) / 2.0, (bbox[1] + bbox[3]) / 2.0
    half = max(bbox[2] - bbox[0], bbox[3] - bbox[1], 1.0) / 2.0 * FIT_SPAN

    def local_grid(n: int) -> tuple[np.ndarray, np.ndarray]:
        g = np.linspace(-1.0, 1.0, n)
        u, v = np.meshgrid(g, g)
        return u.ravel(), v.ravel()

    def to_merc(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        lonlat = frame.to_lonlat(np.column_stack([cx + half * u, cy + half * v]))
        return np.column_stack(merc.transform(lonlat[:, 0], lonlat[:, 1]))

    u, v = local_grid(FIT_GRID)
    m = to_merc(u, v)
    m0 = m.mean(axis=0)
    scale = float(np.abs(m - m0).max()) or 1.0
    mu, mv = (m[:, 0] - m0[0]) / scale, (m[:, 1] - m0[1]) / scale
    forward = np.linalg.lstsq(_terms(u, v), np.column_stack([mu, mv]), rcond=None)[0]  # (10, 2)
    inverse = np.linalg.lstsq(_terms(mu, mv), np.column_stack([u, v]), rcond=None)[0]
    # The error, in true metres, on a finer grid than the fit's (web-mercator metres are 1/cos(lat) true ones).
    cu, cv = local_grid(CHECK_GRID)
    cm = to_merc(cu, cv)
    fit = m0 + scale * (_terms(cu, cv) @ forward)
    k = 1.0 / np.cos(np.radians(lat_deg))
    fwd_err = float(np.hypot(*(fit - cm).T).max()) / k
    cmu, cmv = (cm[:, 0] - m0[0]) / scale, (cm[:, 1] - m0[1]) / scale
    back = _terms(cmu, cmv) @ inverse
    inv_err = float(np.hypot(back[:, 0] - cu, back[:, 1] - cv).max()) * half
    return {
        "local_center": [cx, cy],
        "local_scale_m": half,
        "merc_center": m0.tolist(),
        "merc_scale_m": scale,
        "forward": forward.T.tolist(),  # [[10 terms of X], [10 of Y]] in the normalised units
        "inverse": inverse.T.tolist(),
        "terms": "1, u, v, u^2, uv, v^2, u^3, u^2 v, u v^2, v^3",
        "scale_factor": k,  # web-mercator metres per true metre at the origin (circles' radii)
        "max_error_m": max(fwd_err, inv_err),
        "fitted_box": [cx - half, cy - half, cx + half, cy + half],
    }


@router.get("/chart", summary="A plan's metric frame charted in web-mercator metres (for the basemap)")
async def read_chart(
    lon_deg: Lon,
    lat_deg: Lat,
    bbox: Annotated[str, Query(description="xmin,ymin,xmax,ymax of the area in the local frame, m")],
    projection: Literal["aeqd", "tmerc"] = "aeqd",
) -> dict[str, Any]:
    """Cubic polynomials local (u, v) -> web mercator and back, fitted to pyproj over the area (grown 3x), and
    the largest error measured on a finer grid (m)."""
    try:
        box = tuple(float(p) for p in bbox.split(","))
    except ValueError:
        box = ()
    if len(box) != 4 or not all(np.isfinite(box)) or box[2] < box[0] or box[3] < box[1]:
        raise HTTPException(422, [{"loc": ["query", "bbox"], "msg": "four numbers xmin,ymin,xmax,ymax (m)",
                                   "type": "value_error"}])
    if max(abs(p) for p in box) > MAX_HALF_SPAN_M:
        raise HTTPException(422, [{"loc": ["query", "bbox"], "msg": f"within {MAX_HALF_SPAN_M:.0f} m of the origin",
                                   "type": "value_error"}])
    # Rounded: the page asks again with the same area, the cache answers.
    rounded = tuple(round(p, 1) for p in box)
    return chart(round(lon_deg, 7), round(lat_deg, 7), projection, rounded)  # type: ignore[arg-type]
