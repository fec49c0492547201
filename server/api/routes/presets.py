"""Built-in scenarios."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException

from rsv_engine.mission.presets import PRESETS, get_preset, preset_names
from rsv_engine.mission.scenario import Scenario
from server.models import Message, PresetInfo, PresetList

__all__ = ["router"]

router = APIRouter(prefix="/api/presets", tags=["presets"])


@router.get("", response_model=PresetList, summary="List the built-in scenarios")
async def list_presets() -> PresetList:
    """Name, description and size of every preset."""
    items = []
    for name in preset_names():
        sc = get_preset(name)
        doc = (PRESETS[name].__doc__ or "").strip().splitlines()
        items.append(
            PresetInfo(
                name=name,
                description=doc[0] if doc else "",
                n_vehicles=len(sc.vehicles),
                n_stations=len(sc.stations),
                duration_s=sc.duration_s,
            )
        )
    return PresetList(items=items)


@router.get(
    "/{name}",
    response_model=Scenario,
    responses={404: {"model": Message, "description": "unknown preset"}},
    summary="One built-in scenario in full",
)
async def read_preset(name: str) -> Scenario:
    """The scenario of preset `name` (a starting point for POST /api/runs {"scenario": ...})."""
    if name not in PRESETS:
        raise HTTPException(status_code=404, detail="unknown preset")
    return get_preset(name)
