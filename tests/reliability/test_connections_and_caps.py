"""Doors around the work: half-open connections are closed after the header timeout and capped (503), active
sweeps and dock plans are capped (429), free space gates them (507), ended dock plans can be deleted."""

from __future__ import annotations

import socket
from typing import Any

import pytest
from rsv_testing import wait_for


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


def test_half_open_connections_are_closed_and_capped_while_clients_are_served(server_factory: Any) -> None:
    srv = server_factory(env={"RSV_HEADER_TIMEOUT_S": "3", "RSV_MAX_CONNECTIONS": "300"})
    flood = _half_open(srv.port, 250)
    try:
        with srv.client() as c:  # a normal client is served during the flood
            assert c.get("/api/health").status_code == 200
            assert c.get("/api/runs").status_code == 200
        more = _half_open(srv.port, 60)  # beyond the cap: 503 at once, then closed
        refused = 0
        for s in more:
            s.settimeout(10)
            try:
                head = s.recv(4096)
            except TimeoutError:
                head = b""
            refused += head.startswith(b"HTTP/1.1 503")
        assert refused >= 10, refused
        # The header timeout closes the whole flood.
        wait_for(lambda: all(_closed_by_server(s) for s in flood), 30, period=0.5, what="flood closed")
        with srv.client() as c:
            assert c.get("/api/health").status_code == 200
    finally:
        for s in flood:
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
