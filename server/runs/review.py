"""Review of a run from its MCAP log: a per-log index (decimated series, events, edits) and frames at time t.

The index is built in one streaming pass over the log (one chunk in memory at a time), kept in memory (LRU)
and saved next to the log (`<id>.mcap.review.npz`) so it is built once per log. A frame at time t is read
from the log through its chunk index (the summary section): only the chunks around t are decompressed. The
log itself is read by the engine's reader (`rsv_engine.log.logfile.IndexedLog`).
"""

from __future__ import annotations

import json
import re
import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import numpy.typing as npt

from rsv_engine.control.modes import MODE_NAMES
from rsv_engine.log.logfile import IndexedLog, LogError

__all__ = [
    "MAX_INDEX_SAMPLES",
    "MODES",
    "ReviewIndex",
    "ReviewCache",
    "build_index",
    "downsample",
    "frame_at",
    "log_edits",
]

MAX_INDEX_SAMPLES = 6000  # samples kept per vehicle in the index (1 h -> one every 0.6 s)
MODES = MODE_NAMES
INDEX_VERSION = 2
COVERAGE_LOOKBACK_S = 5.0  # a frame's cells: the latest /coverage at most this long before t (CVT rate >= 0.2 Hz)
_H_RE = re.compile(rb'"H":\s*(-?[0-9][0-9.eE+-]*|null)')

FloatArray = npt.NDArray[np.float64]


class _FleetVehicle(msgspec.Struct):
    id: str
    mode: str
    x: float | None
    y: float | None
    E: float | None
    h_en: float | None


class _Fleet(msgspec.Struct):
    """A /fleet message: columnar (id, mode, x, ... arrays), or per-vehicle records in logs written before
    the columnar format. Only what the index keeps is decoded (msgspec skips the other fields)."""

    t_s: float
    vehicles: list[_FleetVehicle] | None = None
    id: list[str] | None = None
    mode: list[str] | None = None
    x: list[float | None] | None = None
    y: list[float | None] | None = None
    E: list[float | None] | None = None
    h_en: list[float | None] | None = None


_fleet_decoder = msgspec.json.Decoder(_Fleet)
_decode = msgspec.json.decode


@dataclass
class ReviewIndex:
    """The decimated content of one log. Arrays (K, N) are float32 over the K samples and the N vehicles."""

    path: Path
    key: tuple[int, int]  # (size, mtime_ns) of the log it was built from
    ids: list[str]
    t: FloatArray  # (K,) s
    x: npt.NDArray[np.float32]
    y: npt.NDArray[np.float32]
    E: npt.NDArray[np.float32]
    h_en: npt.NDArray[np.float32]
    mode: npt.NDArray[np.int8]  # (K, N) index into MODES (-1 unknown)
    H_t: FloatArray  # (M,) s
    H: FloatArray  # (M,)
    t_end_s: float
    fleet_rate_hz: float | None
    n_fleet: int  # /fleet messages in the log
    events: list[dict[str, Any]] = field(default_factory=list)  # {"t_s", "level", "vehicle", "message"}
    summary: Any = field(default=None, repr=False)  # the log's mcap Summary, read on the first frame
    edits: list[dict[str, Any]] = field(default_factory=list)  # {"t_s", "step", "edit"}
    scenario: dict[str, Any] | None = None

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in (self.t, self.x, self.y, self.E, self.h_en, self.mode, self.H_t, self.H))

    def sample_at(self, t: float) -> int:
        """Index of the last sample at or before `t` (0 if none)."""
        return max(int(np.searchsorted(self.t, t, side="right")) - 1, 0)


def _key(path: Path) -> tuple[int, int]:
    st = path.stat()
    return (st.st_size, st.st_mtime_ns)


def _sidecar(path: Path) -> Path:
    return path.with_name(path.name + ".review.npz")


def _float(v: float | None) -> float:
    return np.nan if v is None else v


def _readable(path: Path, exc: LogError) -> LogError:
    """The reader's error naming the log by its file name only (the data directory is the server's business)."""
    return type(exc)(str(exc).replace(str(path), path.name))


def build_index(path: Path, *, max_samples: int = MAX_INDEX_SAMPLES) -> ReviewIndex:
    """One pass over a finished log (it needs the summary section: recover a cut log first).

    Raises LogError (naming the file) for a log that is empty, cut or damaged."""
    key = _key(path)
    try:
        with IndexedLog(path) as log:
            return _build(log, key, max_samples)
    except LogError as exc:
        raise _readable(path, exc) from None


def _build(log: IndexedLog, key: tuple[int, int], max_samples: int) -> ReviewIndex:
    path = log.path
    t_end = log.t_end_s
    n_fleet = log.counts().get("/fleet", 0)
    rsv = log.metadata().get("rsv", {})
    rate = float(rsv["fleet_rate_hz"]) if "fleet_rate_hz" in rsv else None
    # Keep one /fleet sample every `step` s at most (all of them for short logs).
    step = t_end / max_samples if n_fleet > max_samples else 0.0
    # Arrays (K, N) filled in place: Python lists of 6000 x 200 floats would cost ~200 MB.
    cap = min(n_fleet, max_samples + 2) if n_fleet else max_samples + 2
    ts: list[float] = []
    ids: list[str] = []
    arrays: dict[str, Any] = {}
    H_t: list[float] = []
    H: list[float] = []
    events: list[dict[str, Any]] = []
    edits: list[dict[str, Any]] = []
    scenario: dict[str, Any] | None = None
    next_fleet = next_cov = -np.inf
    code = {m: k for k, m in enumerate(MODES)}
    for topic, t_ns, data in log.messages(["/fleet", "/coverage", "/events", "/params", "/scenario"]):
        t = t_ns * 1e-9
        if topic == "/fleet":
            if t < next_fleet:
                continue
            next_fleet = t + step
            fleet = _fleet_decoder.decode(data)
            cols: dict[str, list[Any]]
            if fleet.vehicles is not None:  # per-vehicle records
                vs = fleet.vehicles
                cols = {"id": [v.id for v in vs], "mode": [v.mode for v in vs], "x": [v.x for v in vs],
                        "y": [v.y for v in vs], "E": [v.E for v in vs], "h_en": [v.h_en for v in vs]}
            else:
                cols = {"id": fleet.id or [], "mode": fleet.mode or [], "x": fleet.x or [], "y": fleet.y or [],
                        "E": fleet.E or [], "h_en": fleet.h_en or []}
            if not ids:
                ids = list(cols["id"])
                arrays = {k: np.full((cap, len(ids)), np.nan, dtype=np.float32) for k in ("x", "y", "E", "h_en")}
                arrays["mode"] = np.full((cap, len(ids)), -1, dtype=np.int8)
            if any(len(cols[name]) != len(ids) for name in cols):
                continue  # a fleet of another size cannot share the arrays (never written by the engine)
            k = len(ts)
            if k == cap:  # more samples than planned (uneven message times): grow by half
                cap += cap // 2 + 1
                arrays = {name: np.resize(a, (cap, len(ids))) for name, a in arrays.items()}
            ts.append(t)
            for name in ("x", "y", "E", "h_en"):
                arrays[name][k] = [_float(v) for v in cols[name]]
            arrays["mode"][k] = [code.get(m, -1) for m in cols["mode"]]
        elif topic == "/coverage":
            if t < next_cov:
                continue
            next_cov = t + step
            m = _H_RE.search(data[:256])
            if m is not None:
                H_t.append(t)
                H.append(np.nan if m.group(1) == b"null" else float(m.group(1)))
        elif topic == "/events":
            rec = _decode(data)
            level = int(rec.get("level", 2))
            who = rec.get("name") or None
            events.append({"t_s": t, "level": "warning" if level >= 3 else "info",
                           "vehicle": None if who == "fleet" else who,
                           "message": rec.get("message", "")})  # fmt: skip
        elif topic == "/params":
            edits.append(_decode(data))
        elif topic == "/scenario" and scenario is None:
            scenario = _decode(data)
    n = len(ids)
    K = len(ts)

    def col(name: str, dtype: Any) -> Any:
        if not arrays:
            return np.zeros((0, n), dtype=dtype)
        return np.ascontiguousarray(arrays[name][:K])

    return ReviewIndex(
        path=path, key=key, ids=ids, t=np.asarray(ts, dtype=float),
        x=col("x", np.float32), y=col("y", np.float32), E=col("E", np.float32), h_en=col("h_en", np.float32),
        mode=col("mode", np.int8), H_t=np.asarray(H_t, dtype=float), H=np.asarray(H, dtype=float),
        t_end_s=t_end, fleet_rate_hz=rate, n_fleet=n_fleet, events=events, edits=edits, scenario=scenario,
    )  # fmt: skip


def save_index(index: ReviewIndex, target: Path) -> None:
    """Write the index as a .npz (arrays) with its JSON parts (ids, events, edits) inside."""
    meta = {
        "version": INDEX_VERSION, "key": list(index.key), "ids": index.ids, "t_end_s": index.t_end_s,
        "fleet_rate_hz": index.fleet_rate_hz, "n_fleet": index.n_fleet, "events": index.events,
        "edits": index.edits, "scenario": index.scenario,
    }  # fmt: skip
    tmp = target.with_name(target.name + ".tmp.npz")
    np.savez(tmp, t=index.t, x=index.x, y=index.y, E=index.E, h_en=index.h_en, mode=index.mode,
             H_t=index.H_t, H=index.H, meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8))  # fmt: skip
    tmp.replace(target)


def load_index(path: Path, source: Path) -> ReviewIndex | None:
    """The saved index of `source`, or None if missing, stale (the log changed) or of another version."""
    try:
        with np.load(path) as z:
            meta = json.loads(z["meta"].tobytes())
            if meta.get("version") != INDEX_VERSION or tuple(meta["key"]) != _key(source):
                return None
            arrays = {k: z[k] for k in ("t", "x", "y", "E", "h_en", "mode", "H_t", "H")}
    except (OSError, ValueError, KeyError):
        return None
    return ReviewIndex(
        path=source, key=tuple(meta["key"]), ids=meta["ids"], t_end_s=meta["t_end_s"],
        fleet_rate_hz=meta["fleet_rate_hz"], n_fleet=meta["n_fleet"], events=meta["events"],
        edits=meta["edits"], scenario=meta["scenario"], **arrays,
    )  # fmt: skip


class ReviewCache:
    """Indexes by log path: in memory (LRU of `size`) and on disk next to the log; built once per log."""

    def __init__(self, size: int = 6) -> None:
        self.size = size
        self._lock = threading.Lock()
        self._building: dict[Path, threading.Lock] = {}
        self._items: OrderedDict[Path, ReviewIndex] = OrderedDict()

    def get(self, path: Path, *, persist: bool = True) -> ReviewIndex:
        """The index of the finished log `path` (built, or loaded from its sidecar, on first use)."""
        with self._lock:
            idx = self._items.get(path)
            if idx is not None and idx.key == _key(path):
                self._items.move_to_end(path)
                return idx
            build_lock = self._building.setdefault(path, threading.Lock())
        with build_lock:  # one build per log at a time; the others wait for it
            with self._lock:
                idx = self._items.get(path)
                if idx is not None and idx.key == _key(path):
                    return idx
            idx = load_index(_sidecar(path), path) if persist else None
            if idx is None:
                idx = build_index(path)
                if persist:
                    try:
                        save_index(idx, _sidecar(path))
                    except OSError:
                        pass  # a read-only data dir: the in-memory index still serves
            with self._lock:
                self._items[path] = idx
                self._items.move_to_end(path)
                while len(self._items) > self.size:
                    self._items.popitem(last=False)
                self._building.pop(path, None)
            return idx

    def forget(self, path: Path) -> None:
        """Drop the index of `path` (memory and sidecar), e.g. when its run is deleted."""
        with self._lock:
            self._items.pop(path, None)
        _sidecar(path).unlink(missing_ok=True)


def downsample(n: int, max_points: int) -> npt.NDArray[np.intp]:
    """Indices of at most `max_points` of `n` samples, evenly spread, first and last included."""
    if n <= max_points:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, max_points).round().astype(np.intp))


def _clean(a: npt.NDArray[Any], decimals: int = 3) -> list[Any]:
    """A float array as a JSON list (NaN -> None)."""
    out = np.round(a.astype(float), decimals)
    return [None if v != v else v for v in out.tolist()]


def series(index: ReviewIndex, *, max_points: int, t0: float | None = None, t1: float | None = None) -> dict[str, Any]:
    """E_i(t), h_en_i(t), H(t) between t0 and t1 with at most `max_points` samples each (evenly picked)."""
    lo = 0 if t0 is None else int(np.searchsorted(index.t, t0, side="left"))
    hi = len(index.t) if t1 is None else int(np.searchsorted(index.t, t1, side="right"))
    pick = lo + downsample(hi - lo, max_points)
    hlo = 0 if t0 is None else int(np.searchsorted(index.H_t, t0, side="left"))
    hhi = len(index.H_t) if t1 is None else int(np.searchsorted(index.H_t, t1, side="right"))
    hpick = hlo + downsample(hhi - hlo, max_points)
    finite = index.H[np.isfinite(index.H)]
    return {
        "ids": index.ids,
        "t": _clean(index.t[pick], 3),
        "E": [_clean(index.E[pick, i], 2) for i in range(len(index.ids))],
        "h_en": [_clean(index.h_en[pick, i], 2) for i in range(len(index.ids))],
        "H_t": _clean(index.H_t[hpick], 3),
        "H": _clean(index.H[hpick], 6),
        "H0": float(finite[0]) if finite.size else None,
        "t_end_s": index.t_end_s,
        "n_samples": int(len(index.t)),
        "n_fleet_messages": index.n_fleet,
    }


def frame_at(index: ReviewIndex, t: float, *, trail_s: float = 30.0, trail_points: int = 60) -> dict[str, Any]:
    """The state at time t: the last /fleet message at or before t and the cells of the last /coverage
    (read through the chunk index), with trails of the last `trail_s` seconds from the index."""
    t = min(max(t, 0.0), index.t_end_s)
    end = int(round(t * 1e9))
    fleet: dict[str, Any] | None = None
    coverage: dict[str, Any] | None = None
    try:
        # The summary (chunk index) is read once per index: re-reading it costs ~0.1 s on a 1 GB log.
        with IndexedLog(index.path, summary=index.summary) as log:
            index.summary = log.summary
            for topic, t_ns, data in log.messages(["/fleet", "/coverage"], end_s=t, reverse=True):
                if topic == "/fleet" and fleet is None:
                    fleet = _decode(data)
                elif topic == "/coverage" and coverage is None:
                    coverage = _decode(data)
                if fleet is not None and (coverage is not None or t_ns < end - COVERAGE_LOOKBACK_S * 1e9):
                    break
    except LogError as exc:
        raise _readable(index.path, exc) from None
    vehicles = []
    if fleet is not None:
        keys = ("id", "mode", "x", "y", "psi_b", "psi", "U", "E", "h_en", "target")
        if "vehicles" in fleet:  # per-vehicle records (logs before the columnar /fleet)
            vehicles = [{k: v.get(k) for k in keys} for v in fleet["vehicles"]]
        else:
            n = len(fleet.get("id", []))
            vehicles = [{k: (fleet.get(k) or [None] * n)[i] for k in keys} for i in range(n)]
    cells, centroids = [], []
    if coverage is not None:
        for c in coverage.get("cells", []):
            cells.append({"id": c.get("id"), "rings": c.get("rings", [])})
            centroids.append({"id": c.get("id"), "p": c.get("centroid")})
    k = index.sample_at(t)
    k0 = int(np.searchsorted(index.t, t - trail_s, side="left"))
    pick = k0 + downsample(max(k + 1 - k0, 0), trail_points)
    pts = np.round(np.stack([index.x[pick], index.y[pick]], axis=-1).astype(float), 2).transpose(1, 0, 2)  # (N, P, 2)
    trails = dict(zip(index.ids, pts.tolist(), strict=True))  # NaN (no sample) -> null, skipped by the page
    return {
        "type": "review_frame",
        "t_s": round(float(fleet["t_s"]) if fleet else t, 6),
        "t_requested_s": t,
        "H": None if coverage is None else coverage.get("H"),
        "vehicles": vehicles,
        "cells": cells,
        "centroids": centroids,
        "trails": trails,
        "n_events_before": sum(1 for e in index.events if e["t_s"] <= t),
        "n_edits_before": sum(1 for e in index.edits if e.get("t_s", 0.0) <= t),
    }


def log_edits(path: Path) -> list[dict[str, Any]]:
    """The /params records of a finished log (through the chunk index: only chunks holding edits are read)."""
    with IndexedLog(path) as log:
        return [edit for _, edit in log.decoded("/params")]
