"""Request bodies read once, strictly, before any route sees them (`JsonBodyGuardMiddleware`).

- The body must be UTF-8 (RFC 8259): a UTF-16 or UTF-32 body (which `json.loads(bytes)` would silently accept),
  invalid bytes or raw NUL bytes are 400.
- No string of the JSON (keys included) may hold a lone surrogate (`"\\ud800"`: not encodable as UTF-8, so every
  later write of it to SQLite, a log or a response would fail) or a NUL character (C strings, file names and
  terminals cut it): 422 naming the field, as a validation error of the route would.
- Everything else in Unicode (right-to-left marks, 4-byte emoji, combining marks) passes and is stored as given.

The body is bounded by the body-size middleware outside this one, so reading it whole costs at most
RSV_MAX_BODY_BYTES; the bytes are handed on unchanged (the route parses them again, ~10 ms per MiB).
"""

from __future__ import annotations

import json
import re
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send

__all__ = ["JsonBodyGuardMiddleware", "bad_strings"]

_WITH_BODY = frozenset({"POST", "PUT", "PATCH"})
_BAD_CHAR = re.compile("[\ud800-\udfff\x00]")
MAX_BAD = 10  # entries per refusal


def _describe(text: str) -> str:
    m = _BAD_CHAR.search(text)
    assert m is not None
    c = m.group()
    if c == "\x00":
        return "NUL characters (U+0000) are not allowed"
    return f"a lone surrogate (U+{ord(c):04X}) is not a character: the text is not valid Unicode"


def bad_strings(value: Any, *, limit: int = MAX_BAD) -> list[dict[str, Any]]:
    """Validation entries for every string (or key) of a decoded JSON `value` holding a lone surrogate or NUL."""
    out: list[dict[str, Any]] = []
    stack: list[tuple[list[str | int], Any]] = [(["body"], value)]
    while stack and len(out) < limit:
        loc, v = stack.pop()
        if isinstance(v, str):
            if _BAD_CHAR.search(v):
                out.append({"loc": loc, "msg": _describe(v), "type": "string_unicode"})
        elif isinstance(v, dict):
            for k, item in reversed(list(v.items())):
                if _BAD_CHAR.search(k):
                    out.append({"loc": [*loc, k.encode("utf-8", "backslashreplace").decode()],
                                "msg": f"key: {_describe(k)}", "type": "string_unicode"})
                else:
                    stack.append(([*loc, k], item))
        elif isinstance(v, list):
            stack.extend(([*loc, i], item) for i, item in reversed(list(enumerate(v))))
    return out


def _content_type(scope: Scope) -> str | None:
    for name, value in scope.get("headers", []):
        if name == b"content-type":
            return value.decode("latin-1").split(";", 1)[0].strip().lower()
    return None


class JsonBodyGuardMiddleware:
    """400 for a body that is not UTF-8, 422 naming the field for lone surrogates and NUL (module doc)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope.get("method") not in _WITH_BODY:
            await self.app(scope, receive, send)
            return
        ctype = _content_type(scope)
        if ctype is not None and not (ctype == "application/json" or ctype.endswith("+json")):
            await self.app(scope, receive, send)  # the request guard outside answers 415 for these
            return
        chunks: list[bytes] = []
        more = True
        while more:
            message = await receive()
            if message["type"] != "http.request":  # the client left
                return
            chunks.append(message.get("body", b""))
            more = bool(message.get("more_body", False))
        body = b"".join(chunks)
        refusal = self._check(body)
        if refusal is not None:
            await self._respond(send, *refusal)
            return
        sent = False

        async def replay() -> Message:
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()  # http.disconnect, when it comes

        await self.app(scope, replay, send)

    @staticmethod
    def _check(body: bytes) -> tuple[int, Any] | None:
        if not body:
            return None
        if b"\x00" in body:
            return 400, "the body must be UTF-8 JSON (it holds NUL bytes: UTF-16 or UTF-32?)"
        try:
            text = body.decode("utf-8")
        except UnicodeDecodeError as exc:
            return 400, f"the body must be UTF-8 JSON (invalid byte at offset {exc.start})"
        try:
            value = json.loads(text.removeprefix("\ufeff"))
        except RecursionError:
            return 400, "the body is nested too deeply"
        except ValueError:
            return None  # the route's parser answers 422 json_invalid with the position
        bad = bad_strings(value)
        return (422, bad) if bad else None

    @staticmethod
    async def _respond(send: Send, status: int, detail: Any) -> None:
        body = json.dumps({"detail": detail}, ensure_ascii=True).encode()
        await send({"type": "http.response.start", "status": status,
                    "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
        await send({"type": "http.response.body", "body": body})
