"""The SQLite registry: survives reopening, WAL journal, newest first, partial updates."""

from __future__ import annotations

import sqlite3
from datetime import timedelta
from pathlib import Path

from server.runs.registry import Registry, RunRecord, utcnow


def record(rid: str, minutes: int = 0, **kw: object) -> RunRecord:
    t = utcnow() + timedelta(minutes=minutes)
    base = {"mode": "live", "status": "running", "name": "paper", "speed": 1.0, "duration_s": 10.0, "scenario": {}}
    base.update(kw)
    return RunRecord(id=rid, created=t, updated=t, **base)  # type: ignore[arg-type]


def test_records_survive_reopening_and_use_wal(tmp_path: Path) -> None:
    path = tmp_path / "runs.sqlite3"
    reg = Registry(path)
    reg.put(record("a" * 32, events=[{"t_s": 1.0, "kind": "mode"}], summary={"x": 1}))
    reg.close()
    reg = Registry(path)
    rec = reg.get("a" * 32)
    assert rec is not None and rec.events == [{"t_s": 1.0, "kind": "mode"}] and rec.summary == {"x": 1}
    assert sqlite3.connect(path).execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    reg.close()


def test_list_count_update_delete(tmp_path: Path) -> None:
    reg = Registry(tmp_path / "r.sqlite3")
    for k in range(5):
        reg.put(record(f"{k:032x}", minutes=k, status="finished" if k % 2 else "running"))
    assert [r.id[-1] for r in reg.list(limit=3)] == ["4", "3", "2"]
    assert reg.count() == 5 and reg.count(statuses=["finished"]) == 2
    updated = reg.update(f"{0:032x}", status="stopped", sim_time_s=3.5)
    assert updated is not None and updated.status == "stopped" and updated.updated >= updated.created
    assert reg.get(f"{0:032x}").sim_time_s == 3.5  # type: ignore[union-attr]
    assert reg.update("f" * 32, status="x") is None
    assert reg.delete(f"{1:032x}") and not reg.delete(f"{1:032x}")
    assert reg.count() == 4
    reg.close()
