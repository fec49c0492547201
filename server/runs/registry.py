"""Run registry: one SQLite file (WAL) in the data dir; the source of truth that survives restarts."""

from __future__ import annotations

import json
import sqlite3
import threading
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

__all__ = ["RunRecord", "Registry"]

_SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    id TEXT PRIMARY KEY,
    mode TEXT NOT NULL,
    status TEXT NOT NULL,
    name TEXT NOT NULL,
    created TEXT NOT NULL,
    updated TEXT NOT NULL,
    speed REAL NOT NULL,
    sim_time_s REAL NOT NULL DEFAULT 0,
    duration_s REAL NOT NULL,
    scenario TEXT NOT NULL,
    error TEXT,
    summary TEXT,
    metrics TEXT,
    events TEXT,
    n_events INTEGER NOT NULL DEFAULT 0,
    n_edits INTEGER NOT NULL DEFAULT 0
);
CREATE INDEX IF NOT EXISTS runs_created ON runs (created);
"""

# Columns added after the first release (planner): where the run came from, its live edits. Added to older files.
_ADDED_COLUMNS = {"source": "TEXT", "edits": "TEXT"}

_JSON_FIELDS = ("scenario", "summary", "metrics", "events", "edits")


def utcnow() -> datetime:
    """Timezone-aware now."""
    return datetime.now(UTC)


@dataclass(frozen=True)
class RunRecord:
    """One row of the registry."""

    id: str
    mode: str
    status: str
    name: str
    created: datetime
    updated: datetime
    speed: float
    duration_s: float
    scenario: dict[str, Any]
    sim_time_s: float = 0.0
    error: str | None = None
    summary: dict[str, Any] | None = None
    metrics: dict[str, Any] | None = None
    events: list[dict[str, Any]] = field(default_factory=list)
    n_events: int = 0
    n_edits: int = 0
    source: str | None = None  # "preset:<name>", "plan:<id>", "run:<id>" (run again) or None (a posted scenario)
    edits: list[dict[str, Any]] | None = None  # every applied live edit {"t_s", "step", "edit"} (ended runs)

    def with_(self, **changes: Any) -> RunRecord:
        """A copy with `changes` (and `updated` set to now)."""
        return replace(self, updated=utcnow(), **changes)


class Registry:
    """Thread-safe access to the runs table (one connection guarded by a lock; WAL journal)."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._lock = threading.Lock()
        self._db = sqlite3.connect(path, check_same_thread=False, isolation_level=None, timeout=10.0)
        self._db.row_factory = sqlite3.Row
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")
        self._db.executescript(_SCHEMA)
        _add_columns(self._db)

    def close(self) -> None:
        """Close the connection."""
        with self._lock:
            self._db.close()

    @staticmethod
    def _to_row(rec: RunRecord) -> dict[str, Any]:
        row = dict(rec.__dict__)
        row["created"] = rec.created.isoformat()
        row["updated"] = rec.updated.isoformat()
        for name in _JSON_FIELDS:
            value = row[name]
            row[name] = None if value is None else json.dumps(value, separators=(",", ":"))
        return row

    @staticmethod
    def _from_row(row: sqlite3.Row) -> RunRecord:
        data = dict(row)
        data["created"] = datetime.fromisoformat(data["created"])
        data["updated"] = datetime.fromisoformat(data["updated"])
        for name in _JSON_FIELDS:
            data[name] = None if data[name] is None else json.loads(data[name])
        data["events"] = data["events"] or []
        return RunRecord(**data)

    def put(self, rec: RunRecord) -> None:
        """Insert or replace a run."""
        row = self._to_row(rec)
        cols = ", ".join(row)
        marks = ", ".join(f":{k}" for k in row)
        with self._lock:
            self._db.execute(f"INSERT OR REPLACE INTO runs ({cols}) VALUES ({marks})", row)

    def update(self, run_id: str, **changes: Any) -> RunRecord | None:
        """Change some fields of a run (sets `updated`); returns the new record, None if unknown."""
        with self._lock:
            cur = self._db.execute("SELECT * FROM runs WHERE id = ?", (run_id,)).fetchone()
            if cur is None:
                return None
            rec = self._from_row(cur).with_(**changes)
            row = self._to_row(rec)
            sets = ", ".join(f"{k} = :{k}" for k in row if k != "id")
            self._db.execute(f"UPDATE runs SET {sets} WHERE id = :id", row)
            return rec

    def get(self, run_id: str) -> RunRecord | None:
        """The run, or None."""
        with self._lock:
            row = self._db.execute("SELECT * FROM runs WHERE id = ?", (run_id,)).fetchone()
        return None if row is None else self._from_row(row)

    def delete(self, run_id: str) -> bool:
        """Remove a run; True if it existed."""
        with self._lock:
            cur = self._db.execute("DELETE FROM runs WHERE id = ?", (run_id,))
        return cur.rowcount > 0

    def list(
        self, *, offset: int = 0, limit: int = 50, statuses: Iterable[str] | None = None, search: str | None = None
    ) -> list[RunRecord]:
        """Runs, newest first (`search`: a substring of the name or the id)."""
        where, args = _where(statuses, search)
        sql = f"SELECT * FROM runs{where}"
        sql += " ORDER BY created DESC, id LIMIT ? OFFSET ?"
        args += [limit, offset]
        with self._lock:
            rows = self._db.execute(sql, args).fetchall()
        return [self._from_row(r) for r in rows]

    def count(self, *, statuses: Iterable[str] | None = None, search: str | None = None) -> int:
        """How many runs (with one of `statuses`, matching `search`)."""
        where, args = _where(statuses, search)
        sql = f"SELECT COUNT(*) FROM runs{where}"
        with self._lock:
            return int(self._db.execute(sql, args).fetchone()[0])


def _add_columns(db: sqlite3.Connection) -> None:
    """Add the columns of `_ADDED_COLUMNS` a file made by an older version lacks."""
    have = {row[1] for row in db.execute("PRAGMA table_info(runs)")}
    for name, kind in _ADDED_COLUMNS.items():
        if name not in have:
            db.execute(f"ALTER TABLE runs ADD COLUMN {name} {kind}")


def _where(statuses: Iterable[str] | None, search: str | None) -> tuple[str, list[Any]]:
    """The WHERE clause (with its arguments) of a status filter and a name/id substring search."""
    clauses: list[str] = []
    args: list[Any] = []
    if statuses is not None:
        st = list(statuses)
        clauses.append(f"status IN ({', '.join('?' for _ in st)})")
        args += st
    if search:
        pattern = "%" + search.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_") + "%"
        clauses.append("(name LIKE ? ESCAPE '\\' OR id LIKE ? ESCAPE '\\')")
        args += [pattern, pattern]
    return (" WHERE " + " AND ".join(clauses)) if clauses else "", args
