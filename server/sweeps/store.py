"""Sweep records: tables `sweeps` and `sweep_runs` in the registry's SQLite file (WAL), one connection + a lock."""

from __future__ import annotations

import builtins
import json
import logging
import sqlite3
from dataclasses import dataclass, field, replace
from datetime import datetime
from typing import Any

from server.core.db import LockedSqlite
from server.runs.registry import utcnow

__all__ = ["SweepRecord", "SweepStore"]

log = logging.getLogger(__name__)

STATUSES = ("queued", "running", "finished", "cancelled", "interrupted", "failed")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS sweeps (
    id TEXT PRIMARY KEY,
    name TEXT NOT NULL,
    status TEXT NOT NULL,
    created TEXT NOT NULL,
    updated TEXT NOT NULL,
    spec TEXT NOT NULL,
    logs TEXT NOT NULL,
    total INTEGER NOT NULL,
    done INTEGER NOT NULL DEFAULT 0,
    failed INTEGER NOT NULL DEFAULT 0,
    eta_s REAL,
    error TEXT,
    columns TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS sweeps_created ON sweeps (created);
CREATE TABLE IF NOT EXISTS sweep_runs (
    sweep_id TEXT NOT NULL,
    idx INTEGER NOT NULL,
    key TEXT NOT NULL,
    status TEXT NOT NULL,
    row TEXT NOT NULL,
    PRIMARY KEY (sweep_id, idx)
);
"""


@dataclass(frozen=True)
class SweepRecord:
    """One row of `sweeps`; `spec` is the sweep as posted, `columns` its axis column names."""

    id: str
    name: str
    status: str
    created: datetime
    updated: datetime
    spec: dict[str, Any]
    logs: str
    total: int
    columns: list[str] = field(default_factory=list)
    done: int = 0
    failed: int = 0
    eta_s: float | None = None
    error: str | None = None


class SweepStore(LockedSqlite):
    """Thread-safe access to the sweep tables."""

    SCHEMA = _SCHEMA

    @staticmethod
    def _from_row(row: sqlite3.Row) -> SweepRecord:
        d = dict(row)
        d["created"] = datetime.fromisoformat(d["created"])
        d["updated"] = datetime.fromisoformat(d["updated"])
        d["spec"] = json.loads(d["spec"])
        d["columns"] = json.loads(d["columns"])
        ok = (d["status"] in STATUSES and isinstance(d["spec"], dict) and isinstance(d["columns"], list)
              and all(isinstance(c, str) for c in d["columns"]) and isinstance(d["name"], str)
              and isinstance(d["logs"], str) and all(type(d[k]) is int for k in ("total", "done", "failed"))
              and (d["eta_s"] is None or isinstance(d["eta_s"], int | float))
              and (d["error"] is None or isinstance(d["error"], str)))
        if not ok:
            raise TypeError("a field has the wrong type or value")
        return SweepRecord(**d)

    @classmethod
    def _decode(cls, row: sqlite3.Row) -> SweepRecord | None:
        """`_from_row`, or None with a warning: a bad row is an unknown sweep and is skipped from the list."""
        try:
            return cls._from_row(row)
        except (ValueError, TypeError, KeyError, RecursionError) as exc:
            log.warning("sweep %s skipped: its row does not decode (%s: %s)", str(dict(row).get("id"))[:40],
                        type(exc).__name__, str(exc)[:200])
            return None

    @staticmethod
    def _row_or_skip(text: Any, sweep_id: str) -> dict[str, Any] | None:
        try:
            row = json.loads(text)
            if isinstance(row, dict):
                return row
        except (ValueError, TypeError, RecursionError):
            pass
        log.warning("sweep %s: a row of its table does not decode, skipped", sweep_id)
        return None

    def create(self, rec: SweepRecord, rows: list[dict[str, Any]]) -> None:
        """Insert a sweep and its pending rows (one transaction)."""
        with self._lock:
            self._db.execute("BEGIN")
            try:
                self._db.execute(
                    "INSERT INTO sweeps (id, name, status, created, updated, spec, logs, total, done, failed, eta_s,"
                    " error, columns) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (rec.id, rec.name, rec.status, rec.created.isoformat(), rec.updated.isoformat(),
                     json.dumps(rec.spec), rec.logs, rec.total, rec.done, rec.failed, rec.eta_s, rec.error,
                     json.dumps(rec.columns)),
                )
                self._db.executemany(
                    "INSERT INTO sweep_runs (sweep_id, idx, key, status, row) VALUES (?, ?, ?, ?, ?)",
                    [(rec.id, r["index"], r["key"], r["status"], json.dumps(r)) for r in rows],
                )
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise

    def get(self, sweep_id: str) -> SweepRecord | None:
        with self._lock:
            row = self._db.execute("SELECT * FROM sweeps WHERE id = ?", (sweep_id,)).fetchone()
        return None if row is None else self._decode(row)

    def list(self, *, offset: int = 0, limit: int = 50) -> tuple[list[SweepRecord], int]:
        """A page of sweeps (newest first) and the total."""
        with self._lock:
            rows = self._db.execute("SELECT * FROM sweeps ORDER BY created DESC LIMIT ? OFFSET ?",
                                    (limit, offset)).fetchall()
            total = self._db.execute("SELECT COUNT(*) FROM sweeps").fetchone()[0]
        return [rec for r in rows if (rec := self._decode(r)) is not None], int(total)

    def update(self, sweep_id: str, **changes: Any) -> SweepRecord | None:
        """Change fields of a sweep (sets `updated`)."""
        rec = self.get(sweep_id)
        if rec is None:
            return None
        rec = replace(rec, updated=utcnow(), **changes)
        with self._lock:
            self._db.execute(
                "UPDATE sweeps SET status = ?, updated = ?, done = ?, failed = ?, eta_s = ?, error = ? WHERE id = ?",
                (rec.status, rec.updated.isoformat(), rec.done, rec.failed, rec.eta_s, rec.error, sweep_id),
            )
        return rec

    def put_row(self, sweep_id: str, row: dict[str, Any]) -> None:
        """Replace the table row of one run."""
        with self._lock:
            self._db.execute("UPDATE sweep_runs SET status = ?, row = ? WHERE sweep_id = ? AND idx = ?",
                             (row["status"], json.dumps(row), sweep_id, row["index"]))

    def rows(self, sweep_id: str) -> builtins.list[dict[str, Any]]:
        """The table, in run order."""
        with self._lock:
            got = self._db.execute("SELECT row FROM sweep_runs WHERE sweep_id = ? ORDER BY idx",
                                   (sweep_id,)).fetchall()
        return [row for r in got if (row := self._row_or_skip(r[0], sweep_id)) is not None]

    def row(self, sweep_id: str, index: int) -> dict[str, Any] | None:
        with self._lock:
            got = self._db.execute("SELECT row FROM sweep_runs WHERE sweep_id = ? AND idx = ?",
                                   (sweep_id, index)).fetchone()
        return None if got is None else self._row_or_skip(got[0], sweep_id)

    def delete(self, sweep_id: str) -> bool:
        with self._lock:
            self._db.execute("DELETE FROM sweep_runs WHERE sweep_id = ?", (sweep_id,))
            cur = self._db.execute("DELETE FROM sweeps WHERE id = ?", (sweep_id,))
        return cur.rowcount > 0

    def active(self) -> builtins.list[SweepRecord]:
        """Sweeps recorded as queued or running (left so by a server that stopped)."""
        with self._lock:
            rows = self._db.execute("SELECT * FROM sweeps WHERE status IN ('queued', 'running')").fetchall()
        return [rec for r in rows if (rec := self._decode(r)) is not None]
