"""Saved plans: named scenarios in a `scenarios` table of the registry's SQLite file, and plan-time warnings."""

from __future__ import annotations

import json
import logging
import math
import sqlite3
import uuid
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from rsv_engine.mission.scenario import Scenario
from server.core.db import LockedSqlite
from server.runs.registry import utcnow

__all__ = ["PLAN_ID_RE", "PlanRecord", "PlanStore", "plan_warnings"]

log = logging.getLogger(__name__)

PLAN_ID_RE = r"^[0-9a-f]{32}$"

# Its own table (and connection) in the registry's file: the runs table and its corruption handling stay the
# registry's business; SQLite in WAL mode serialises the writers of both connections.
_SCHEMA = """
CREATE TABLE IF NOT EXISTS scenarios (
    id TEXT PRIMARY KEY,
    name TEXT NOT NULL,
    description TEXT NOT NULL DEFAULT '',
    created TEXT NOT NULL,
    updated TEXT NOT NULL,
    scenario TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS scenarios_updated ON scenarios (updated);
"""


@dataclass(frozen=True)
class PlanRecord:
    """One saved plan: a name and a full scenario (stored as its JSON dump)."""

    id: str
    name: str
    description: str
    created: datetime
    updated: datetime
    scenario: dict[str, Any]


class PlanStore(LockedSqlite):
    """Thread-safe CRUD of saved plans (one connection guarded by a lock)."""

    SCHEMA = _SCHEMA

    @staticmethod
    def _from_row(row: sqlite3.Row) -> PlanRecord:
        d = dict(row)
        scenario = json.loads(d["scenario"])
        if not isinstance(scenario, dict) or not all(isinstance(d[k], str) for k in ("id", "name", "description")):
            raise TypeError("the row's fields have the wrong types")
        return PlanRecord(
            id=d["id"],
            name=d["name"],
            description=d["description"],
            created=datetime.fromisoformat(d["created"]),
            updated=datetime.fromisoformat(d["updated"]),
            scenario=scenario,
        )

    @classmethod
    def _decode(cls, row: sqlite3.Row, *, full: bool = False) -> PlanRecord | None:
        """`_from_row`, or None with a warning for a row that does not decode (`full`: nor validates as a
        scenario); one bad row is an unknown plan on its own and is skipped from the list."""
        try:
            rec = cls._from_row(row)
            if full:
                Scenario.model_validate(rec.scenario)
            return rec
        except (ValueError, TypeError, KeyError, RecursionError) as exc:  # ValidationError, JSON, dates
            log.warning("plan %s skipped: its row in the scenarios table is invalid (%s: %s)",
                        str(dict(row).get("id"))[:40], type(exc).__name__, str(exc)[:200])
            return None

    def create(self, name: str, scenario: Scenario, description: str = "") -> PlanRecord:
        now = utcnow().isoformat()
        rec_id = uuid.uuid4().hex
        text = json.dumps(scenario.model_dump(mode="json"), separators=(",", ":"))
        with self._lock:
            self._db.execute(
                "INSERT INTO scenarios (id, name, description, created, updated, scenario) VALUES (?, ?, ?, ?, ?, ?)",
                (rec_id, name, description, now, now, text),
            )
        rec = self.get(rec_id)
        assert rec is not None
        return rec

    def get(self, plan_id: str) -> PlanRecord | None:
        with self._lock:
            row = self._db.execute("SELECT * FROM scenarios WHERE id = ?", (plan_id,)).fetchone()
        return None if row is None else self._decode(row, full=True)

    def update(
        self, plan_id: str, *, name: str | None = None, scenario: Scenario | None = None, description: str | None = None
    ) -> PlanRecord | None:
        sets: dict[str, Any] = {"updated": utcnow().isoformat()}
        if name is not None:
            sets["name"] = name
        if description is not None:
            sets["description"] = description
        if scenario is not None:
            sets["scenario"] = json.dumps(scenario.model_dump(mode="json"), separators=(",", ":"))
        cols = ", ".join(f"{k} = :{k}" for k in sets)
        with self._lock:
            cur = self._db.execute(f"UPDATE scenarios SET {cols} WHERE id = :id", {**sets, "id": plan_id})
        return self.get(plan_id) if cur.rowcount else None

    def delete(self, plan_id: str) -> bool:
        with self._lock:
            cur = self._db.execute("DELETE FROM scenarios WHERE id = ?", (plan_id,))
        return cur.rowcount > 0

    def list(self, *, offset: int = 0, limit: int = 100, search: str | None = None) -> tuple[list[PlanRecord], int]:
        """A page of plans (most recently updated first) and the total matching `search` (in the name)."""
        where, args = "", []
        if search:
            where, args = " WHERE name LIKE ? ESCAPE '\\'", [f"%{_like_escape(search)}%"]
        with self._lock:
            rows = self._db.execute(
                f"SELECT * FROM scenarios{where} ORDER BY updated DESC, id LIMIT ? OFFSET ?", [*args, limit, offset]
            ).fetchall()
            total = int(self._db.execute(f"SELECT COUNT(*) FROM scenarios{where}", args).fetchone()[0])
        return [rec for r in rows if (rec := self._decode(r)) is not None], total


def _like_escape(text: str) -> str:
    return text.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_")


def _rings(scenario: Scenario) -> list[list[tuple[float, float]]]:
    """Exterior and hole rings of the region, whatever form it has (a list of points or exterior + holes)."""
    region: Any = scenario.region
    if hasattr(region, "exterior"):
        return [list(region.exterior), *(list(h) for h in region.holes)]
    return [list(region)]


def plan_warnings(scenario: Scenario) -> list[dict[str, Any]]:
    """What a planner should know before running: `[{"loc": [...], "msg": ..., "level": "warning"|"danger"}]`.

    - a vehicle whose margin h_en(0) = E0 - E_min - eps(p0) is at or below the return trigger starts by heading
      home (below 0: it cannot reach its dock with its reserve left);
    - a dock from which part of the area is out of reach on a full battery: eps(p) > E_max - E_min there.
    Distances are straight lines [reading]: around islands the path home is longer, so these warnings are a
    lower bound on the trouble (the engine's geodesic eps decides at run time).
    """
    out: list[dict[str, Any]] = []
    b = scenario.battery
    slope = b.discharge_mv_per_s / b.return_speed_m_per_s  # mV per m travelled home
    stations = {s.id: s for s in scenario.stations}
    trigger = scenario.gains.barrier.trigger_mv
    for k, v in enumerate(scenario.vehicles):
        s = stations.get(v.station)
        if s is None:
            continue
        dist = math.dist(v.position, s.position)
        eps = b.reserve_mv + slope * max(dist - s.radius_m, 0.0)
        h_en = v.energy_mv - b.e_min_mv - eps
        if h_en < 0:
            out.append({"loc": ["vehicles", k], "level": "danger",
                        "msg": f"{v.id} cannot reach dock {s.id} with its reserve: margin h_en(0) = {h_en:.0f} mV"})
        elif h_en <= trigger:
            out.append({"loc": ["vehicles", k], "level": "warning",
                        "msg": f"{v.id} starts below its return threshold (h_en(0) = {h_en:.1f} mV <= "
                               f"{trigger:g} mV): it heads home at once"})  # fmt: skip
    usable = b.e_max_mv - b.e_min_mv - b.reserve_mv
    reach = usable / slope if slope > 0 else math.inf  # m from the charging disk on a full battery
    vertices = [p for ring in _rings(scenario)[:1] for p in ring]
    for k, s in enumerate(scenario.stations):
        far = max(vertices, key=lambda p: math.dist(p, s.position))
        d = math.dist(far, s.position) - s.radius_m
        if d > reach:
            msg = (f"dock {s.id}: the area reaches {d:.0f} m away, beyond a full battery's range of {reach:.0f} m "
                   f"with the reserve kept (e.g. at [{far[0]:.0f}, {far[1]:.0f}])")  # fmt: skip
            out.append({"loc": ["stations", k], "level": "warning", "msg": msg})
    return out
