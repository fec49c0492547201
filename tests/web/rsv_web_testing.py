"""Helpers of the browser tests: free ports, polling, a real `rsv serve` subprocess, real run managers, chromium."""

from __future__ import annotations

from pathlib import Path
from typing import Any
from urllib.parse import quote

import httpx
from rsv_testing import REPO, ServerProcess, free_port, wait_for  # noqa: E402,F401 (re-exported)

OUTPUT = REPO / "test-output" / "web"  # git-ignored; screenshots and downloads land here
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


class Server(ServerProcess):
    """`rsv serve` with the viser viewer on free 127.0.0.1 ports, its own data dir, its log under OUTPUT."""

    def __init__(
        self, data_dir: Path, *, port: int | None = None, viser_port: int | None = None, api_key: str | None = None
    ) -> None:
        super().__init__(data_dir, env={"RSV_BATCH_EXECUTOR": "thread"}, viser=True, api_key=api_key, port=port,
                         viser_port=viser_port, log_dir=OUTPUT, clean_env=True)

    @property
    def url(self) -> str:
        return self.base_url

    @property
    def viser_url(self) -> str:
        """The 3D view, behind the API's door (viser itself listens on loopback for the proxy only)."""
        return f"{self.base_url}/viser"

    def viewer_url(self, run_id: str) -> str:
        """What the dashboard's iframe opens for `run_id`: the page and its websocket through /viser/."""
        key = f"api_key={quote(self.api_key, safe='')}" if self.api_key else ""
        ws = f"ws://127.0.0.1:{self.port}/viser/run/{run_id}" + (f"?{key}" if key else "")
        return f"{self.viser_url}/?" + (f"{key}&" if key else "") + f"websocket={quote(ws, safe='')}"

    def api(self, method: str, path: str, **kw: Any) -> httpx.Response:
        """One request to the API (with the key, if the server has one)."""
        headers = {"X-API-Key": self.api_key} if self.api_key else {}
        return httpx.request(method, f"{self.url}{path}", timeout=10.0, headers=headers, **kw)

    def start_run(self, preset: str = "paper", *, speed: float = 5.0, **body: Any) -> dict[str, Any]:
        """POST /api/runs; returns the run."""
        r = self.api("POST", "/api/runs", json={"preset": preset, "mode": "live", "speed": speed, **body})
        assert r.status_code == 201, r.text
        return r.json()


def manager_settings(data_dir: Path, **overrides: Any) -> Any:
    """Service Settings for an in-process RunManager on `data_dir` (threads for batch runs, no viser, no key)."""
    from server.core.config import Settings

    fields: dict[str, Any] = {
        "data_dir": data_dir,
        "batch_executor": "thread",
        "viser_enabled": False,
        "api_key": None,
        "log_level": "warning",
    }
    fields.update(overrides)
    return Settings(**fields)  # explicit values win over any RSV_* in the environment


def start_manager(settings: Any) -> Any:
    """A real RunManager built as server/main.py's lifespan builds it: construct, then start() (stale runs)."""
    from server.runs.manager import RunManager

    manager = RunManager(settings)
    manager.start()
    return manager
