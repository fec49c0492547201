"""One SQLite connection shared by a store's threads: the common opening of the service's side tables."""

from __future__ import annotations

import sqlite3
import threading
from pathlib import Path

__all__ = ["LockedSqlite"]


class LockedSqlite:
    """A store on one SQLite file (WAL, autocommit, Row rows) whose methods serialise on `self._lock`.

    Subclasses give their tables as `SCHEMA` (an idempotent `CREATE TABLE IF NOT EXISTS ...` script)."""

    SCHEMA = ""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._db = sqlite3.connect(path, check_same_thread=False, isolation_level=None, timeout=10.0)
        self._db.row_factory = sqlite3.Row
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.executescript(self.SCHEMA)

    def close(self) -> None:
        with self._lock:
            self._db.close()
