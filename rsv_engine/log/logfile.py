"""The run-log format and its readers: the one place that parses our MCAP logs.

Two ways in: a full pass in file order (`load_log`, `log_info`, `recover`), which reads a log cut by a crash
up to its cut; and `IndexedLog`, which reads a finished log through its summary section (the chunk index),
decompressing only the chunks that hold the topics and times asked for (the review of long logs).
"""

from __future__ import annotations

import bisect
import gc
import hashlib
import json
import os
import struct
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from mcap.exceptions import EndOfFile, McapError, RecordLengthLimitExceeded
from mcap.reader import SeekingReader
from mcap.records import Attachment, Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.summary import Summary
from mcap.writer import CompressionType, Writer

from rsv_engine.sim.fingerprint import engine_fingerprint
from rsv_engine.sim.fingerprint import package_version as engine_version

try:
    import msgspec

    _decode: Callable[[bytes], Any] = msgspec.json.decode
except ImportError:  # pragma: no cover
    _decode = json.loads

try:
    from zstandard import ZstdError
except ImportError:  # pragma: no cover
    ZstdError = McapError  # type: ignore[assignment,misc]

__all__ = [
    "DEFAULT_CHUNK_SIZE_BYTES",
    "FLEET_DECIMALS",
    "FLEET_SCALARS",
    "IndexedLog",
    "TruncatedLogError",
    "fleet_arrays",
    "MESSAGE_ENCODING",
    "SCHEMA_ENCODING",
    "TOPICS",
    "LogData",
    "engine_fingerprint",
    "LogError",
    "VehicleTrack",
    "engine_version",
    "export_csv",
    "load_log",
    "log_info",
    "FINISHING_TAIL",
    "readable_prefix",
    "recover",
    "replay",
    "t_ns",
    "t_ns_array",
]

MCAP_MAGIC = b"\x89MCAP0\r\n"

# --- the log format (the recorder writes it) ---------------------------------------------------------

MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
# Chunks are closed by the wall-clock flush long before they reach this size on typical runs; it only bounds
# memory (and the loss window) when a huge fleet makes a second of wall time very large.
DEFAULT_CHUNK_SIZE_BYTES = 4 * 1024 * 1024

# Topic -> schema name. Foxglove recognises `foxglove.*` by name; `rsv.*` schemas ship in rsv_engine/schemas.
TOPICS: dict[str, str] = {
    "/scenario": "rsv.Scenario",
    "/fleet": "rsv.FleetState",
    "/coverage": "rsv.Coverage",
    "/events": "foxglove.Log",
    "/params": "rsv.ParamEditRecord",
    "/scene": "foxglove.SceneUpdate",
    "/summary": "rsv.Summary",
}

# Per-vehicle numbers on /fleet (FleetState attribute names). A /fleet message is columnar: `t_s`, `id` (N,),
# `mode` (N,), one array (N,) per name here, in this order, and `target` (N, 2); logs written before the
# columnar format (one record per vehicle under `vehicles`) are read as well.
FLEET_SCALARS: tuple[str, ...] = (
    "x", "y", "psi_b", "psi", "beta", "u", "v", "r", "U", "E", "h_en", "h", "tau_u", "tau_r",
    "U_c", "r_c", "U_c_hat", "r_c_hat", "U_hat", "g_u_hat", "r_hat", "g_r_hat",
)  # fmt: skip
# Decimals each /fleet field is logged with (docs/ARCHITECTURE.md, "Run logs"), what a plot, the replay check
# and the review need, with full doubles being mostly noise digits that zstd cannot compress:
# positions and targets 1 mm (the replay compares at this precision); angles 1 mrad; speeds 1 mm/s; yaw rates
# 1 mrad/s; the battery E and the margins h_en, h 0.1 mV (E falls ~0.2 mV/s, the trigger margin is tens of mV);
# surge force and yaw moment 0.01 N (N m) (they swing by ~1-5 N between samples); the ESOs' lumped
# disturbance estimates 0.01 m/s^2 (rad/s^2).
FLEET_DECIMALS: dict[str, int] = {
    "x": 3, "y": 3, "psi_b": 3, "psi": 3, "beta": 3, "u": 3, "v": 3, "r": 3, "U": 3, "E": 1, "h_en": 1, "h": 1,
    "tau_u": 2, "tau_r": 2, "U_c": 3, "r_c": 3, "U_c_hat": 3, "r_c_hat": 3, "U_hat": 3, "g_u_hat": 2,
    "r_hat": 3, "g_r_hat": 2, "target": 3,
}  # fmt: skip
POSITION_DECIMALS = FLEET_DECIMALS["x"]


def t_ns(t_s: float) -> int:
    """Log time of a simulation time: integer nanoseconds (never negative)."""
    return max(0, int(round(t_s * 1e9)))


def t_ns_array(t_s: npt.ArrayLike) -> npt.NDArray[np.int64]:
    """`t_ns` of each time (M,): np.rint rounds half to even, as Python's round does."""
    return np.maximum(np.rint(np.asarray(t_s, dtype=np.float64) * 1e9), 0.0).astype(np.int64)


# What a cut or damaged file can raise inside the mcap reader once its prefix has been read.
_READ_ERRORS = (McapError, struct.error, ZstdError, ValueError, UnicodeDecodeError, EOFError, OverflowError)

FloatArray = npt.NDArray[np.float64]


class LogError(Exception):
    """A log that cannot be used (missing, empty, not MCAP, truncated where a finished log is needed).

    The message is one line, naming the file.
    """


class TruncatedLogError(LogError):
    """A log without its summary section (cut by a crash, or still being written): `rsv log recover` rewrites
    what is readable of it as a finished log."""


@dataclass(frozen=True)
class VehicleTrack:
    """One vehicle's /fleet samples: every array has shape (K,) (`target` (K, 2), `mode` strings)."""

    id: str
    t: FloatArray
    mode: npt.NDArray[np.str_]
    target: FloatArray
    values: dict[str, FloatArray] = field(repr=False)

    def __getattr__(self, name: str) -> FloatArray:
        # x, y, psi_b, psi, beta, u, v, r, U, E, h_en, h, tau_u, tau_r, U_c, r_c, U_c_hat, ... (FLEET_SCALARS)
        values = self.__dict__.get("values", {})
        if name in values:
            return values[name]
        raise AttributeError(name)

    def __getitem__(self, name: str) -> npt.NDArray[Any]:
        if name in ("t", "mode", "target"):
            return getattr(self, name)
        return self.values[name]

    def __len__(self) -> int:
        return len(self.t)


@dataclass
class LogData:
    """The content of a run log. `finished` is False for a file cut before the writer finished it."""

    path: Path
    finished: bool
    scenario: dict[str, Any] | None  # the /scenario message (the Scenario in JSON form)
    metadata: dict[str, dict[str, str]]
    counts: dict[str, int]  # messages per topic
    schemas: dict[str, str]  # topic -> schema name
    t: FloatArray  # (K,) times of the /fleet samples, s
    vehicles: dict[str, VehicleTrack]
    coverage: list[dict[str, Any]]  # the /coverage messages
    events: list[dict[str, Any]]  # {"t_s", "level", "name", "message"} from /events (foxglove.Log)
    edits: list[dict[str, Any]]  # the /params records {"t_s", "step", "edit"}
    summary: dict[str, Any] | None
    n_messages: int
    t_end_s: float  # last log time, s
    wall_span_s: float  # wall-clock time between the first and last message written, s
    stop_reason: str | None  # why reading stopped before a footer (None when finished)

    @property
    def ids(self) -> list[str]:
        return list(self.vehicles)

    def positions(self) -> FloatArray:
        """(K, N, 2) positions of every vehicle at every /fleet sample."""
        if not self.vehicles:
            return np.zeros((0, 0, 2))
        return np.stack([np.stack([v.values["x"], v.values["y"]], axis=-1) for v in self.vehicles.values()], axis=1)


# --- scanning -------------------------------------------------------------------------------------------


@dataclass
class _Scan:
    header: Header | None = None
    finished: bool = False
    stop_reason: str | None = None
    size: int = 0


def _open_checked(path: Path) -> Any:
    if not path.exists():
        raise LogError(f"{path}: no such file")
    if path.is_dir():
        raise LogError(f"{path}: is a directory, not an MCAP log")
    size = path.stat().st_size
    if size == 0:
        raise LogError(f"{path}: empty file, not an MCAP log")
    try:
        f = open(path, "rb")  # noqa: SIM115 - closed by the caller
    except OSError as exc:
        raise LogError(f"{path}: cannot open ({exc.strerror})") from None
    head = f.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC[: len(head)]:
        f.close()
        raise LogError(f"{path}: not an MCAP file (bad magic bytes)")
    if len(head) < len(MCAP_MAGIC):
        f.close()
        raise LogError(f"{path}: truncated MCAP file ({size} bytes, cut inside the magic)")
    f.seek(0)
    return f


def _records(path: Path, scan: _Scan) -> Iterator[Any]:
    """Every record in file order; stops quietly at a cut (recording why in `scan`)."""
    f = _open_checked(path)
    scan.size = path.stat().st_size
    try:
        with _gc_paused():
            yield from _scan_records(path, f, scan)
    finally:
        f.close()


def _scan_records(path: Path, f: Any, scan: _Scan) -> Iterator[Any]:
    end = 0
    reader = StreamReader(f, validate_crcs=True, record_size_limit=scan.size + 64)
    it = iter(reader.records)
    while True:
        try:
            record = next(it)
        except StopIteration:
            break
        except _READ_ERRORS as exc:
            if scan.header is None:
                raise LogError(f"{path}: truncated MCAP file (no complete header)") from None
            if isinstance(exc, EndOfFile | RecordLengthLimitExceeded | struct.error):
                scan.stop_reason = f"the file ends inside a record after byte {end} of {scan.size}"
            else:
                detail = f": {exc}" if str(exc) else ""
                scan.stop_reason = f"damaged record after byte {end} ({type(exc).__name__}{detail})"
            break
        end = f.tell()
        if isinstance(record, Header):
            scan.header = record
        elif isinstance(record, Footer):
            scan.finished = True
        yield record


@contextmanager
def _gc_paused() -> Iterator[None]:
    """Reading builds many small objects that all stay alive: collecting meanwhile only costs time."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def _level_name(level: int) -> str:
    return {0: "UNKNOWN", 1: "DEBUG", 2: "INFO", 3: "WARNING", 4: "ERROR", 5: "FATAL"}.get(level, str(level))


def _truncated_error(path: Path, n_messages: int, t_end_s: float, reason: str | None) -> LogError:
    return LogError(
        f"{path}: truncated MCAP log (not finished; {n_messages} messages up to t = {t_end_s:.2f} s; "
        f"{reason or 'no footer'}); repair it with `rsv log recover {path} OUT`"
    )


def load_log(path: str | os.PathLike[str], *, require_finished: bool = False) -> LogData:
    """Read a run log into per-vehicle arrays.

    A file cut by a crash is read up to its last complete chunk (`finished` is False) unless
    `require_finished`, which raises `LogError` for it. Raises `LogError` for a missing, empty or
    non-MCAP file.
    """
    path = Path(path)
    scan = _Scan()
    schemas: dict[int, str] = {}
    topics: dict[int, str] = {}
    topic_schema: dict[str, str] = {}
    counts: dict[str, int] = {}
    metadata: dict[str, dict[str, str]] = {}
    scenario: dict[str, Any] | None = None
    fleet = _FleetTracks()
    coverage: list[dict[str, Any]] = []
    events: list[dict[str, Any]] = []
    edits: list[dict[str, Any]] = []
    summary: dict[str, Any] | None = None
    n_messages = 0
    t_end_ns = 0
    first_publish = last_publish = 0
    for record in _records(path, scan):
        if isinstance(record, Message):
            topic = topics.get(record.channel_id, f"#{record.channel_id}")
            n_messages += 1
            counts[topic] = counts.get(topic, 0) + 1
            t_end_ns = max(t_end_ns, record.log_time)
            if n_messages == 1:
                first_publish = record.publish_time
            last_publish = record.publish_time
            try:
                if topic == "/fleet":
                    fleet.add(_decode(record.data))
                elif topic == "/coverage":
                    coverage.append(_decode(record.data))
                elif topic == "/events":
                    log = _decode(record.data)
                    ts = log.get("timestamp", {})
                    events.append(
                        {
                            "t_s": ts.get("sec", 0) + ts.get("nsec", 0) * 1e-9,
                            "level": _level_name(int(log.get("level", 0))),
                            "name": log.get("name", ""),
                            "message": log.get("message", ""),
                        }
                    )
                elif topic == "/params":
                    edits.append(_decode(record.data))
                elif topic == "/scenario" and scenario is None:
                    scenario = _decode(record.data)
                elif topic == "/summary":
                    summary = _decode(record.data)
            except (ValueError, KeyError, TypeError, AttributeError) as exc:
                msg_t = record.log_time * 1e-9
                raise LogError(f"{path}: malformed {topic} message at t = {msg_t:.3f} s ({exc})") from None
        elif isinstance(record, Schema):
            schemas[record.id] = record.name
        elif isinstance(record, Channel):
            topics[record.id] = record.topic
            topic_schema[record.topic] = schemas.get(record.schema_id, "")
        elif isinstance(record, Metadata):
            metadata[record.name] = dict(record.metadata)
    t_end_s = t_end_ns * 1e-9
    if require_finished and not scan.finished:
        raise _truncated_error(path, n_messages, t_end_s, scan.stop_reason)
    if scenario is None and "scenario" in metadata and "json" in metadata["scenario"]:
        scenario = json.loads(metadata["scenario"]["json"])
    t, vehicles = fleet.build()
    return LogData(
        path=path,
        finished=scan.finished,
        scenario=scenario,
        metadata=metadata,
        counts=counts,
        schemas=topic_schema,
        t=t,
        vehicles=vehicles,
        coverage=coverage,
        events=events,
        edits=edits,
        summary=summary,
        n_messages=n_messages,
        t_end_s=t_end_s,
        wall_span_s=(last_publish - first_publish) * 1e-9,
        stop_reason=None if scan.finished else (scan.stop_reason or "no footer"),
    )


def fleet_arrays(msg: dict[str, Any]) -> tuple[tuple[str, ...], FloatArray, FloatArray, list[str]]:
    """One decoded /fleet message as (ids (N,), values (N, len(FLEET_SCALARS)), targets (N, 2), modes (N,)),
    from the columnar format or the per-vehicle records of older logs. null (a non-finite value) -> NaN."""
    if "vehicles" in msg:  # per-vehicle records (logs before the columnar /fleet)
        vehicles = msg["vehicles"]
        ids = tuple(rec["id"] for rec in vehicles)
        values = np.array([[rec.get(name) for name in FLEET_SCALARS] for rec in vehicles], dtype=float)
        targets = np.array([rec.get("target") or (np.nan, np.nan) for rec in vehicles], dtype=float)
        modes = [rec.get("mode", "") for rec in vehicles]
    else:
        ids = tuple(msg["id"])
        n = len(ids)
        values = np.array([msg.get(name) or [None] * n for name in FLEET_SCALARS], dtype=float).T
        targets = np.array(msg.get("target") or [(np.nan, np.nan)] * n, dtype=float)
        modes = list(msg.get("mode") or [""] * n)
    n = len(ids)
    return ids, values.reshape(n, len(FLEET_SCALARS)), targets.reshape(n, 2), modes


class _FleetTracks:
    """Accumulates /fleet messages as compact arrays (not dicts: a long log would keep millions of objects
    alive for the garbage collector to walk) and builds the per-vehicle tracks."""

    def __init__(self) -> None:
        self.t: list[float] = []
        self.samples: list[tuple[tuple[str, ...], FloatArray, FloatArray, list[str]]] = []

    def add(self, msg: dict[str, Any]) -> None:
        ids, values, targets, modes = fleet_arrays(msg)
        self.t.append(float(msg["t_s"]))
        self.samples.append((ids, values, targets, modes))

    def build(self) -> tuple[FloatArray, dict[str, VehicleTrack]]:
        """Per-vehicle arrays (a vehicle missing from a sample gets NaN there)."""
        t = np.array(self.t, dtype=float)
        ids: list[str] = []
        seen: set[tuple[str, ...]] = set()
        for sample_ids, *_ in self.samples:
            if sample_ids not in seen:
                seen.add(sample_ids)
                ids.extend(v for v in sample_ids if v not in ids)
        k, n, f = len(self.samples), len(ids), len(FLEET_SCALARS)
        values = np.full((k, n, f), np.nan)
        targets = np.full((k, n, 2), np.nan)
        modes = np.full((k, n), "", dtype=object)
        index = {vid: i for i, vid in enumerate(ids)}
        same = tuple(ids)
        for j, (sample_ids, vals, tg, md) in enumerate(self.samples):
            cols: Any = slice(None) if sample_ids == same else [index[v] for v in sample_ids]
            values[j, cols] = vals
            targets[j, cols] = tg
            modes[j, cols] = md
        tracks = {
            vid: VehicleTrack(
                id=vid,
                t=t,
                mode=modes[:, i].astype(str),
                target=targets[:, i].copy(),
                values={name: values[:, i, q].copy() for q, name in enumerate(FLEET_SCALARS)},
            )
            for vid, i in index.items()
        }
        return t, tracks


def log_info(path: str | os.PathLike[str]) -> dict[str, Any]:
    """What a log holds: scenario, duration, topics with counts, events, edits, finished or not.

    Reads a cut file up to its cut (`finished` False, `stop_reason` says where). Raises `LogError` for a
    missing, empty or non-MCAP file.
    """
    path = Path(path)
    scan = _Scan()
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    counts: dict[int, int] = {}
    metadata: dict[str, dict[str, str]] = {}
    scenario: dict[str, Any] | None = None
    events: list[dict[str, Any]] = []
    n_edits = 0
    summary: dict[str, Any] | None = None
    t_min = t_max = None
    w_min = w_max = None
    for record in _records(path, scan):
        if isinstance(record, Message):
            counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
            lt, pt = record.log_time, record.publish_time
            t_min = lt if t_min is None else min(t_min, lt)
            t_max = lt if t_max is None else max(t_max, lt)
            w_min = pt if w_min is None else min(w_min, pt)
            w_max = pt if w_max is None else max(w_max, pt)
            topic = channels.get(record.channel_id, ("", ""))[0]
            try:
                if topic == "/events":
                    log = _decode(record.data)
                    events.append(
                        {"t_s": lt * 1e-9, "level": _level_name(int(log.get("level", 0))),
                         "name": log.get("name", ""), "message": log.get("message", "")}
                    )  # fmt: skip
                elif topic == "/params":
                    n_edits += 1
                elif topic == "/scenario" and scenario is None:
                    scenario = _decode(record.data)
                elif topic == "/summary":
                    summary = _decode(record.data)
            except (ValueError, KeyError, TypeError, AttributeError) as exc:
                raise LogError(f"{path}: malformed {topic} message at t = {lt * 1e-9:.3f} s ({exc})") from None
        elif isinstance(record, Schema):
            schemas[record.id] = record.name
        elif isinstance(record, Channel):
            channels.setdefault(record.id, (record.topic, schemas.get(record.schema_id, "")))
        elif isinstance(record, Metadata):
            metadata[record.name] = dict(record.metadata)
    if scenario is None and "json" in metadata.get("scenario", {}):
        scenario = json.loads(metadata["scenario"]["json"])
    t0 = (t_min or 0) * 1e-9
    t1 = (t_max or 0) * 1e-9
    wall = ((w_max or 0) - (w_min or 0)) * 1e-9
    return {
        "path": str(path),
        "size_bytes": scan.size,
        "finished": scan.finished,
        "stop_reason": None if scan.finished else (scan.stop_reason or "no footer"),
        "library": scan.header.library if scan.header else "",
        "engine_version": metadata.get("rsv", {}).get("engine_version"),
        "engine_fingerprint": metadata.get("rsv", {}).get("engine_fingerprint"),
        "scenario": None if scenario is None else scenario.get("name"),
        "n_vehicles": None if scenario is None else len(scenario.get("vehicles", [])),
        "scenario_duration_s": None if scenario is None else scenario.get("duration_s"),
        "t_start_s": t0,
        "t_end_s": t1,
        "duration_s": t1 - t0,
        "wall_span_s": wall,
        "n_messages": sum(counts.values()),
        "topics": {
            topic: {"schema": schema, "messages": counts.get(cid, 0)} for cid, (topic, schema) in channels.items()
        },
        "events": events,
        "n_edits": n_edits,
        "metadata": sorted(metadata),
        "summary": summary,
    }


def recover(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> int:
    """Rewrite `src` (possibly cut by a crash) as a finished MCAP at `dst`; returns the messages kept.

    Keeps the header, every schema, channel, message (in file order), metadata and attachment readable
    before the cut. `dst` is written to a temporary file first, so it may be `src` itself.
    """
    src, dst = Path(src), Path(dst)
    scan = _Scan()
    tmp = dst.with_name(f".{dst.name}.recover-{os.getpid()}.tmp")
    n = 0
    try:
        dst.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as out:
            writer: Writer | None = None
            schema_ids: dict[int, int] = {}
            channel_ids: dict[int, int] = {}
            for record in _records(src, scan):
                if isinstance(record, Header):
                    writer = Writer(out, chunk_size=DEFAULT_CHUNK_SIZE_BYTES, compression=CompressionType.ZSTD)
                    writer.start(profile=record.profile, library=record.library)
                    continue
                if writer is None:  # every MCAP starts with its header; StreamReader enforces it
                    continue
                if isinstance(record, Schema):
                    if record.id not in schema_ids:
                        schema_ids[record.id] = writer.register_schema(record.name, record.encoding, record.data)
                elif isinstance(record, Channel):
                    if record.id not in channel_ids:
                        channel_ids[record.id] = writer.register_channel(
                            record.topic, record.message_encoding, schema_ids.get(record.schema_id, 0),
                            dict(record.metadata),
                        )  # fmt: skip
                elif isinstance(record, Message):
                    if record.channel_id in channel_ids:
                        writer.add_message(
                            channel_ids[record.channel_id], record.log_time, record.data, record.publish_time,
                            record.sequence,
                        )  # fmt: skip
                        n += 1
                elif isinstance(record, Metadata):
                    writer.add_metadata(record.name, dict(record.metadata))
                elif isinstance(record, Attachment):
                    writer.add_attachment(
                        record.create_time, record.log_time, record.name, record.media_type, record.data
                    )
            if writer is None:
                raise LogError(f"{src}: truncated MCAP file (no complete header)")
            writer.finish()
        os.replace(tmp, dst)
    except OSError as exc:
        raise LogError(f"{dst}: cannot write ({exc.strerror})") from None
    finally:
        if tmp.exists():
            tmp.unlink()
    return n


# --- reading a finished log through its index -------------------------------------------------------


class IndexedLog:
    """A finished log, read through its summary section: a topic's messages in log-time order (or reversed),
    bounded in time, decompressing only the chunks that hold them (one chunk in memory at a time).

    Raises `LogError` for a missing, empty or non-MCAP file and `TruncatedLogError` for one without a summary
    (recover it first). `summary` is the one read by an earlier `IndexedLog` of the same unchanged file: reading
    it again costs a seek and a parse of the whole chunk index (~0.1 s on a 1 GB log).
    Use it as a context manager (it holds the file open).
    """

    def __init__(self, path: str | os.PathLike[str], *, summary: Summary | None = None) -> None:
        self.path = Path(path)
        self._f = _open_checked(self.path)
        self._reader = SeekingReader(self._f)
        if summary is None:
            try:
                summary = self._reader.get_summary()
            except (*_READ_ERRORS, OSError):  # OSError: shorter than a footer (the seek before its start)
                summary = None
            if summary is None or summary.statistics is None:
                self._f.close()
                raise TruncatedLogError(f"{self.path}: truncated MCAP log (no summary section: cut, or being written)")
        self._reader._summary = summary  # mcap's SeekingReader keeps the summary there
        self.summary: Summary = summary

    def __enter__(self) -> IndexedLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._f.close()

    @property
    def t_end_s(self) -> float:
        """The last message's log time, s."""
        assert self.summary.statistics is not None  # checked on opening
        return float(self.summary.statistics.message_end_time) * 1e-9

    def counts(self) -> dict[str, int]:
        """Messages per topic (topics with messages, as `LogData.counts`)."""
        assert self.summary.statistics is not None
        n = self.summary.statistics.channel_message_counts
        out: dict[str, int] = {}
        for cid, ch in self.summary.channels.items():
            if n.get(cid, 0):
                out[ch.topic] = out.get(ch.topic, 0) + int(n[cid])
        return out

    def metadata(self) -> dict[str, dict[str, str]]:
        """The metadata records by name (the last of a name wins)."""
        try:
            return {m.name: dict(m.metadata) for m in self._reader.iter_metadata()}
        except _READ_ERRORS as exc:
            raise LogError(f"{self.path}: damaged metadata ({type(exc).__name__}: {exc})") from None

    def messages(
        self, topics: list[str], *, start_s: float | None = None, end_s: float | None = None, reverse: bool = False,
    ) -> Iterator[tuple[str, int, bytes]]:
        """(topic, log time in ns, the JSON bytes) of every message on `topics` with start_s <= t <= end_s."""
        try:
            for _, channel, msg in self._reader.iter_messages(
                topics=topics, starting_at=None if start_s is None else t_ns(start_s),
                ending_at=None if end_s is None else t_ns(end_s), reverse=reverse,
            ):  # fmt: skip
                yield channel.topic, msg.log_time, msg.data
        except _READ_ERRORS as exc:
            raise LogError(f"{self.path}: damaged chunk ({type(exc).__name__}: {exc})") from None

    def decoded(self, topic: str, **bounds: Any) -> Iterator[tuple[int, Any]]:
        """(log time in ns, the decoded message) of every message on `topic` (bounds as in `messages`)."""
        for _, t, data in self.messages([topic], **bounds):
            try:
                yield t, _decode(data)
            except ValueError as exc:
                raise LogError(f"{self.path}: malformed {topic} message at t = {t * 1e-9:.3f} s ({exc})") from None


_OP_FOOTER, _OP_DATA_END = 0x02, 0x0F
# What a finished MCAP without a summary section ends with: DataEnd (no CRC: 0), Footer (no summary: 0, 0, 0), magic.
FINISHING_TAIL = (struct.pack("<BQI", _OP_DATA_END, 4, 0) + struct.pack("<BQQQI", _OP_FOOTER, 20, 0, 0, 0)
                  + MCAP_MAGIC)


def readable_prefix(f: Any) -> int | None:
    """How many leading bytes of the open MCAP file `f` (being written: no footer yet) are whole records, up to
    its last flush; None if not even the header is whole. Those bytes followed by FINISHING_TAIL are a finished
    MCAP (no summary: readers read it front to back), so an active log can be served without a copy.

    Reads 9 bytes per record (opcode and length) and seeks over the rest: milliseconds for a log of gigabytes.
    A DataEnd or Footer met (the writer is finishing) ends the prefix before it, the tail replacing it."""
    size = os.fstat(f.fileno()).st_size
    f.seek(0)
    if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
        return None
    end, offset = None, len(MCAP_MAGIC)
    while offset + 9 <= size:
        f.seek(offset)
        head = f.read(9)
        if len(head) < 9:
            break
        opcode, length = struct.unpack("<BQ", head)
        if opcode in (_OP_DATA_END, _OP_FOOTER) or offset + 9 + length > size or end is None and opcode != 0x01:
            break
        offset += 9 + length
        end = offset
    return end


# --- export and replay ----------------------------------------------------------------------------------


def export_csv(log: LogData, out_dir: str | os.PathLike[str]) -> list[Path]:
    """Write the log as CSV files in `out_dir`; returns the paths written.

    One file per vehicle, `<id>.csv`, one row per /fleet sample: `t_s, mode, x, y, psi_b, ..., target_x,
    target_y` (the /fleet fields in their order); `coverage.csv` (`t_s, H, n_cells`), `events.csv`
    (`t_s, level, name, message`) and `params.csv` (`t_s, step, edit` with the edit as JSON).
    """
    import csv

    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise LogError(f"{out}: cannot create the directory ({exc.strerror})") from None
    written: list[Path] = []

    def write(name: str, header: list[str], rows: Iterator[list[Any]] | list[list[Any]]) -> None:
        p = out / name
        with open(p, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(header)
            w.writerows(rows)
        written.append(p)

    for vid, track in log.vehicles.items():
        cols = [track.values[name] for name in FLEET_SCALARS]
        rows = (
            [repr(float(track.t[k])), track.mode[k], *(repr(float(c[k])) for c in cols),
             repr(float(track.target[k, 0])), repr(float(track.target[k, 1]))]
            for k in range(len(track))
        )  # fmt: skip
        write(f"{vid}.csv", ["t_s", "mode", *FLEET_SCALARS, "target_x", "target_y"], rows)
    write("coverage.csv", ["t_s", "H", "n_cells"], [[c["t_s"], c["H"], len(c["cells"])] for c in log.coverage])
    write("events.csv", ["t_s", "level", "name", "message"],
          [[round(e["t_s"], 9), e["level"], e["name"], e["message"]] for e in log.events])  # fmt: skip
    edits = [[r.get("t_s"), r.get("step"), json.dumps(r.get("edit"), sort_keys=True)] for r in log.edits]
    write("params.csv", ["t_s", "step", "edit"], edits)
    return written


def replay(log: LogData, *, progress: Callable[[float], None] | None = None) -> dict[str, Any]:
    """Re-simulate a log from its /scenario and /params timeline; compare positions at the /fleet times.

    Returns a report with `max_position_deviation_m` (0.0 for the engine version that wrote the log, since the
    engine is deterministic) and where it occurred.
    """
    import time

    from pydantic import ValidationError

    from rsv_engine.mission.edits import EditError, ParamEdit
    from rsv_engine.mission.scenario import Scenario, field_errors
    from rsv_engine.sim.simulation import SimObserverBase, Simulation

    if log.scenario is None:
        raise LogError(f"{log.path}: no /scenario message, nothing to replay")
    try:
        scenario = Scenario.model_validate(log.scenario)
    except ValidationError as exc:
        err = field_errors(exc)[0]
        where = ".".join(str(p) for p in err["loc"])
        raise LogError(f"{log.path}: the recorded scenario is not valid here ({where}: {err['msg']})") from None
    ids = log.ids
    sim_ids = [v.id for v in scenario.vehicles]
    if sorted(ids) != sorted(sim_ids):
        raise LogError(f"{log.path}: /fleet vehicles {ids} do not match the scenario's {sim_ids}")
    recorded = log.positions()  # (K, N, 2) in the log's vehicle order
    order = [ids.index(v) for v in sim_ids]
    recorded = recorded[:, order]
    index = {t_ns(float(t)): k for k, t in enumerate(log.t)}
    replayed = np.full_like(recorded, np.nan)

    dt = scenario.dt_s
    due = sorted({s for t in log.t for s in range(round(float(t) / dt) - 1, round(float(t) / dt) + 2)
                  if s >= 0 and t_ns(s * dt) in index})

    class _Probe(SimObserverBase):
        def steps_until_due(self, sim: Any) -> int:
            k = bisect.bisect_right(due, sim.step_index)
            return due[k] - sim.step_index if k < len(due) else 1 << 30

        def _grab(self, sim: Any) -> None:
            k = index.get(t_ns(sim.t_s))
            if k is not None:
                replayed[k] = np.round(sim.positions, POSITION_DECIMALS)  # as the recorder logs them

        def on_start(self, sim: Any) -> None:
            self._grab(sim)

        def on_step(self, sim: Any) -> None:
            self._grab(sim)

        def on_finish(self, sim: Any, summary: dict[str, Any]) -> None:
            self._grab(sim)

    sim = Simulation(scenario, observers=[_Probe()])
    for k, record in enumerate(log.edits):
        try:
            sim.schedule_edit(int(record["step"]), ParamEdit.model_validate(record["edit"]))
        except (KeyError, TypeError, ValueError, ValidationError, EditError) as exc:
            raise LogError(f"{log.path}: /params record {k} cannot be replayed ({exc})") from None
    t_end = float(log.t[-1]) if len(log.t) else 0.0
    wall0 = time.perf_counter()
    try:
        sim.run(until_s=t_end, progress=progress)
    except EditError as exc:  # a recorded edit that this engine's validation refuses
        raise LogError(f"{log.path}: a /params edit cannot be replayed at t = {sim.t_s:.2f} s ({exc})") from None
    wall = time.perf_counter() - wall0
    seen = ~np.isnan(replayed[..., 0]).any(axis=1)
    dev = np.linalg.norm(replayed - recorded, axis=-1)  # (K, N)
    dev_seen = dev[seen]
    finite = np.isfinite(dev_seen)
    worst: dict[str, Any] | None = None
    max_dev = 0.0
    if dev_seen.size and finite.any():
        masked = np.where(finite, dev_seen, -1.0)
        kk, ii = np.unravel_index(int(np.argmax(masked)), masked.shape)
        max_dev = float(masked[kk, ii])
        worst = {"t_s": float(log.t[seen][kk]), "vehicle": sim_ids[ii]}
    return {
        "log": str(log.path),
        "scenario": scenario.name,
        "engine_version_recorded": log.metadata.get("rsv", {}).get("engine_version"),
        "engine_version": engine_version(),
        "engine_fingerprint_recorded": log.metadata.get("rsv", {}).get("engine_fingerprint"),
        "engine_fingerprint": engine_fingerprint(),
        "log_finished": log.finished,
        "t_end_s": t_end,
        "n_edits": len(log.edits),
        "n_vehicles": len(sim_ids),
        "n_samples": int(len(log.t)),
        "n_compared": int(seen.sum()),
        "n_not_reached": int((~seen).sum()),
        "n_non_finite": int((~finite).sum()),
        # The scenario after every replayed edit (sha256 of its JSON), to compare with the live run's.
        "final_scenario_sha256": hashlib.sha256(sim.scenario.model_dump_json().encode()).hexdigest(),
        "max_position_deviation_m": max_dev,
        "rms_position_deviation_m": float(np.sqrt(np.mean(dev_seen[finite] ** 2))) if finite.any() else 0.0,
        "worst": worst,
        "wall_time_s": round(wall, 3),
    }
