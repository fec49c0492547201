"""Geographic frames: lon/lat <-> local metres around an origin (pyproj), for GeoJSON in and out."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from pyproj import Transformer

__all__ = ["GeoFrame"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class GeoFrame:
    """A local metric frame (x east, y north, m) around (lon0, lat0).

    aeqd (azimuthal equidistant) keeps distances from the origin exact; tmerc (transverse Mercator) keeps
    a north-south strip conformal. Over a harbour (a few km) both distort by well under a millimetre per
    kilometre, far below the tracking accuracy of the boats.
    """

    lon_deg: float
    lat_deg: float
    projection: Literal["aeqd", "tmerc"] = "aeqd"

    @classmethod
    def around(cls, lonlat: Sequence[tuple[float, float]], *,
               projection: Literal["aeqd", "tmerc"] = "aeqd") -> GeoFrame:
        """The frame centred on the bounding box of `lonlat` [(lon, lat), ...] (rounded to 1e-7 deg)."""
        a = np.asarray(lonlat, dtype=float)
        lo, hi = a.min(axis=0), a.max(axis=0)
        c = np.round((lo + hi) / 2.0, 7)
        return cls(float(c[0]), float(c[1]), projection)

    @classmethod
    def from_dict(cls, d: Any) -> GeoFrame:
        if hasattr(d, "model_dump"):
            d = d.model_dump()
        return cls(float(d["lon_deg"]), float(d["lat_deg"]), d.get("projection", "aeqd"))

    def origin_dict(self) -> dict[str, Any]:
        return {"lon_deg": self.lon_deg, "lat_deg": self.lat_deg, "projection": self.projection}

    def _crs(self) -> str:
        if self.projection == "tmerc":
            return f"+proj=tmerc +lat_0={self.lat_deg} +lon_0={self.lon_deg} +k=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m"
        return f"+proj=aeqd +lat_0={self.lat_deg} +lon_0={self.lon_deg} +x_0=0 +y_0=0 +ellps=WGS84 +units=m"

    def _transformer(self, inverse: bool) -> Transformer:
        src, dst = ("EPSG:4326", self._crs()) if not inverse else (self._crs(), "EPSG:4326")
        return Transformer.from_crs(src, dst, always_xy=True)

    def to_xy(self, lonlat: Sequence[tuple[float, float]] | FloatArray) -> FloatArray:
        """(M, 2) lon/lat in degrees -> (M, 2) local x, y in m."""
        a = np.asarray(lonlat, dtype=float).reshape(-1, 2)
        x, y = self._transformer(False).transform(a[:, 0], a[:, 1])
        return np.column_stack([x, y])

    def to_lonlat(self, xy: Sequence[tuple[float, float]] | FloatArray) -> FloatArray:
        """(M, 2) local x, y in m -> (M, 2) lon/lat in degrees."""
        a = np.asarray(xy, dtype=float).reshape(-1, 2)
        lon, lat = self._transformer(True).transform(a[:, 0], a[:, 1])
        return np.column_stack([lon, lat])
