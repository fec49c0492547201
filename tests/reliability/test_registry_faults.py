"""A corrupt, empty, truncated or unreadable registry: one line and exit 2; --rebuild-registry from the logs;
one bad row is skipped from the list."""

from __future__ import annotations

import os
import shutil
import sqlite3
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from rsv_testing import REPO, free_port

from rsv_engine.mission.presets import get_preset
from server.core.config import Settings
from server.runs.manager import RunManager
from server.runs.registry import Registry

REGISTRY = "runs.sqlite3"
Pristine = tuple[Path, dict[str, str], dict[str, Any]]  # data dir, {run id: status}, {run id: summary}


def _wait_ended(manager: RunManager, run_id: str) -> None:
    import time

    deadline = time.monotonic() + 60
    while manager.get(run_id).status in ("queued", "running") and time.monotonic() < deadline:
        time.sleep(0.05)


@pytest.fixture(scope="module")
def pristine(tmp_path_factory: pytest.TempPathFactory) -> Pristine:
    """A data dir holding three ended runs (finished, finished, stopped) and their logs."""
    data = tmp_path_factory.mktemp("pristine") / "data"
    settings = Settings(data_dir=data, viser_enabled=False, batch_executor="thread", batch_workers=1)
    manager = RunManager(settings)
    manager.start()
    scenario = get_preset("paper")
    ids = {}
    for mode, duration in (("batch", 0.6), ("live", 0.4)):
        rid = manager.create(scenario.model_copy(update={"duration_s": duration}), mode=mode, speed=0.0).id
        _wait_ended(manager, rid)
        ids[rid] = manager.get(rid).status
    rid = manager.create(scenario.model_copy(update={"duration_s": 3600.0}), mode="live", speed=1.0).id
    import time

    time.sleep(1.5)  # a flush or so
    manager.stop(rid)
    ids[rid] = manager.get(rid).status
    summaries = {rid: manager.summary(rid) for rid in ids}
    manager.shutdown()
    assert sorted(ids.values()) == ["finished", "finished", "stopped"], ids
    return data, ids, summaries


@pytest.fixture
def data_dir(pristine: Pristine, tmp_path: Path) -> Path:
    """A private copy of the pristine data dir."""
    dst = tmp_path / "data"
    shutil.copytree(pristine[0], dst)
    return dst


def serve(
    data: Path, *extra: str, timeout: float = 60.0, prefix: tuple[str, ...] = ()
) -> subprocess.CompletedProcess[str]:
    """`python -m server serve` that is expected to exit by itself (a refusal)."""
    cmd = [*prefix, sys.executable, "-m", "server", "serve", "--no-viser", "--port", str(free_port()),
           "--data-dir", str(data)]  # fmt: skip
    env = {k: v for k, v in os.environ.items() if not k.startswith("RSV_")}
    env |= {"PYTHONPATH": str(REPO), "RSV_LOG_LEVEL": "warning"}
    return subprocess.run([*cmd, *extra], capture_output=True, text=True, timeout=timeout, cwd=REPO, env=env)


def assert_one_line_refusal(proc: subprocess.CompletedProcess[str], path: Path) -> None:
    out = (proc.stdout + proc.stderr).strip()
    assert proc.returncode == 2, out
    assert "Traceback" not in out and len(out.splitlines()) == 1, out
    assert str(path) in out and "--rebuild-registry" in out, out


def garbage(p: Path) -> None:
    p.write_bytes(os.urandom(8192))


def zero_length(p: Path) -> None:
    p.write_bytes(b"")


def truncated(p: Path) -> None:
    # Fold the WAL in first so the main file holds the pages, then cut it mid-page.
    with sqlite3.connect(p) as db:
        db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    data = p.read_bytes()
    assert len(data) > 4096 * 2
    p.write_bytes(data[: len(data) // 2 + 100])
    for side in ("-wal", "-shm"):
        p.with_name(p.name + side).unlink(missing_ok=True)


def missing(p: Path) -> None:
    p.unlink()
    for side in ("-wal", "-shm"):
        p.with_name(p.name + side).unlink(missing_ok=True)


def _assert_rebuilt(manager: RunManager, pristine: Pristine) -> None:
    """The registry lists every run of the logs, with its status, name, summary and log."""
    items = {r.id: r for r in manager.list_runs()}
    assert set(items) == set(pristine[1])
    for rid, status in pristine[1].items():
        # A stopped run's log ends before its duration: the log alone says "interrupted", not who asked.
        assert items[rid].status == (status if status == "finished" else "interrupted"), items[rid]
        assert items[rid].name == "paper"
        assert manager.summary(rid) == pristine[2][rid]
        assert manager.detail(rid).has_log


@pytest.mark.parametrize("damage", [garbage, zero_length, truncated, missing], ids=lambda f: f.__name__)
def test_a_damaged_registry_is_refused_in_one_line_then_rebuilt_from_the_logs(
    damage: Callable[[Path], None], data_dir: Path, pristine: Pristine
) -> None:
    from server.cli import _registry_ready

    path = data_dir / REGISTRY
    damage(path)
    before = path.read_bytes() if path.exists() else None
    assert_one_line_refusal(serve(data_dir), path)
    assert (path.read_bytes() if path.exists() else None) == before  # refused, not "repaired" into an empty one
    settings = Settings(data_dir=data_dir, viser_enabled=False, batch_executor="thread")
    assert _registry_ready(settings, rebuild=True)  # what `rsv serve --rebuild-registry` does before serving
    if before:
        assert list(data_dir.glob(f"{REGISTRY}.broken-*")), "the damaged file is kept aside"
    manager = RunManager(settings)
    try:
        assert manager.start() == 0
        _assert_rebuilt(manager, pristine)
    finally:
        manager.shutdown()


def test_rsv_serve_rebuild_registry_then_serves_the_runs(
    data_dir: Path, pristine: Pristine, server_factory: Any
) -> None:
    garbage(data_dir / REGISTRY)
    srv = server_factory(data_dir, extra_args=["--rebuild-registry"])
    with srv.client() as c:
        items = {r["id"]: r for r in c.get("/api/runs").json()["items"]}
        assert set(items) == set(pristine[1])
        for rid in items:
            assert c.get(f"/api/runs/{rid}/summary").json() == pristine[2][rid]
            assert c.get(f"/api/runs/{rid}/log.mcap").status_code == 200
    assert "rebuilt" in srv.log_path.read_text()


def test_an_unreadable_registry_is_refused_in_one_line(data_dir: Path) -> None:
    path = data_dir / REGISTRY
    prefix: tuple[str, ...] = ()
    if os.geteuid() == 0:  # root reads any file: the server runs without the capabilities that allow it
        setpriv = shutil.which("setpriv")
        assert setpriv, "setpriv (util-linux) is needed to test permissions as root"
        drop = "-dac_override,-dac_read_search"
        prefix = (setpriv, f"--bounding-set={drop}", f"--inh-caps={drop}")
    os.chmod(path, 0o000)
    try:
        proc = serve(data_dir, prefix=prefix)
    finally:
        os.chmod(path, 0o644)
    assert_one_line_refusal(proc, path)


def test_a_bad_row_is_skipped_from_the_list_with_a_warning(
    data_dir: Path, pristine: Pristine, server_factory: Any
) -> None:
    bad_json, bad_date, bad_status = sorted(pristine[1])
    with sqlite3.connect(data_dir / REGISTRY) as db:
        db.execute("UPDATE runs SET summary = '{not json' WHERE id = ?", (bad_json,))
        db.execute("UPDATE runs SET created = 'yesterday' WHERE id = ?", (bad_date,))
        db.execute("UPDATE runs SET status = 'exploded' WHERE id = ?", (bad_status,))
        cols = [r[1] for r in db.execute("PRAGMA table_info(runs)")]
        picked = ", ".join("?" if c == "id" else c for c in cols)
        copy = f"INSERT INTO runs ({', '.join(cols)}) SELECT {picked} FROM runs WHERE id = ?"
        db.execute(copy, ("e" * 32, bad_status))
        db.execute("UPDATE runs SET status = 'finished' WHERE id = ?", ("e" * 32,))
    srv = server_factory(data_dir)
    with srv.client() as c:
        r = c.get("/api/runs")
        assert r.status_code == 200, r.text
        assert [x["id"] for x in r.json()["items"]] == ["e" * 32]
        for rid in (bad_json, bad_date, bad_status):
            assert c.get(f"/api/runs/{rid}").status_code == 404
    log = srv.log_path.read_text()
    for rid in (bad_json, bad_date, bad_status):
        assert rid in log and "skipped" in log, log[-2000:]


def test_registry_error_names_the_file_in_process(tmp_path: Path) -> None:
    from server.runs.registry import RegistryError

    path = tmp_path / REGISTRY
    (tmp_path / "logs").mkdir()
    (tmp_path / "logs" / f"{'a' * 32}.mcap").write_bytes(b"x")
    path.write_bytes(b"")
    with pytest.raises(RegistryError, match="empty"):
        Registry(path, logs_dir=tmp_path / "logs")
    Registry(path).close()  # with no logs to lose, an empty file is a new registry
