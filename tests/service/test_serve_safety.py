"""`rsv serve` refuses a non-loopback bind without a key; secrets never reach the server's log."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
from rsv_server_testing import REPO, ServerProcess, free_port, start_run
from websockets.sync.client import connect

KEY = "log-secret-7f3a9c"


@pytest.mark.parametrize("host", ["0.0.0.0", "::", "192.0.2.10"])
def test_non_loopback_without_key_refuses_to_start(tmp_path: Path, host: str) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("RSV_")}
    cmd = [sys.executable, "-m", "server", "serve", "--host", host, "--port", str(free_port()),
           "--no-viser", "--data-dir", str(tmp_path / "d")]  # fmt: skip
    env["PYTHONPATH"] = str(REPO)
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "RSV_API_KEY" in lines[0] and "--insecure" in lines[0], proc.stderr
    assert proc.stdout == ""
    assert not (tmp_path / "d").exists()  # refused before anything was created


def test_api_key_is_redacted_from_the_log(tmp_path: Path) -> None:
    srv = ServerProcess(tmp_path / "data", api_key=KEY, env={"RSV_LOG_LEVEL": "info"}, clean_env=True).start()
    try:
        with srv.client(headers={"X-API-Key": KEY}) as c:
            rid = start_run(c, speed=1.0, duration_s=60.0)["id"]
            # The access log holds the request line with its query string: right key, wrong key, other spellings.
            assert httpx.get(f"{srv.base_url}/api/runs?api_key={KEY}&limit=5").status_code == 401
            assert httpx.get(f"{srv.base_url}/api/runs?limit=5&API_KEY=wrong-secret-1").status_code == 401
            with connect(f"{srv.ws_url}/api/runs/{rid}/stream?api_key={KEY}", open_timeout=10) as ws:
                assert json.loads(ws.recv(timeout=5))["type"] == "frame"
            c.post(f"/api/runs/{rid}/stop")
    finally:
        srv.stop()
    text = srv.log_path.read_text()
    assert "/api/runs?api_key=[redacted]&limit=5" in text  # the request was logged, without the key
    assert "WebSocket /api/runs/" in text and "stream?api_key=[redacted]" in text
    assert KEY not in text and "wrong-secret-1" not in text
