"""Downloads of an active run's log cost no disk: streamed from the file being written up to its last flush and
finished on the fly, whatever the number of clients and however slowly they read; each is a finished MCAP."""

from __future__ import annotations

import io
import threading
import time
from pathlib import Path
from typing import Any

import httpx
from mcap.reader import make_reader
from rsv_testing import wait_for

from rsv_engine.log.logfile import load_log

CLIENTS = 6
PIECE = 64 * 1024


def _files_outside_logs(data: Path) -> dict[str, int]:
    return {str(p.relative_to(data)): p.stat().st_size for p in data.rglob("*")
            if p.is_file() and p.parts[len(data.parts)] != "logs"}


def test_slow_concurrent_downloads_of_an_active_log_make_no_copy_and_are_readable(server_factory: Any,
                                                                                  tmp_path: Path) -> None:
    data = tmp_path / "data"
    srv = server_factory(data, env={"RSV_BATCH_EXECUTOR": "thread", "RSV_BATCH_WORKERS": "1"})
    with srv.client() as c:
        r = c.post("/api/runs", json={"preset": "paper", "mode": "batch", "duration_s": 6 * 3600.0})
        assert r.status_code == 201, r.text
        rid = r.json()["id"]
        log = data / "logs" / f"{rid}.mcap"
        # Larger than what the socket buffers take at once, so the server holds every body while it is read.
        wait_for(lambda: log.exists() and log.stat().st_size > 6 * 2**20, 300, period=0.5, what="a 6 MB log")
        before = _files_outside_logs(data)
        bodies: list[bytes | None] = [None] * CLIENTS
        started = threading.Barrier(CLIENTS + 1)
        halfway = threading.Barrier(CLIENTS + 1)
        resume = threading.Event()

        def download(k: int) -> None:
            with httpx.Client(base_url=srv.base_url, timeout=60) as hc, \
                    hc.stream("GET", f"/api/runs/{rid}/log.mcap") as resp:
                assert resp.status_code == 200, resp.read()
                length = int(resp.headers["content-length"])
                out = bytearray()
                started.wait(60)
                pieces = resp.iter_raw(PIECE)
                for piece in pieces:  # slowly, up to half of it
                    out += piece
                    time.sleep(0.01)
                    if len(out) >= length // 2:
                        break
                halfway.wait(120)
                resume.wait(120)
                for piece in pieces:
                    out += piece
                assert len(out) == length
                bodies[k] = bytes(out)

        threads = [threading.Thread(target=download, args=(k,)) for k in range(CLIENTS)]
        for t in threads:
            t.start()
        started.wait(120)
        halfway.wait(120)
        # Every client is halfway through its body, the run still writing: no file besides the log grew or appeared.
        during = _files_outside_logs(data)
        assert c.get(f"/api/runs/{rid}").json()["status"] in ("queued", "running")
        grown = {k: v for k, v in during.items() if k not in before or v > before[k] + 64 * 1024}
        assert not grown, grown
        assert not (data / "tmp").exists() or not any((data / "tmp").iterdir())
        resume.set()
        for t in threads:
            t.join(180)
        assert all(b is not None for b in bodies), "a download failed (see the thread's exception)"
        c.post(f"/api/runs/{rid}/stop")
    sizes = []
    for k, body in enumerate(bodies):
        assert body is not None
        # The mcap reader reads it to the end (no summary: front to back), with the run's topics in it.
        reader = make_reader(io.BytesIO(body))
        topics = {channel.topic for _, channel, _ in reader.iter_messages()}
        assert {"/fleet", "/scenario"} <= topics, topics
        path = tmp_path / f"download-{k}.mcap"
        path.write_bytes(body)
        got = load_log(path, require_finished=True)
        assert got.finished and got.n_messages > 0 and got.t_end_s > 0
        sizes.append(len(body))
    print(f"{CLIENTS} downloads of {min(sizes) / 2**20:.1f}-{max(sizes) / 2**20:.1f} MB, no copy")
