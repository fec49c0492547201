"""/docs works without internet: the Swagger UI comes from the dashboard's vendored files."""

from __future__ import annotations

import re

from fastapi.testclient import TestClient


def test_docs_use_vendored_swagger_ui(client: TestClient) -> None:
    html = client.get("/docs").text
    urls = re.findall(r"""(?:src|href)=["']([^"']+)["']""", html) + re.findall(r"url: ?'([^']+)'", html)
    assert not [u for u in urls if u.startswith("http")], urls  # nothing from a CDN
    for path in ("/vendor/swagger-ui/swagger-ui-bundle.js", "/vendor/swagger-ui/swagger-ui.css"):
        assert path in html
        r = client.get(path)
        assert r.status_code == 200 and len(r.content) > 100_000
    assert client.get("/openapi.json").json()["info"]["title"] == "rsv-coverage"
