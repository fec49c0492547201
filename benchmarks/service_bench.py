"""Service benchmark: stream fan-out, run pacing under WebSocket load, and REST latency, against a real server."""

# One live `paper` run at speed 1 on a `python -m server serve` subprocess (127.0.0.1, fresh data dir):
#
# 1. the run's real-time factor with no stream clients;
# 2. 50 WebSocket clients, 10 of which never read (raw sockets that complete the handshake, then sleep):
#    frames/s each reading client gets, and the real-time factor meanwhile (target: within 10% of 1.);
# 3. REST latency (p50/p99) of 100 concurrent clients (GET /api/runs/{id}, GET /api/runs, GET /api/health)
#    while the run and the 50 clients are on.
#
# Usage: python benchmarks/service_bench.py [--seconds 10] [--clients 50] [--stuck 10] [--rest 100] [--json]

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import websockets

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_server(data_dir: Path) -> tuple[subprocess.Popen[bytes], int]:
    """`python -m server serve` on a free port; returns (process, port) once /api/health answers."""
    port = free_port()
    env = {**os.environ, "RSV_LOG_LEVEL": "warning", "RSV_MAX_WS_CLIENTS": "200", "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, "-m", "server", "serve", "--port", str(port), "--data-dir", str(data_dir), "--no-viser"]
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=1).status_code == 200:
                return proc, port
        except httpx.HTTPError:
            time.sleep(0.1)
    proc.kill()
    raise RuntimeError("server did not start")


async def sim_time(client: httpx.AsyncClient, run_id: str) -> float:
    """The run's simulated time."""
    return float((await client.get(f"/api/runs/{run_id}")).json()["sim_time_s"])


async def real_time_factor(client: httpx.AsyncClient, run_id: str, seconds: float) -> float:
    """Simulated seconds per wall second over `seconds`."""
    t0, w0 = await sim_time(client, run_id), time.monotonic()
    await asyncio.sleep(seconds)
    return (await sim_time(client, run_id) - t0) / (time.monotonic() - w0)


def stuck_client(port: int, path: str) -> socket.socket:
    """A WebSocket client that completes the handshake and never reads again."""
    sock = socket.create_connection(("127.0.0.1", port))
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall(
        (
            f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    return sock


async def reader(url: str, stop: asyncio.Event, counts: list[int], sizes: list[int], k: int) -> None:
    """A well-behaved client: counts frames until `stop`."""
    async with websockets.connect(url, max_size=None, open_timeout=30) as ws:
        while not stop.is_set():
            try:
                msg = await asyncio.wait_for(ws.recv(), timeout=1.0)
            except TimeoutError:
                continue
            counts[k] += 1
            if k == 0 and len(sizes) < 200:
                sizes.append(len(msg))


class _KeepAlive:
    """A minimal HTTP/1.1 keep-alive GET client."""

    # httpx costs ~1 ms of client CPU per request, which on a 2-core machine would be measured as server latency.

    def __init__(self, port: int) -> None:
        self.port = port
        self.reader: asyncio.StreamReader | None = None
        self.writer: asyncio.StreamWriter | None = None

    async def get(self, path: str) -> int:
        if self.writer is None:
            self.reader, self.writer = await asyncio.open_connection("127.0.0.1", self.port)
        assert self.reader is not None
        self.writer.write(f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{self.port}\r\n\r\n".encode())
        head = await self.reader.readuntil(b"\r\n\r\n")
        status = int(head.split(b" ", 2)[1])
        length = 0
        for line in head.split(b"\r\n"):
            if line.lower().startswith(b"content-length:"):
                length = int(line.split(b":", 1)[1])
        await self.reader.readexactly(length)
        return status

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


async def rest_latency(port: int, run_id: str, concurrency: int, per_client: int) -> dict[str, float]:
    """p50/p99/max latency (ms) of `concurrency` connections doing `per_client` sequential GETs each."""
    paths = [f"/api/runs/{run_id}", "/api/runs?limit=20", "/api/health"]
    latencies: list[float] = []
    errors = 0
    clients = [_KeepAlive(port) for _ in range(concurrency)]
    for c in clients:  # connect first: the burst measures requests, not TCP set-up
        await c.get("/api/health")

    async def one(k: int) -> None:
        nonlocal errors
        for i in range(per_client):
            t = time.perf_counter()
            status = await clients[k].get(paths[(k + i) % len(paths)])
            latencies.append((time.perf_counter() - t) * 1000)
            errors += status != 200

    t0 = time.perf_counter()
    await asyncio.gather(*(one(k) for k in range(concurrency)))
    wall = time.perf_counter() - t0
    for c in clients:
        c.close()
    q = statistics.quantiles(latencies, n=100)
    return {
        "requests": len(latencies),
        "errors": errors,
        "p50_ms": round(q[49], 2),
        "p99_ms": round(q[98], 2),
        "max_ms": round(max(latencies), 2),
        "throughput_rps": round(len(latencies) / wall, 1),
    }


async def bench(port: int, seconds: float, n_clients: int, n_stuck: int, n_rest: int) -> dict[str, Any]:
    """Run the three phases against the server on `port`."""
    base = f"http://127.0.0.1:{port}"
    out: dict[str, Any] = {"cpus": os.cpu_count(), "seconds_per_phase": seconds}
    async with httpx.AsyncClient(base_url=base, timeout=30) as client:
        r = await client.post("/api/runs", json={"preset": "paper", "mode": "live", "speed": 1.0, "duration_s": 3600})
        run_id = r.json()["id"]
        await asyncio.sleep(1.0)
        out["rtf_no_clients"] = round(await real_time_factor(client, run_id, seconds), 4)

        path = f"/api/runs/{run_id}/stream"
        stuck = [stuck_client(port, path) for _ in range(n_stuck)]
        n_readers = n_clients - n_stuck
        stop = asyncio.Event()
        counts, sizes = [0] * n_readers, []
        url = f"ws://127.0.0.1:{port}{path}"
        tasks = [asyncio.create_task(reader(url, stop, counts, sizes, k)) for k in range(n_readers)]
        await asyncio.sleep(2.0)  # connected, and the stuck clients' socket buffers full
        c0, w0 = list(counts), time.monotonic()
        out["rtf_with_clients"] = round(await real_time_factor(client, run_id, seconds), 4)
        rates = [(c - c_0) / (time.monotonic() - w0) for c, c_0 in zip(counts, c0, strict=True)]
        out["stream"] = {
            "clients": n_clients,
            "never_reading": n_stuck,
            "frames_per_s_mean": round(statistics.mean(rates), 2),
            "frames_per_s_min": round(min(rates), 2),
            "frames_per_s_max": round(max(rates), 2),
            "frame_bytes_mean": round(statistics.mean(sizes)) if sizes else None,
        }
        out["rtf_change_pct"] = round(100 * (out["rtf_with_clients"] / out["rtf_no_clients"] - 1), 2)

        rest_task = asyncio.create_task(rest_latency(port, run_id, n_rest, 20))
        rtf_task = asyncio.create_task(real_time_factor(client, run_id, 3.0))
        out["rest_under_load"] = await rest_task
        out["rtf_during_rest"] = round(await rtf_task, 4)

        stop.set()
        await asyncio.gather(*tasks, return_exceptions=True)
        for s in stuck:
            s.close()
        out["rest_idle_stream"] = await rest_latency(port, run_id, n_rest, 20)
        await client.post(f"/api/runs/{run_id}/stop")
    return out


def main() -> int:
    """Start a server, run the benchmark, print the numbers."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="length of each measurement window")
    parser.add_argument("--clients", type=int, default=50)
    parser.add_argument("--stuck", type=int, default=10)
    parser.add_argument("--rest", type=int, default=100, help="concurrent REST clients")
    parser.add_argument("--json", action="store_true", help="print JSON only")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="rsv-bench-") as tmp:
        proc, port = start_server(Path(tmp) / "data")
        try:
            out = asyncio.run(bench(port, args.seconds, args.clients, args.stuck, args.rest))
        finally:
            proc.send_signal(signal.SIGTERM)
            proc.wait(30)
    if args.json:
        print(json.dumps(out))
        return 0
    s = out["stream"]
    print(f"cpus: {out['cpus']}, window: {out['seconds_per_phase']} s, one live paper run at speed 1")
    print(f"real-time factor, no stream clients:        {out['rtf_no_clients']:.3f}")
    print(
        f"real-time factor, {s['clients']} clients ({s['never_reading']} stuck): "
        f"{out['rtf_with_clients']:.3f} ({out['rtf_change_pct']:+.1f}%)"
    )
    print(
        f"frames/s per reading client: mean {s['frames_per_s_mean']}, min {s['frames_per_s_min']}, "
        f"max {s['frames_per_s_max']} (frame ~{s['frame_bytes_mean']} B)"
    )
    for key, label in (("rest_under_load", "with the 50 stream clients"), ("rest_idle_stream", "no stream clients")):
        r = out[key]
        print(
            f"REST, {args.rest} concurrent clients, {label}: p50 {r['p50_ms']} ms, p99 {r['p99_ms']} ms, "
            f"max {r['max_ms']} ms, {r['throughput_rps']} req/s, {r['errors']} errors / {r['requests']}"
        )
    print(f"real-time factor during the REST burst:    {out['rtf_during_rest']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
