"""Run registry: one SQLite file (WAL) in the data dir; the source of truth that survives restarts."""

from __future__ import annotations

import json
import logging
import os
import sqlite3
import threading
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

__all__ = ["REBUILD_HINT", "RegistryError", "RunRecord", "Registry"]

log = logging.getLogger(__name__)

REBUILD_HINT = "move it aside, or run `rsv serve --rebuild-registry` to rebuild it from the run logs"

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


class RegistryError(Exception):
    """The registry file cannot be used; `str(exc)` is one line naming the file and the fix."""


class Registry:
    """Thread-safe access to the runs table (one connection guarded by a lock; WAL journal).

    `logs_dir`: where the run logs live; a zero-length or missing registry next to existing logs is refused
    (RegistryError) instead of silently starting empty.
    """

    def __init__(self, path: Path, *, logs_dir: Path | None = None) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._lock = threading.Lock()
        _refuse_empty_next_to_logs(path, logs_dir)
        self._db = _open_checked(path)
        self._db.row_factory = sqlite3.Row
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

    def _decode(self, row: sqlite3.Row) -> RunRecord | None:
        """`_from_row`, or None (with a warning) for a row that does not decode: one bad row spoils nothing else."""
        try:
            return self._from_row(row)
        except (ValueError, TypeError, KeyError) as exc:
            rid = row["id"] if "id" in row.keys() else "?"
            log.warning("registry %s: run %s skipped, its row does not decode (%s: %s)", self.path, rid,
                        type(exc).__name__, exc)  # fmt: skip
            return None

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
            old = None if cur is None else self._decode(cur)
            if old is None:
                return None
            rec = old.with_(**changes)
            row = self._to_row(rec)
            sets = ", ".join(f"{k} = :{k}" for k in row if k != "id")
            self._db.execute(f"UPDATE runs SET {sets} WHERE id = :id", row)
            return rec

    def get(self, run_id: str) -> RunRecord | None:
        """The run, or None."""
        with self._lock:
            row = self._db.execute("SELECT * FROM runs WHERE id = ?", (run_id,)).fetchone()
        return None if row is None else self._decode(row)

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
        return [rec for r in rows if (rec := self._decode(r)) is not None]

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


# --- corruption handling (the file is the only copy of what the logs do not hold) -----------------------


def _n_logs(logs_dir: Path | None) -> int:
    if logs_dir is None or not logs_dir.is_dir():
        return 0
    return sum(1 for _ in logs_dir.glob("*.mcap"))


def _refuse_empty_next_to_logs(path: Path, logs_dir: Path | None) -> None:
    """RegistryError if the registry is missing or empty while run logs exist (a lost registry, not a new one)."""
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        size = None
    except OSError as exc:
        raise RegistryError(f"run registry {path} is unreadable ({exc.strerror}): {REBUILD_HINT}") from None
    if size:
        return
    n = _n_logs(logs_dir)
    if n:
        what = "missing" if size is None else "empty (0 bytes)"
        raise RegistryError(f"run registry {path} is {what} but {logs_dir} holds {n} run log(s): {REBUILD_HINT}")


def _open_checked(path: Path) -> sqlite3.Connection:
    """Open the registry (WAL, schema) and check its pages; RegistryError in one line otherwise."""
    if path.exists() and not os.access(path, os.R_OK | os.W_OK):
        raise RegistryError(f"run registry {path} is not readable and writable by this user: fix its permissions, "
                            f"or {REBUILD_HINT}")  # fmt: skip
    db: sqlite3.Connection | None = None
    try:
        db = sqlite3.connect(path, check_same_thread=False, isolation_level=None, timeout=10.0)
        db.execute("PRAGMA journal_mode=WAL")
        db.execute("PRAGMA synchronous=NORMAL")
        problems = [r[0] for r in db.execute("PRAGMA quick_check").fetchall()]
        if problems != ["ok"]:
            raise sqlite3.DatabaseError(f"integrity check: {problems[0]}")
        db.executescript(_SCHEMA)
        db.execute("SELECT id, created FROM runs LIMIT 1").fetchall()
    except sqlite3.Error as exc:
        if db is not None:
            db.close()
        raise RegistryError(f"run registry {path} is corrupt or unreadable ({exc}): {REBUILD_HINT}") from None
    return db
