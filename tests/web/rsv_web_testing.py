"""Helpers of the browser tests: free ports, polling, a real `rsv serve` subprocess, real run managers, chromium."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx

REPO = Path(__file__).resolve().parents[2]
OUTPUT = REPO / "test-output" / "web"  # git-ignored; screenshots and downloads land here
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_for(pred: Callable[[], Any], timeout: float = 20.0, period: float = 0.1, what: str = "condition") -> Any:
    """Poll `pred` until it returns something truthy; fail after `timeout` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        value = pred()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} not met within {timeout} s")
        time.sleep(period)


class Server:
    """`rsv serve` on free 127.0.0.1 ports with its own data dir (and the viser viewer)."""

    def __init__(
        self, data_dir: Path, *, port: int | None = None, viser_port: int | None = None, api_key: str | None = None
    ) -> None:
        self.data_dir = data_dir
        self.api_key = api_key
        self.port = port or free_port()
        self.viser_port = viser_port or free_port()
        self.proc: subprocess.Popen[bytes] | None = None
        self.log_path = OUTPUT / f"server-{self.port}.log"

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def viser_url(self) -> str:
        return f"http://127.0.0.1:{self.viser_port}"

    def start(self, timeout: float = 30.0) -> Server:
        """Start the process and wait for /api/health."""
        OUTPUT.mkdir(parents=True, exist_ok=True)
        env = {k: v for k, v in os.environ.items() if not k.startswith("RSV_")}
        env.update({"RSV_BATCH_EXECUTOR": "thread", "RSV_LOG_LEVEL": "warning", "PYTHONUNBUFFERED": "1"})
        if self.api_key:
            env["RSV_API_KEY"] = self.api_key
        cmd = [
            sys.executable, "-m", "server", "serve",
            "--port", str(self.port), "--viser-port", str(self.viser_port), "--data-dir", str(self.data_dir),
        ]  # fmt: skip
        with self.log_path.open("ab") as log:  # the child keeps its own descriptor
            self.proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)

        def healthy() -> bool:
            assert self.proc is not None and self.proc.poll() is None, self.log_path.read_text()[-3000:]
            try:
                return httpx.get(f"{self.url}/api/health", timeout=1.0).status_code == 200
            except httpx.HTTPError:
                return False

        wait_for(healthy, timeout, what="server health")
        return self

    def stop(self) -> None:
        """SIGTERM, then SIGKILL after 15 s."""
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)

    def kill(self) -> None:
        """SIGKILL (a crash or a cut cable, as far as the browser can tell)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)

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
