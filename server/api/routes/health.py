"""Public routes: health (for HEALTHCHECK and probes) and the dashboard's bootstrap config."""

from __future__ import annotations

from fastapi import APIRouter, Request

from server.api.deps import SettingsDep
from server.display import display_config
from server.models import ConfigPublic, DisplayPublic, Health, LimitsPublic
from server.version import __version__

__all__ = ["router"]

router = APIRouter(prefix="/api", tags=["health"])


@router.get("/health", response_model=Health, summary="Liveness (never needs a key)")
async def health() -> Health:
    """The service is up."""
    return Health(version=__version__)


@router.get("/config", response_model=ConfigPublic, summary="What the dashboard needs (never needs a key)")
async def config(settings: SettingsDep, request: Request) -> ConfigPublic:
    """Viewer port, whether a key is needed, the limits and the version."""
    viewer = getattr(request.app.state, "viewer", None)
    viser_port = viewer.get_port() if viewer is not None else None
    limits = LimitsPublic(**{name: getattr(settings, name) for name in LimitsPublic.model_fields})
    return ConfigPublic(
        version=__version__,
        viser_port=viser_port,
        auth_required=settings.api_key is not None,
        limits=limits,
        frame_rate_hz=settings.frame_rate_hz,
        display=DisplayPublic(**display_config()),
        basemap_url=None if settings.basemap_url.strip().lower() in ("", "none") else settings.basemap_url,
        basemap_attribution=settings.basemap_attribution,
    )
