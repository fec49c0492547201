"""The embedded Dask cluster (RSV_EXECUTOR=dask) takes only this server: mutual TLS with a per-process
certificate refuses a foreign client, and no worker holds RSV_API_KEY in its environment."""

from __future__ import annotations

import subprocess
import sys
from typing import Any

import psutil
import pytest
from rsv_testing import wait_for

KEY = "door-test-key-1234567890"
FOREIGN_CLIENT = """
import sys, threading
from distributed import Client
for port in sys.argv[1:]:
    for scheme in ("tcp", "tls"):
        out = []
        def attempt():
            try:
                Client(f"{scheme}://127.0.0.1:{port}", timeout="3s")
                out.append("CONNECTED")
            except BaseException as exc:
                out.append(type(exc).__name__)
        t = threading.Thread(target=attempt, daemon=True)
        t.start()
        t.join(15)
        print(scheme, port, "CONNECTED" if out == ["CONNECTED"] else "refused", out, flush=True)
"""


@pytest.mark.slow
def test_a_foreign_dask_client_is_refused_and_workers_do_not_hold_the_key(server_factory: Any) -> None:

    srv = server_factory(env={"RSV_EXECUTOR": "dask", "RSV_BATCH_WORKERS": "1"}, api_key=KEY)
    assert srv.proc is not None
    with srv.client(headers={"X-API-Key": KEY}) as c:
        r = c.post("/api/runs", json={"preset": "paper", "mode": "batch", "duration_s": 1.0})
        assert r.status_code == 201, r.text
        rid = r.json()["id"]
        wait_for(lambda: c.get(f"/api/runs/{rid}").json()["status"] == "finished", 180, period=0.5, what="run")
    server = psutil.Process(srv.proc.pid)
    ports = sorted({conn.laddr.port for p in [server, *server.children(recursive=True)]
                    for conn in p.net_connections(kind="tcp") if conn.status == psutil.CONN_LISTEN
                    and conn.laddr.port != srv.port})
    assert ports, "no Dask port found"
    # The scheduler's, the workers' and the nannies' ports: a client without the certificate is refused on each
    # (tried from another process, as an attacker would, with a hard time limit per attempt).
    probe = subprocess.run([sys.executable, "-c", FOREIGN_CLIENT, *map(str, ports)], capture_output=True,
                           text=True, timeout=240)
    assert probe.returncode == 0 and "CONNECTED" not in probe.stdout, (probe.stdout, probe.stderr[-2000:])
    assert probe.stdout.count("refused") == 2 * len(ports), probe.stdout
    workers = server.children(recursive=True)
    assert workers
    for p in workers:
        assert "RSV_API_KEY" not in p.environ(), p.cmdline()
        assert KEY not in " ".join(p.cmdline())
