"""Helpers of the server tests: settings, polling, starting runs, a real `rsv serve` subprocess."""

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

from server.core.config import Settings

REPO = Path(__file__).resolve().parents[2]


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_for(pred: Callable[[], Any], timeout: float = 20.0, period: float = 0.05) -> Any:
    """Poll `pred` until it returns something truthy; fail after `timeout` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        value = pred()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"condition not met within {timeout} s")
        time.sleep(period)


def make_settings(data_dir: Path, **overrides: Any) -> Settings:
    """Settings for tests: tmp data dir, no viewer, thread batch executor (override as needed)."""
    values: dict[str, Any] = {
        "data_dir": data_dir,
        "viser_enabled": False,
        "batch_executor": "thread",
        "batch_workers": 2,
        "shutdown_timeout_s": 10.0,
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


class ServerProcess:
    """A real `python -m server serve` on 127.0.0.1 with its own data dir and ports."""

    def __init__(self, data_dir: Path, *, env: dict[str, str] | None = None, viser: bool = False) -> None:
        self.data_dir = data_dir
        self.port = free_port()
        self.viser_port = free_port()
        self.extra_env = env or {}
        self.viser = viser
        self.proc: subprocess.Popen[bytes] | None = None
        self.log_path = data_dir.parent / f"server-{self.port}.log"

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def ws_url(self) -> str:
        return f"ws://127.0.0.1:{self.port}"

    def start(self, timeout: float = 30.0) -> ServerProcess:
        env = {**os.environ, "RSV_LOG_LEVEL": "warning", "PYTHONPATH": str(REPO), **self.extra_env}
        cmd = [
            sys.executable, "-m", "server", "serve",
            "--host", "127.0.0.1", "--port", str(self.port),
            "--viser-port", str(self.viser_port), "--data-dir", str(self.data_dir),
        ]  # fmt: skip
        if not self.viser:
            cmd.append("--no-viser")
        self._log = open(self.log_path, "ab")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=self._log, stderr=subprocess.STDOUT)

        def healthy() -> bool:
            assert self.proc is not None
            if self.proc.poll() is not None:
                raise AssertionError(f"server exited: {self.log_path.read_text()[-3000:]}")
            try:
                return httpx.get(f"{self.base_url}/api/health", timeout=1.0).status_code == 200
            except httpx.HTTPError:
                return False

        wait_for(healthy, timeout, period=0.1)
        return self

    def client(self, **kw: Any) -> httpx.Client:
        return httpx.Client(base_url=self.base_url, timeout=30.0, **kw)

    def kill(self) -> None:
        """SIGKILL: no lifespan shutdown, logs left cut."""
        assert self.proc is not None
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)
        self._log.close()

    def terminate(self, timeout: float = 30.0) -> int:
        """SIGTERM and wait: the lifespan shutdown finishes the logs."""
        assert self.proc is not None
        self.proc.send_signal(signal.SIGTERM)
        rc = self.proc.wait(timeout)
        self._log.close()
        return rc

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            try:
                self.terminate()
            except subprocess.TimeoutExpired:
                self.kill()


UNKNOWN_ID = "0123456789abcdef0123456789abcdef"


def start_run(client: Any, **body: Any) -> dict[str, Any]:
    """POST /api/runs (paper preset, live, speed 0, 5 s by default) and return the run."""
    payload: dict[str, Any] = {"preset": "paper", "mode": "live", "speed": 0, "duration_s": 5.0}
    payload.update(body)
    r = client.post("/api/runs", json=payload)
    assert r.status_code == 201, r.text
    return r.json()
