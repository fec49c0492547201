"""Doors around the work: 1000 half-open connections are closed after the header timeout and capped (503), active
sweeps and dock plans are capped (429), free space gates them (507), ended dock plans can be deleted."""

from __future__ import annotations

import resource
import socket
import time
from pathlib import Path
from typing import Any

import pytest
from rsv_testing import wait_for

from server.core.http_transport import DESCRIPTOR_RESERVE


def _half_open(port: int, n: int) -> list[socket.socket]:
    socks = []
    for _ in range(n):
        s = socket.create_connection(("127.0.0.1", port), timeout=30)
        s.sendall(b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\n")  # headers never finished
        socks.append(s)
    return socks


def _closed_by_server(s: socket.socket) -> bool:
    s.settimeout(0.01)
    try:
        return s.recv(1) == b""
    except (TimeoutError, BlockingIOError):
        return False
    except OSError:
        return True


def _soft_nofile(pid: int) -> int:
    for line in Path(f"/proc/{pid}/limits").read_text().splitlines():
        if line.startswith("Max open files"):
            return int(line.split()[3])
    raise AssertionError("no descriptor limit in /proc")


FLOOD = 1000
CAP = 1020


def test_half_open_connections_are_closed_and_capped_while_clients_are_served(server_factory: Any) -> None:
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    need = FLOOD + 300  # this process holds the flood, the refused ones and its own files
    if hard != resource.RLIM_INFINITY and hard < need:
        pytest.skip(f"the hard descriptor limit {hard} is below the {need} this test holds open")
    # The server starts with a soft limit of 512 (a common service-manager default, below the flood): it must
    # raise its own to hold RSV_MAX_CONNECTIONS. This process then takes the room it needs for the flood.
    resource.setrlimit(resource.RLIMIT_NOFILE, (512, hard))
    try:
        srv = server_factory(env={"RSV_HEADER_TIMEOUT_S": "30", "RSV_MAX_CONNECTIONS": str(CAP)})
    finally:
        resource.setrlimit(resource.RLIMIT_NOFILE, (max(soft, need) if hard == resource.RLIM_INFINITY
                                                    else min(max(soft, need), hard), hard))
    assert srv.proc is not None
    assert _soft_nofile(srv.proc.pid) >= CAP + DESCRIPTOR_RESERVE
    t0 = time.monotonic()
    flood = _half_open(srv.port, FLOOD)
    t_flood = time.monotonic() - t0
    more: list[socket.socket] = []
    try:
        served = []
        for _ in range(3):  # a normal client is served during the flood, each time on a new connection
            with srv.client() as c:
                t1 = time.monotonic()
                assert c.get("/api/health").status_code == 200
                assert c.get("/api/runs").status_code == 200
                served.append(time.monotonic() - t1)
        # The whole flood is still open at that point (the header timeout has not come yet).
        assert sum(_closed_by_server(s) for s in flood) == 0
        more = _half_open(srv.port, 60)  # beyond the cap: 503 at once, then closed
        refused = 0
        for s in more:
            s.settimeout(10)
            try:
                head = s.recv(4096)
            except TimeoutError:
                head = b""
            refused += head.startswith(b"HTTP/1.1 503")
        assert refused >= 60 - (CAP - FLOOD) - 1, refused
        # The header timeout closes the whole flood.
        wait_for(lambda: all(_closed_by_server(s) for s in flood), 60, period=0.5, what="flood closed")
        print(f"{FLOOD} half-open in {t_flood:.1f} s; client served in {max(served) * 1000:.0f} ms (worst of 3); "
              f"{refused}/60 beyond the cap answered 503; flood closed {time.monotonic() - t0:.1f} s after its start")
        with srv.client() as c:
            assert c.get("/api/health").status_code == 200
    finally:
        for s in flood + more:
            s.close()


@pytest.mark.slow
def test_active_sweeps_and_dock_plans_are_capped_and_ended_plans_deletable(server_factory: Any) -> None:
    srv = server_factory(env={"RSV_BATCH_EXECUTOR": "thread", "RSV_BATCH_WORKERS": "1",
                              "RSV_MAX_ACTIVE_SWEEPS": "1", "RSV_MAX_ACTIVE_DOCK_PLANS": "1"})
    long_sweep = {"name": "long", "base": {"preset": "paper"},
                  "set": {"duration_s": 10.0, "disturbance.random_phase": True},
                  "axes": [{"path": "seed", "values": list(range(20))}]}
    plan = {"base": {"preset": "paper"}, "docks": 1, "maxiter": 50, "popsize": 1, "duration_s": 3.0}
    with srv.client() as c:
        first = c.post("/api/sweeps", json=long_sweep)
        assert first.status_code == 201, first.text
        r = c.post("/api/sweeps", json=long_sweep)
        assert r.status_code == 429 and "RSV_MAX_ACTIVE_SWEEPS" in r.json()["detail"], r.text
        assert c.delete(f"/api/sweeps/{first.json()['id']}").status_code == 200
        wait_for(lambda: c.post("/api/sweeps", json={**long_sweep, "axes": [{"path": "seed", "values": [0]}],
                                                     "set": {"duration_s": 0.5, "disturbance.random_phase": True}}
                                ).status_code == 201,
                 60, period=0.5, what="a slot after the cancel")
        job = c.post("/api/plan-docks", json=plan)
        assert job.status_code == 201, job.text
        jid = job.json()["id"]
        r = c.post("/api/plan-docks", json=plan)
        assert r.status_code == 429 and "RSV_MAX_ACTIVE_DOCK_PLANS" in r.json()["detail"], r.text
        assert c.delete(f"/api/plan-docks/{jid}").status_code == 200  # running: stops after this generation
        wait_for(lambda: c.get(f"/api/plan-docks/{jid}").json()["status"] != "running", 300, period=0.5,
                 what="the plan's end")
        assert c.delete(f"/api/plan-docks/{jid}").status_code == 204  # ended: removed
        assert c.get(f"/api/plan-docks/{jid}").status_code == 404
        assert jid not in [p["id"] for p in c.get("/api/plan-docks").json()]


def test_free_space_floor_gates_sweeps_and_dock_plans(server_factory: Any) -> None:
    srv = server_factory(env={"RSV_MIN_FREE_MB": str(10**12)})
    with srv.client() as c:
        r = c.post("/api/sweeps", json={"base": {"preset": "paper"}, "axes": [{"path": "seed", "values": [0]}]})
        assert r.status_code == 507 and "RSV_MIN_FREE_MB" in r.json()["detail"], r.text
        r = c.post("/api/plan-docks", json={"base": {"preset": "paper"}, "docks": 1, "maxiter": 0, "popsize": 1})
        assert r.status_code == 507, r.text
        assert c.get("/api/sweeps").json()["total"] == 0 and c.get("/api/plan-docks").json() == []
