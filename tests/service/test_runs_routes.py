"""Runs through the in-process app: lifecycle, pause/resume/stop, edits, logs, 404s."""

from __future__ import annotations

import time
from typing import Any

import pytest
from fastapi.testclient import TestClient
from rsv_server_testing import UNKNOWN_ID as UNKNOWN
from rsv_server_testing import start_run as start
from rsv_server_testing import wait_for, wait_status

from rsv_engine.log.logfile import load_log


def test_create_returns_the_run(client: TestClient) -> None:
    run = start(client, speed=1.0, duration_s=60.0)
    assert len(run["id"]) == 32 and run["mode"] == "live" and run["status"] == "running"
    assert {"created", "sim_time_s"} <= set(run)
    client.post(f"/api/runs/{run['id']}/stop")


def test_live_run_finishes_with_summary_and_log(client: TestClient) -> None:
    run = start(client, duration_s=3.0)
    wait_status(client, run["id"], {"finished"})
    detail = client.get(f"/api/runs/{run['id']}").json()
    assert detail["sim_time_s"] == pytest.approx(3.0) and detail["has_log"]
    assert detail["metrics"]["n_vehicles"] == 6
    summary = client.get(f"/api/runs/{run['id']}/summary").json()
    assert summary["sim_time_s"] == pytest.approx(3.0)
    r = client.get(f"/api/runs/{run['id']}/log.mcap")
    assert r.status_code == 200 and r.headers["content-type"] == "application/octet-stream"


def test_batch_run_completes(client: TestClient, tmp_path: Any) -> None:
    run = start(client, mode="batch", duration_s=4.0)
    assert run["status"] in {"queued", "running"}
    wait_status(client, run["id"], {"finished"})
    r = client.get(f"/api/runs/{run['id']}/log.mcap")
    path = tmp_path / "batch.mcap"
    path.write_bytes(r.content)
    log = load_log(path, require_finished=True)
    assert log.t[-1] == pytest.approx(4.0) and log.summary is not None


def test_pause_resume_stop(client: TestClient) -> None:
    run = start(client, speed=5.0, duration_s=600.0)
    rid = run["id"]
    wait_for(lambda: client.get(f"/api/runs/{rid}").json()["sim_time_s"] > 0.2)
    assert client.post(f"/api/runs/{rid}/pause").json()["status"] == "paused"
    t0 = client.get(f"/api/runs/{rid}").json()["sim_time_s"]
    assert client.post(f"/api/runs/{rid}/pause").status_code == 200  # idempotent
    time.sleep(0.4)
    assert client.get(f"/api/runs/{rid}").json()["sim_time_s"] == pytest.approx(t0)
    assert client.post(f"/api/runs/{rid}/resume").json()["status"] == "running"
    wait_for(lambda: client.get(f"/api/runs/{rid}").json()["sim_time_s"] > t0 + 0.2)
    stopped = client.post(f"/api/runs/{rid}/stop").json()
    assert stopped["status"] == "stopped"
    assert client.post(f"/api/runs/{rid}/stop").status_code == 409
    assert client.post(f"/api/runs/{rid}/pause").status_code == 409
    assert client.get(f"/api/runs/{rid}/summary").status_code == 200


def test_batch_runs_cannot_be_paused(client: TestClient) -> None:
    run = start(client, mode="batch", duration_s=3600.0)
    r = client.post(f"/api/runs/{run['id']}/pause")
    assert r.status_code == 409 and "batch" in r.json()["detail"]
    assert client.patch(f"/api/runs/{run['id']}/params", json={"speed": 2.0}).status_code == 409
    assert client.post(f"/api/runs/{run['id']}/stop").json()["status"] == "stopped"


def test_list_is_paginated(client: TestClient) -> None:
    ids = [start(client, duration_s=0.5)["id"] for _ in range(3)]
    page = client.get("/api/runs", params={"limit": 2}).json()
    assert page["total"] == 3 and len(page["items"]) == 2 and page["limit"] == 2
    rest = client.get("/api/runs", params={"limit": 2, "offset": 2}).json()
    assert {r["id"] for r in page["items"] + rest["items"]} == set(ids)


def test_delete_stops_and_removes_the_log(client: TestClient, settings: Any) -> None:
    run = start(client, speed=1.0, duration_s=600.0)
    rid = run["id"]
    log_path = settings.logs_dir / f"{rid}.mcap"
    wait_for(log_path.exists)
    assert client.delete(f"/api/runs/{rid}").status_code == 204
    assert client.get(f"/api/runs/{rid}").status_code == 404
    assert not log_path.exists()


def test_log_download_of_a_running_run_is_a_valid_copy(client: TestClient, tmp_path: Any) -> None:
    run = start(client, speed=2.0, duration_s=600.0)
    rid = run["id"]
    wait_for(lambda: client.get(f"/api/runs/{rid}").json()["sim_time_s"] > 2.5, timeout=30)

    def download() -> bytes | None:
        r = client.get(f"/api/runs/{rid}/log.mcap")
        return r.content if r.status_code == 200 else None

    data = wait_for(download)
    path = tmp_path / "copy.mcap"
    path.write_bytes(data)
    log = load_log(path, require_finished=True)
    assert log.n_messages > 0 and log.scenario is not None
    client.post(f"/api/runs/{rid}/stop")


@pytest.mark.parametrize(
    "run_id",
    [UNKNOWN, "nope", "..", "..%2F..%2Fetc%2Fpasswd", "%2e%2e", "0123456789ABCDEF0123456789ABCDEF", "a" * 200],
)
def test_unknown_and_traversal_ids_are_404(client: TestClient, run_id: str) -> None:
    for method, suffix in (
        ("GET", ""),
        ("GET", "/summary"),
        ("GET", "/log.mcap"),
        ("POST", "/pause"),
        ("POST", "/resume"),
        ("POST", "/stop"),
        ("DELETE", ""),
    ):
        r = client.request(method, f"/api/runs/{run_id}{suffix}")
        assert r.status_code == 404, (method, suffix, r.status_code)
        assert "Traceback" not in r.text
    r = client.patch(f"/api/runs/{run_id}/params", json={"speed": 1.0})
    assert r.status_code == 404


def test_unknown_ids_are_404_on_the_stream(client: TestClient) -> None:
    from starlette.testclient import WebSocketDenialResponse

    with pytest.raises(WebSocketDenialResponse) as info:
        with client.websocket_connect(f"/api/runs/{UNKNOWN}/stream"):
            pass
    assert info.value.status_code == 404


def test_internal_errors_carry_no_traceback(client: TestClient, monkeypatch: pytest.MonkeyPatch) -> None:
    manager = client.app.state.manager  # type: ignore[attr-defined]

    def boom(*a: Any, **k: Any) -> Any:
        raise RuntimeError("secret internals /etc/passwd")

    monkeypatch.setattr(manager, "list_runs", boom)
    r = TestClient(client.app, raise_server_exceptions=False).get("/api/runs")  # same app state, no lifespan
    assert r.status_code == 500 and r.json() == {"detail": "internal error"}
