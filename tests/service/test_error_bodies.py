"""server/api/errors.py on a real uvicorn: an unexpected exception is a JSON 500 and the keep-alive connection
survives it; validation errors carrying NaN/Infinity are valid JSON with short excerpts."""

from __future__ import annotations

import http.client
import json
import threading
import time
from collections.abc import Iterator
from typing import Annotated, Any

import pytest
import uvicorn
from fastapi import FastAPI
from pydantic import BaseModel, Field
from rsv_testing import free_port

from server.api.errors import EXCERPT_CHARS, install_error_handlers
from server.core.limits import BodySizeLimitMiddleware


class Item(BaseModel):
    x: Annotated[float, Field(allow_inf_nan=False)]
    name: str = "n"


def make_app() -> FastAPI:
    app = FastAPI()
    install_error_handlers(app)
    app.add_middleware(BodySizeLimitMiddleware, max_bytes=2048)

    @app.get("/boom")
    def boom() -> dict[str, str]:
        raise KeyError("a bug")

    @app.get("/ok")
    def ok() -> dict[str, str]:
        return {"status": "ok"}

    @app.post("/items")
    def items(item: Item) -> Item:
        Item.model_validate({"x": "not a number"})  # a pydantic ValidationError inside a route: 422, not 500
        return item

    return app


@pytest.fixture(scope="module")
def port() -> Iterator[int]:
    p = free_port()
    server = uvicorn.Server(uvicorn.Config(make_app(), host="127.0.0.1", port=p, log_level="critical"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        assert time.monotonic() < deadline, "uvicorn did not start"
        time.sleep(0.05)
    yield p
    server.should_exit = True
    thread.join(10)


def request(conn: http.client.HTTPConnection, method: str, path: str, body: str | None = None) -> tuple[int, Any]:
    headers = {"Content-Type": "application/json"} if body is not None else {}
    conn.request(method, path, body=body, headers=headers)
    resp = conn.getresponse()
    raw = resp.read()
    return resp.status, json.loads(raw, parse_constant=lambda c: pytest.fail(f"{c} in a body"))


def test_500_is_json_and_keeps_the_connection(port: int) -> None:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    conn.connect()
    local = conn.sock.getsockname()
    for _ in range(3):
        assert request(conn, "GET", "/boom") == (500, {"detail": "internal error"})
        assert request(conn, "GET", "/ok") == (200, {"status": "ok"})
        assert conn.sock is not None and conn.sock.getsockname() == local  # the same connection throughout
    conn.close()


def test_validation_errors_are_valid_json_with_excerpts(port: int) -> None:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    for raw in ("NaN", "Infinity", "-Infinity", "1e999"):
        status, data = request(conn, "POST", "/items", '{"x": ' + raw + "}")  # finite_number errors hold the value
        assert status == 422 and data["detail"][0]["loc"] == ["body", "x"], data
        assert data["detail"][0]["input"] in ("NaN", "Infinity", "-Infinity")
    status, data = request(conn, "POST", "/items", json.dumps({"x": 1.0, "name": ["y" * 1500]}))
    assert status == 422 and data["detail"][0]["loc"] == ["body", "name"]
    assert len(data["detail"][0]["input"]) <= EXCERPT_CHARS
    status, data = request(conn, "POST", "/items", json.dumps({"x": 1.0}))  # the in-route ValidationError
    assert status == 422 and data["detail"][0]["loc"] == ["body", "x"] and data["detail"][0]["input"] == "not a number"
    status, data = request(conn, "POST", "/items", json.dumps({"x": 1.0, "name": "z" * 4000}))
    assert status == 413 and "larger than" in data["detail"]  # an outer middleware's answer, not a 500
    conn.close()
