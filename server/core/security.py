"""API-key and WebSocket-origin checks (pure functions; the FastAPI glue is in server/api/deps.py)."""

from __future__ import annotations

import secrets
from urllib.parse import urlsplit

from server.core.config import Settings

__all__ = ["LOOPBACK_HOSTS", "key_matches", "origin_allowed"]

LOOPBACK_HOSTS = frozenset({"127.0.0.1", "localhost", "::1"})


def key_matches(settings: Settings, given: str | None) -> bool:
    """True if no key is configured or `given` is the key (constant-time comparison)."""
    if settings.api_key is None:
        return True
    if not given:
        return False
    return secrets.compare_digest(given.encode(), settings.api_key.get_secret_value().encode())


def origin_allowed(settings: Settings, origin: str | None, host: str | None) -> bool:
    """Whether a WebSocket handshake from `origin` may proceed on a server reached as `host`."""
    # No Origin (a non-browser client) is allowed; browsers must come from the server's own host, from
    # http(s)://127.0.0.1|localhost on any port, or from RSV_ALLOWED_ORIGINS ('*' allows all).
    if origin is None:
        return True
    allowed = settings.allowed_origins
    if "*" in allowed or origin.rstrip("/") in {o.rstrip("/") for o in allowed}:
        return True
    try:
        parts = urlsplit(origin)
        hostname = parts.hostname
    except ValueError:
        return False
    if parts.scheme not in ("http", "https") or not hostname:
        return False
    if hostname in LOOPBACK_HOSTS:
        return True
    return host is not None and parts.netloc.lower() == host.lower()
