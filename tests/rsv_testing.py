"""Helpers shared by the server and browser tests: free ports, polling, a real `rsv serve` subprocess."""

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

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_for(pred: Callable[[], Any], timeout: float = 20.0, period: float = 0.05, what: str = "condition") -> Any:
    """Poll `pred` until it returns something truthy; fail after `timeout` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        value = pred()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} not met within {timeout} s")
        time.sleep(period)


class ServerProcess:
    """A real `python -m server serve` on 127.0.0.1 with its own data dir and ports.

    `clean_env` drops the caller's RSV_* variables so the test alone decides the settings.
    """

    def __init__(
        self, data_dir: Path, *, env: dict[str, str] | None = None, viser: bool = False, api_key: str | None = None,
        port: int | None = None, viser_port: int | None = None, log_dir: Path | None = None, clean_env: bool = False,
        extra_args: list[str] | None = None,
    ) -> None:
        self.data_dir = data_dir
        self.port = port or free_port()
        self.viser_port = viser_port or free_port()
        self.extra_env = env or {}
        self.viser = viser
        self.api_key = api_key
        self.clean_env = clean_env
        self.extra_args = list(extra_args or [])
        self.proc: subprocess.Popen[bytes] | None = None
        self.log_path = (log_dir or data_dir.parent) / f"server-{self.port}.log"

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def ws_url(self) -> str:
        return f"ws://127.0.0.1:{self.port}"

    def start(self, timeout: float = 90.0) -> ServerProcess:
        """Start the process and wait for /api/health."""
        base = {k: v for k, v in os.environ.items() if not (self.clean_env and k.startswith("RSV_"))}
        env = {**base, "RSV_LOG_LEVEL": "warning", "PYTHONPATH": str(REPO), "PYTHONUNBUFFERED": "1", **self.extra_env}
        if self.api_key:
            env["RSV_API_KEY"] = self.api_key
        cmd = [
            sys.executable, "-m", "server", "serve",
            "--host", "127.0.0.1", "--port", str(self.port),
            "--viser-port", str(self.viser_port), "--data-dir", str(self.data_dir),
        ]  # fmt: skip
        if not self.viser:
            cmd.append("--no-viser")
        cmd += self.extra_args
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        with self.log_path.open("ab") as log:  # the child keeps its own descriptor
            self.proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)

        def healthy() -> bool:
            assert self.proc is not None
            if self.proc.poll() is not None:
                raise AssertionError(f"server exited: {self.log_path.read_text()[-3000:]}")
            try:
                # (a loaded machine may take seconds to answer while the server loads its kernels)
                return httpx.get(f"{self.base_url}/api/health", timeout=5.0).status_code == 200
            except httpx.HTTPError:
                return False

        try:
            wait_for(healthy, timeout, period=0.1, what="server health")
        except BaseException:
            self.stop()  # a server that never came up is not left running after the test
            raise
        return self

    def client(self, **kw: Any) -> httpx.Client:
        return httpx.Client(base_url=self.base_url, timeout=30.0, **kw)

    def kill(self) -> None:
        """SIGKILL: no lifespan shutdown, logs left cut (a crash, as far as clients can tell)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(10)

    def terminate(self, timeout: float = 30.0) -> int:
        """SIGTERM and wait: the lifespan shutdown finishes the logs."""
        assert self.proc is not None
        self.proc.send_signal(signal.SIGTERM)
        return self.proc.wait(timeout)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            try:
                self.terminate()
            except subprocess.TimeoutExpired:
                self.kill()


def rewrite_fleet_as_records(src: Path, dst: Path) -> None:
    """A copy of a run log with /fleet in the per-vehicle record format of logs written before the columnar
    /fleet (`{"t_s", "vehicles": [{"id", "mode", "x", ..., "target"}]}`), to check that old logs still read."""
    import json

    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    with open(src, "rb") as f, open(dst, "wb") as out:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        w = Writer(out, compression=CompressionType.ZSTD)
        w.start(profile="", library="tests")
        schema_ids = {sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
        channels = {cid: w.register_channel(c.topic, c.message_encoding, schema_ids[c.schema_id])
                    for cid, c in summary.channels.items()}  # fmt: skip
        for meta in reader.iter_metadata():
            w.add_metadata(meta.name, meta.metadata)
        for _, channel, m in reader.iter_messages(log_time_order=False):
            data = m.data
            if channel.topic == "/fleet":
                msg = json.loads(data)
                names = [k for k in msg if k not in ("t_s", "id", "mode", "target")]
                vehicles = [{"id": vid, "mode": msg["mode"][i], **{k: msg[k][i] for k in names},
                             "target": msg["target"][i]} for i, vid in enumerate(msg["id"])]  # fmt: skip
                data = json.dumps({"t_s": msg["t_s"], "vehicles": vehicles}).encode()
            w.add_message(channels[channel.id], m.log_time, data, m.publish_time)
        w.finish()
