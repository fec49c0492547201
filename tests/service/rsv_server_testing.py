"""Helpers of the server tests: settings, run polling, starting runs (ports, polling and the server
subprocess come from tests/rsv_testing.py)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rsv_testing import REPO, ServerProcess, free_port, wait_for  # noqa: F401 (re-exported for the tests)

from server.core.config import Settings


def make_settings(data_dir: Path, **overrides: Any) -> Settings:
    """Settings for tests: tmp data dir, no viewer, thread batch executor (override as needed)."""
    values: dict[str, Any] = {
        "data_dir": data_dir,
        "viser_enabled": False,
        "batch_executor": "thread",
        "batch_workers": 2,
        "shutdown_timeout_s": 10.0,
        "allowed_hosts": ["testserver"],  # TestClient sends Host: testserver
    }
    values.update(overrides)
    return Settings(**values)


def wait_status(client: Any, run_id: str, statuses: set[str], timeout: float = 30.0, **kw: Any) -> dict[str, Any]:
    """Poll GET /api/runs/{id} until its status is one of `statuses`."""

    def check() -> dict[str, Any] | None:
        r = client.get(f"/api/runs/{run_id}", **kw)
        assert r.status_code == 200, r.text
        body = r.json()
        return body if body["status"] in statuses else None

    return wait_for(check, timeout)


UNKNOWN_ID = "0123456789abcdef0123456789abcdef"


def start_run(client: Any, **body: Any) -> dict[str, Any]:
    """POST /api/runs (paper preset, live, speed 0, 5 s by default) and return the run."""
    payload: dict[str, Any] = {"preset": "paper", "mode": "live", "speed": 0, "duration_s": 5.0}
    payload.update(body)
    r = client.post("/api/runs", json=payload)
    assert r.status_code == 201, r.text
    return r.json()
