"""Request guards: API key, Host allow-list, Origin and content-type checks (pure functions + one ASGI middleware).

`RequestGuardMiddleware` wraps the whole app, so every route (also the ones added later by other modules) gets:
- a `Host` header in `Settings.served_hosts()` (DNS rebinding), HTTP and WebSocket: else 400 / close 1008;
- on mutating methods (POST, PUT, PATCH, DELETE) and on every WebSocket handshake, an `Origin` (when the
  client sends one) allowed by `origin_allowed`: else 403 / close 1008;
- on mutating methods, a JSON body (`application/json` or `application/*+json`) or no body at all: else 415.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import re
import secrets
from urllib.parse import urlsplit

from starlette.types import ASGIApp, Receive, Scope, Send

from server.core.config import Settings

__all__ = [
    "LOOPBACK_HOSTS",
    "MUTATING_METHODS",
    "RequestGuardMiddleware",
    "SecretRedactingFilter",
    "host_allowed",
    "is_loopback",
    "json_content_type",
    "key_matches",
    "origin_allowed",
    "redact_server_logs",
]

LOOPBACK_HOSTS = frozenset({"127.0.0.1", "localhost", "::1"})
MUTATING_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})
CLOSE_POLICY = 1008  # WebSocket close code of a refused handshake (uvicorn answers HTTP 403)


def key_matches(settings: Settings, given: str | None) -> bool:
    """True if no key is configured or `given` is the key (constant-time comparison)."""
    if settings.api_key is None:
        return True
    if not given:
        return False
    return secrets.compare_digest(given.encode(), settings.api_key.get_secret_value().encode())


def is_loopback(host: str) -> bool:
    """Whether the bind address `host` is reachable only from this machine."""
    name = host.strip().lower().removeprefix("[").removesuffix("]")
    if name == "localhost":
        return True
    try:
        return ipaddress.ip_address(name).is_loopback
    except ValueError:
        return False


def _hostname(host_header: str) -> str | None:
    """The host name of a Host header ("a.example:8000" -> "a.example", "[::1]:8000" -> "::1")."""
    try:
        parts = urlsplit("//" + host_header.strip())
        _ = parts.port  # raises on a malformed port
    except ValueError:
        return None
    return parts.hostname or None


def host_allowed(settings: Settings, host_header: str | None) -> bool:
    """Whether a request carrying `Host: host_header` is for this server (RSV_ALLOWED_HOSTS)."""
    served = settings.served_hosts()
    if "*" in served:
        return True
    if not host_header:
        return False
    name = _hostname(host_header)
    if name is None:
        return False
    if name in served:
        return True
    return any(p.startswith("*.") and name.endswith(p[1:]) for p in served)


def origin_allowed(settings: Settings, origin: str | None, host: str | None) -> bool:
    """Whether a request (mutating or a WebSocket handshake) from `origin` may proceed on a server reached as `host`."""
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


def json_content_type(value: str | None) -> bool:
    """Whether a Content-Type header names JSON (`application/json`, `application/problem+json`, ...)."""
    if value is None:
        return False
    media = value.split(";", 1)[0].strip().lower()
    return media == "application/json" or (media.startswith("application/") and media.endswith("+json"))


# Headers that must not be repeated: two Host (or Origin) headers are a request smuggling / cache-poisoning probe
# (a proxy and this server may each believe a different one); neither h11 nor httptools refuses them.
SINGLE_HEADERS = ("host", "origin", "content-type", "content-length")


def _headers(scope: Scope) -> tuple[dict[str, str], str | None]:
    """The headers (the first of each name) and the name of a header that must appear once but is repeated."""
    out: dict[str, str] = {}
    repeated: str | None = None
    for name, value in scope.get("headers", []):
        key = name.decode("latin-1").lower()
        if key in out and key in SINGLE_HEADERS and repeated is None:
            repeated = key
        out.setdefault(key, value.decode("latin-1"))
    return out, repeated


class RequestGuardMiddleware:
    """Host allow-list on HTTP and WebSocket; Origin and JSON content type on mutating requests (module doc)."""

    def __init__(self, app: ASGIApp, *, settings: Settings) -> None:
        self.app = app
        self.settings = settings

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers, repeated = _headers(scope)
        host = headers.get("host")
        refusal: tuple[int, str] | None = None
        if repeated is not None:
            refusal = (400, f"the {repeated.title()} header is repeated")
        elif not host_allowed(self.settings, host):
            refusal = (400, "host not allowed (RSV_ALLOWED_HOSTS)")
        elif scope["type"] == "websocket" or scope.get("method") in MUTATING_METHODS:
            if not origin_allowed(self.settings, headers.get("origin"), host):
                refusal = (403, "origin not allowed (RSV_ALLOWED_ORIGINS)")
            elif scope["type"] == "http" and not self._json_or_empty(headers):
                refusal = (415, "the body must be JSON (Content-Type: application/json)")
        if refusal is None:
            await self.app(scope, receive, send)
        elif scope["type"] == "websocket":
            await self._refuse_websocket(scope, receive, send, *refusal)
        else:
            await self._respond(send, *refusal)

    @staticmethod
    def _json_or_empty(headers: dict[str, str]) -> bool:
        ctype = headers.get("content-type")
        if ctype is not None:
            return json_content_type(ctype)
        # No Content-Type: only a request without a body (POST /pause, DELETE) passes.
        if "transfer-encoding" in headers:
            return False
        return headers.get("content-length", "0").strip() in ("", "0")

    @staticmethod
    async def _respond(send: Send, status: int, detail: str) -> None:
        body = json.dumps({"detail": detail}).encode()
        await send(
            {
                "type": "http.response.start",
                "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())],
            }
        )
        await send({"type": "http.response.body", "body": body})

    @staticmethod
    async def _refuse_websocket(scope: Scope, receive: Receive, send: Send, status: int, detail: str) -> None:
        # A close before the accept: uvicorn answers the handshake with HTTP 403 (the stream's convention).
        message = await receive()  # websocket.connect
        if message["type"] == "websocket.connect":
            await send({"type": "websocket.close", "code": CLOSE_POLICY, "reason": detail})


_KEY_IN_QUERY = re.compile(r"(?i)((?:api_key|api-key|x-api-key)=)[^&\s\"']*")
REDACTED = "[redacted]"


class SecretRedactingFilter(logging.Filter):
    """Rewrites `?api_key=...` (and the configured key itself, anywhere) in a record's message and arguments."""

    def __init__(self, secret: str | None = None) -> None:
        super().__init__()
        self.secret = secret or None

    def _clean(self, text: str) -> str:
        text = _KEY_IN_QUERY.sub(r"\1" + REDACTED, text)
        return text.replace(self.secret, REDACTED) if self.secret else text

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.msg, str):
            record.msg = self._clean(record.msg)
        if isinstance(record.args, tuple):
            record.args = tuple(self._clean(a) if isinstance(a, str) else a for a in record.args)
        elif isinstance(record.args, dict):
            record.args = {k: self._clean(v) if isinstance(v, str) else v for k, v in record.args.items()}
        return True


# uvicorn writes request lines with their query string to these (HTTP access log, WebSocket handshakes).
REDACTED_LOGGERS = ("uvicorn.access", "uvicorn.error", "uvicorn")


def redact_server_logs(settings: Settings) -> None:
    """Install one SecretRedactingFilter on uvicorn's loggers (idempotent: a new app replaces the old filter)."""
    secret = settings.api_key.get_secret_value() if settings.api_key is not None else None
    for name in REDACTED_LOGGERS:
        logger = logging.getLogger(name)
        for old in [f for f in logger.filters if isinstance(f, SecretRedactingFilter)]:
            logger.removeFilter(old)
        logger.addFilter(SecretRedactingFilter(secret))
