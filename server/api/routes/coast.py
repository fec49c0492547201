"""POST /api/coast/import: a coastline file uploaded from the plan page -> a water region (rsv_engine.world.coast)."""

from __future__ import annotations

import base64
import binascii
import tempfile
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException
from pydantic import BaseModel, Field
from starlette.concurrency import run_in_threadpool

from rsv_engine.world.coast import CoastError, import_coast
from server.models import Message

__all__ = ["router"]

router = APIRouter(prefix="/api/coast", tags=["scenarios"])

SUFFIXES = (".geojson", ".json", ".gpkg", ".zip", ".kml", ".kmz", ".gml", ".fgb")
Deg = Annotated[float, Field(strict=False, allow_inf_nan=False, ge=-180, le=180)]


class CoastImport(BaseModel):
    filename: Annotated[str, Field(min_length=1, max_length=200, description="its name (the suffix says the format)")]
    data_base64: Annotated[str, Field(min_length=4, description="the file's bytes, base64")]
    bbox: Annotated[list[Deg], Field(min_length=4, max_length=4, description="lon0, lat0, lon1, lat1 of the area")]
    kind: Literal["land", "water"] = "land"
    min_area_m2: Annotated[float, Field(ge=0, le=1e12, allow_inf_nan=False)] = 100.0
    max_vertices: Annotated[int, Field(ge=8, le=20_000)] = 500


def _unprocessable(field: str, msg: str) -> HTTPException:
    return HTTPException(422, [{"loc": ["body", field], "msg": msg, "type": "value_error"}])


@router.post("/import", summary="A water region from an uploaded coastline file (GeoJSON, GeoPackage, zipped "
             "Shapefile, KML)",
             responses={400: {"model": Message, "description": "the body could not be read (not UTF-8 JSON)"}})
async def import_file(body: CoastImport) -> dict[str, Any]:
    """Water = the box minus the land (or within the water polygons); islands as holes; small ones dropped; the
    rings simplified inside the real water to `max_vertices`. Returns the region in local metres, its geographic
    origin and what was given up."""
    suffix = Path(body.filename).suffix.lower()
    if suffix not in SUFFIXES:
        raise _unprocessable("filename", f"a {', '.join(SUFFIXES)} file (a Shapefile zipped with its .dbf/.shx/.prj)")
    try:
        data = base64.b64decode(body.data_base64, validate=True)
    except (binascii.Error, ValueError):
        raise _unprocessable("data_base64", "not base64") from None

    def work() -> dict[str, Any]:
        with tempfile.TemporaryDirectory(prefix="rsv-coast-") as tmp:
            path = Path(tmp) / f"upload{suffix}"
            path.write_bytes(data)
            return import_coast(path, body.bbox, kind=body.kind, min_area_m2=body.min_area_m2,
                                max_vertices=body.max_vertices).to_dict()

    try:
        return await run_in_threadpool(work)
    except CoastError as exc:
        field = "bbox" if "bbox" in str(exc) or "box" in str(exc) else "data_base64"
        raise _unprocessable(field, str(exc).replace("upload", Path(body.filename).stem)) from None
