"""A full disk during runs (a small tmpfs mounted as the data dir): each run ends `failed` with the ENOSPC cause,
its log finished or recoverable up to its last flush, and the server keeps serving reads."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path
from typing import Any

import pytest
from rsv_testing import wait_for

from rsv_engine.log.logfile import LogError, load_log, recover

SIZE_MB = 12


@pytest.fixture
def small_disk(tmp_path: Path) -> Any:
    mnt = tmp_path / "small"
    mnt.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={SIZE_MB}m", "tmpfs", str(mnt)],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {proc.stderr.strip()}")
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], check=False)


@pytest.mark.slow
def test_runs_fail_with_enospc_and_the_server_keeps_serving(server_factory: Any, small_disk: Path) -> None:
    srv = server_factory(small_disk / "data", env={"RSV_MIN_FREE_MB": "0", "RSV_BATCH_EXECUTOR": "thread",
                                                   "RSV_BATCH_WORKERS": "1"})
    try:
        with srv.client() as c:
            ids = {}
            for mode in ("live", "batch"):
                r = c.post("/api/runs", json={"preset": "paper", "mode": mode, "speed": 0, "duration_s": 7200.0})
                assert r.status_code == 201, r.text
                ids[mode] = r.json()["id"]

            def ended() -> dict[str, Any] | None:
                runs = {m: c.get(f"/api/runs/{rid}").json() for m, rid in ids.items()}
                return runs if all(r["status"] not in ("queued", "running") for r in runs.values()) else None

            runs = wait_for(ended, 600, period=1.0, what="both runs' end on the full disk")
            for mode, run in runs.items():
                assert run["status"] == "failed", (mode, run)
                assert "No space left" in (run["error"] or "") or "full" in (run["error"] or ""), (mode, run)
                assert run["sim_time_s"] > 10.0, (mode, run)  # the time it reached, not 0
            # The server keeps serving reads, and a write is a 507 (or the free-space floor's), never a 500.
            assert c.get("/api/health").status_code == 200 and c.get("/api/runs").status_code == 200
            r = c.post("/api/scenarios", json={"name": "x" * 60, "scenario": c.get("/api/presets/paper").json()})
            assert r.status_code in (201, 507), r.text
        # Each log is finished, or recoverable up to its last flush.
        for rid in ids.values():
            path = small_disk / "data" / "logs" / f"{rid}.mcap"
            try:
                log = load_log(path, require_finished=True)
            except LogError:
                out = Path(os.environ.get("TMPDIR", "/tmp")) / f"{rid}-recovered.mcap"
                assert recover(path, out) > 0
                log = load_log(out, require_finished=True)
                out.unlink()
            assert log.t_end_s > 10.0
    finally:
        srv.stop()
