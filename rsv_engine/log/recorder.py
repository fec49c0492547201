"""`McapRecorder`: a simulation observer writing the run to a crash-safe, Foxglove-readable MCAP log."""

from __future__ import annotations

import json
import math
import os
import threading
import time
from collections import deque
from functools import cache
from importlib import resources
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import mcap.writer
import msgspec
import numpy as np
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import CompressionType, Writer

from rsv_engine.control.modes import Mode
from rsv_engine.log import foxglove, jsonfmt, jsonscene
from rsv_engine.log.logfile import (
    DEFAULT_CHUNK_SIZE_BYTES,
    FLEET_DECIMALS,
    FLEET_SCALARS,
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    TOPICS,
    engine_fingerprint,
    engine_version,
    t_ns,
    t_ns_array,
)
from rsv_engine.mission.edits import ParamEdit
from rsv_engine.mission.scenario import Scenario, scenario_json_schema
from rsv_engine.sim import compiled
from rsv_engine.sim.simulation import SimObserverBase, complete_fleet_columns

if TYPE_CHECKING:
    from rsv_engine.sim.simulation import Simulation

__all__ = [
    "DEFAULT_CHUNK_SIZE_BYTES",
    "FLEET_DECIMALS",
    "FLEET_SCALARS",
    "SCHEMA_ENCODING",
    "MESSAGE_ENCODING",
    "TOPICS",
    "McapRecorder",
    "encode_json",
    "engine_version",
    "load_schema",
    "params_schema",
    "t_ns",
    "topic_schemas",
]

JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"

# Kinds of queued messages (see McapRecorder._drain).
_FLEET, _SCENE, _COVERAGE, _JSON = "fleet", "scene", "coverage", "json"
_MODE_NAMES = tuple(m.name for m in Mode)
# decimals per row of Simulation.fleet_columns (FLEET_SCALARS, then the target's x and y), for jsonfmt.
_FLEET_DECIMALS = np.array([FLEET_DECIMALS[name] for name in (*FLEET_SCALARS, "target", "target")])
# zstd level of the chunks (mcap's Writer compresses at zstandard's default, 3). Level 1 is as small as 5 for a
# small fleet at a third of the CPU; a large fleet needs level 5 to keep its log within the size budget
# (docs/PERFORMANCE.md has the measurements). FAST_UP_TO_VEHICLES sets the line.
ZSTD_LEVEL = 5
# The queue the writer thread may fall behind by, in batches, before the simulation's thread drains it itself.
_MAX_PENDING_BATCHES = 8
ZSTD_LEVEL_FAST = 1
FAST_UP_TO_VEHICLES = 50
_zstd_level = threading.local()  # the level of the recorder calling the writer on this thread (see _drain)


def zstd_level_for(n_vehicles: int) -> int:
    """The recorder's default zstd level for a fleet of `n_vehicles` (see ZSTD_LEVEL)."""
    return ZSTD_LEVEL_FAST if n_vehicles <= FAST_UP_TO_VEHICLES else ZSTD_LEVEL


class _ZstdAtLevel:
    """Stands for the `zstandard` module inside mcap.writer, which calls `zstandard.compress(data)`: the same
    call at the level the calling recorder set on this thread (ZSTD_LEVEL if none). A compressor per call:
    ZstdCompressor objects are not thread-safe, and live runs flush from their own threads."""

    def __init__(self, module: Any) -> None:
        self._module = module

    def compress(self, data: bytes) -> bytes:
        return self._module.ZstdCompressor(level=getattr(_zstd_level, "level", ZSTD_LEVEL)).compress(data)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._module, name)


if getattr(mcap.writer, "zstandard", None) is not None and not isinstance(mcap.writer.zstandard, _ZstdAtLevel):
    # the wrapper stands in for the module (its one method used there), which mcap's stubs cannot say
    mcap.writer.zstandard = _ZstdAtLevel(mcap.writer.zstandard)  # type: ignore[attr-defined,assignment]


# MCAP Message record's head (31 B, packed): opcode, record length, channel, sequence, log time, publish time
_MESSAGE_HEAD = np.dtype([("op", "u1"), ("length", "<u8"), ("channel", "<u2"), ("sequence", "<u4"), ("log", "<u8"),
                          ("publish", "<u8")])
_OP_MESSAGE = 0x05
_WRITER_STATE = ("_Writer__statistics", "_Writer__chunk_size", "_Writer__finalize_chunk")


class _PackedIndex(MessageIndex):
    """A chunk's message index for one channel, its (log time, offset) pairs packed by numpy in one call
    (mcap packs them two struct calls a pair, ~1 us a message)."""

    def write(self, stream: Any) -> None:
        body = np.asarray(self.records, dtype="<u8").tobytes()
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(len(body))
        stream.write(body)
        stream.finish_record()


class _BatchWriter(Writer):
    """mcap's Writer with `add_batch`: the messages of a batch appended to the open chunk in one pass, what
    `add_message` does per message (statistics, the chunk's message index, the record) without building a
    Message object and packing its fields one by one (~4 us a message otherwise, a third of the encoding).

    It reaches into the Writer's private state (its statistics and chunk builder, name-mangled), so mcap is
    checked for (else add_message per message) and the tests read every log back with mcap's readers."""

    def add_batch(self, channels: Any, log_times: Any, datas: list[bytes], publish_time: int) -> None:
        """Messages in order: channel ids (n,), log times ns (n,) and data (n,), all with one publish time."""
        cb = getattr(self, "_Writer__chunk_builder", None)
        if cb is None or not all(hasattr(self, a) for a in _WRITER_STATE) or not hasattr(cb, "record_writer"):
            # unchunked, or an mcap whose Writer keeps its state otherwise: one message at a time
            for channel_id, log_time, data in zip(channels.tolist(), log_times.tolist(), datas, strict=True):
                self.add_message(channel_id, log_time, data, publish_time)
            return
        stats = self._Writer__statistics  # type: ignore[attr-defined]
        counts = stats.channel_message_counts
        chunk_size = self._Writer__chunk_size  # type: ignore[attr-defined]
        n = len(datas)
        sizes = np.fromiter(map(len, datas), dtype=np.int64, count=n)
        heads = np.zeros(n, dtype=_MESSAGE_HEAD)  # the records' heads, packed by numpy (~1 us a message by struct)
        heads["op"], heads["length"] = _OP_MESSAGE, sizes + (_MESSAGE_HEAD.itemsize - 9)  # (opcode, length: 9 B)
        heads["channel"], heads["log"], heads["publish"] = channels, log_times, publish_time
        head_bytes = heads.tobytes()
        w = _MESSAGE_HEAD.itemsize
        records = sizes + w  # each message's record length in the chunk
        i = 0
        while i < n:
            # the messages up to the one that takes the open chunk over its size, written in one go
            buf = cb.record_writer._buffer
            starts = buf.tell() + np.cumsum(records[i:]) - records[i:]
            j = i + max(1, int(np.searchsorted(starts, chunk_size, side="right")))  # (a chunk may start over its size)
            seg_ch, seg_t, seg_pos = channels[i:j], log_times[i:j], starts[: j - i]
            indices = cb.message_indices
            for channel_id in dict.fromkeys(seg_ch.tolist()):  # in order of first message, as add_message
                mine = seg_ch == channel_id
                index = indices.get(channel_id)
                if index is None:
                    index = indices[channel_id] = _PackedIndex(channel_id=channel_id, records=[])
                index.records.extend(zip(seg_t[mine].tolist(), seg_pos[mine].tolist(), strict=True))
                counts[channel_id] += int(np.count_nonzero(mine))
            lo, hi = int(seg_t.min()), int(seg_t.max())
            if stats.message_count == 0 or lo < stats.message_start_time:
                stats.message_start_time = lo
            stats.message_end_time = max(stats.message_end_time, hi)
            stats.message_count += j - i
            if cb.num_messages == 0 or lo < cb.message_start_time:
                cb.message_start_time = lo
            cb.message_end_time = max(cb.message_end_time, hi)
            cb.num_messages += j - i
            parts: list[bytes] = [b""] * (2 * (j - i))
            parts[0::2] = [head_bytes[k:k + w] for k in range(i * w, j * w, w)]
            parts[1::2] = datas[i:j]
            buf.write(b"".join(parts))
            end = int(seg_pos[-1] + records[j - 1])  # the open chunk's size now
            i = j
            if end > chunk_size:
                self._Writer__finalize_chunk()  # type: ignore[attr-defined]
                cb = self._Writer__chunk_builder  # type: ignore[attr-defined]


def _enc_hook(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if hasattr(obj, "model_dump"):
        return obj.model_dump(mode="json")
    raise NotImplementedError(f"cannot encode {type(obj).__name__} as JSON")


_encoder = msgspec.json.Encoder(enc_hook=_enc_hook)


def encode_json(obj: Any) -> bytes:
    """Compact JSON bytes (non-finite floats become null, numpy values become numbers and lists): the one
    encoder of the messages without a compiled writer, and the references' of those with one."""
    return _encoder.encode(obj)


@cache
def _schema_text(name: str) -> str:
    return resources.files("rsv_engine").joinpath("schemas", f"{name}.json").read_text(encoding="utf-8")


def load_schema(name: str) -> dict[str, Any]:
    """A JSON schema shipped in rsv_engine/schemas (`foxglove.SceneUpdate`, `rsv.FleetState`, ...)."""
    return json.loads(_schema_text(name))


def _with_dialect(schema: dict[str, Any], title: str) -> dict[str, Any]:
    return {
        "$schema": JSON_SCHEMA_DIALECT,
        "title": title,
        **{k: v for k, v in schema.items() if k != "title"},
    }


def params_schema() -> dict[str, Any]:
    """Schema of a /params record: `{"t_s", "step", "edit"}` with `edit` a `ParamEdit` in JSON form."""
    edit = ParamEdit.model_json_schema()
    defs = edit.pop("$defs", {})
    defs["ParamEdit"] = edit
    return {
        "$schema": JSON_SCHEMA_DIALECT,
        "title": "rsv.ParamEditRecord",
        "description": "A live parameter edit as applied: its simulation time, step index and the change",
        "type": "object",
        "properties": {
            "t_s": {
                "type": "number",
                "minimum": 0,
                "description": "simulation time at which it was applied, s",
            },
            "step": {
                "type": "integer",
                "minimum": 0,
                "description": "index of the step it was applied before",
            },
            "edit": {"$ref": "#/$defs/ParamEdit"},
        },
        "required": ["t_s", "step", "edit"],
        "$defs": defs,
    }


@cache
def _topic_schema_bytes() -> tuple[tuple[str, str, bytes], ...]:
    return tuple((topic, name, json.dumps(schema).encode()) for topic, (name, schema) in topic_schemas().items())


def topic_schemas() -> dict[str, tuple[str, dict[str, Any]]]:
    """Topic -> (schema name, JSON schema) for every channel of a run log."""
    out: dict[str, tuple[str, dict[str, Any]]] = {}
    for topic, name in TOPICS.items():
        if name == "rsv.Scenario":
            schema = _with_dialect(scenario_json_schema(), name)
        elif name == "rsv.ParamEditRecord":
            schema = params_schema()
        else:
            schema = load_schema(name)
        out[topic] = (name, schema)
    return out


def _due_steps(step0: int, dt: float, k: int, rate_hz: float, until: int) -> list[int]:
    """The steps s in (step0, until] at which sampling at `rate_hz` from sample index k takes a sample: the
    first s with s * dt * rate >= k - 1e-6, then k = floor(s * dt * rate + 1e-6) + 1, and so on (a tolerance:
    sim.t_s = step * dt may land a hair below k / rate).

    Vectorised: the candidates are the steps where floor(s * dt * rate + 1e-6) goes up, each checked against
    the rule above with the same float expressions (the step loop, `_due_steps_loop`, wherever one fails)."""
    if until <= step0:
        return []
    s = np.arange(step0, until + 1)
    x = s * dt * rate_hz  # elementwise as the loop's s * dt * rate_hz (int s: exact as a float)
    m = np.maximum(np.floor(x + 1e-6), k - 1)
    m[0] = k - 1
    at = np.flatnonzero(np.diff(m) > 0) + 1  # indices into s of the candidates
    if len(at):
        ks = np.empty(len(at))
        ks[0] = k
        ks[1:] = np.floor(x[at[:-1]] + 1e-6) + 1
        lower = np.empty(len(at), dtype=np.int64)
        lower[0] = 1
        lower[1:] = at[:-1] + 1
        below = ks - 1e-6
        # each candidate reaches its k, the step before it (if any since the last sample) does not
        ok = bool((x[at] >= below).all() and (x[at - 1][at > lower] < below[at > lower]).all())
        k_end = float(np.floor(x[at[-1]] + 1e-6) + 1)
    else:
        ok, k_end = True, float(k)
    if ok and x[-1] < k_end - 1e-6:  # and nothing due after the last
        return (s[at]).tolist()
    return _due_steps_loop(step0, dt, k, rate_hz, until)


def _due_steps_loop(step0: int, dt: float, k: int, rate_hz: float, until: int) -> list[int]:
    """_due_steps step by step (its reference)."""
    out: list[int] = []
    s = step0 + 1
    while True:
        s = max(s, math.ceil((k - 1e-6) / (rate_hz * dt)) - 1)
        while s * dt * rate_hz < k - 1e-6:
            s += 1
        if s > until:
            return out
        out.append(s)
        k = math.floor(s * dt * rate_hz + 1e-6) + 1
        s += 1


def _five_digits(values: Any) -> list[float]:
    """Masses and costs as /coverage logs them: 5 significant digits, rint(v * 10**(4 - e)) / 10**(4 - e) for
    e = floor(log10|v|) (vectorised; "%.5g" only where that has no finite answer: 0, tiny, non-finite)."""
    v = np.asarray(values, dtype=float).ravel()
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        scale = 10.0 ** (4.0 - np.floor(np.log10(np.abs(v))))
        out = np.rint(v * scale) / scale
    bad = ~np.isfinite(out)
    if bad.any():
        out[bad] = [float(f"{x:.5g}") for x in v[bad].tolist()]
    return out.tolist()


class McapRecorder(SimObserverBase):
    """Writes a simulation to `path` as MCAP (json messages, jsonschema schemas, zstd chunks).

    Log time is simulation time in ns; publish time is the wall clock (Unix ns) when the message was written,
    which tells how far a cut file got in real time. The file is flushed (the open chunk closed and written,
    the stream flushed) at least every `flush_interval_s` of wall time, so a process killed at any moment
    leaves a file readable up to its last flush (`rsv log recover` finishes it). `on_finish` finishes the
    file; `close()` (or using the recorder as a context manager) finishes it for a run that stopped early.
    The hooks only queue snapshots; a writer thread encodes, compresses and writes them (`background=False`:
    the simulation's thread, in its steps).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        fleet_rate_hz: float = 20.0,
        scene_rate_hz: float = 5.0,
        flush_interval_s: float = 1.0,
        chunk_size: int = DEFAULT_CHUNK_SIZE_BYTES,
        batch_messages: int = 256,
        zstd_level: int | None = None,
        background: bool = True,
    ) -> None:
        for name, value in (
            ("fleet_rate_hz", fleet_rate_hz),
            ("scene_rate_hz", scene_rate_hz),
            ("flush_interval_s", flush_interval_s),
        ):
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        if zstd_level is not None and not (isinstance(zstd_level, int) and 1 <= zstd_level <= 22):
            raise ValueError(f"zstd_level must be an integer from 1 to 22, got {zstd_level!r}")
        self.zstd_level = zstd_level  # None: zstd_level_for(the fleet's size), set when the file is opened
        self.path = Path(path)
        self.fleet_rate_hz = float(fleet_rate_hz)
        self.scene_rate_hz = float(scene_rate_hz)
        self.flush_interval_s = float(flush_interval_s)
        self.chunk_size = int(chunk_size)
        self.batch_messages = max(1, int(batch_messages))  # queued messages encoded together (see _drain)
        # encode, compress and write on the writer thread (else on the simulation's, in on_step)
        self.background = bool(background)
        self.message_counts: dict[str, int] = {topic: 0 for topic in TOPICS}
        self.n_flushes = 0
        self._stream: IO[bytes] | None = None
        self._writer: _BatchWriter | None = None
        self._channels: dict[str, int] = {}
        self._finished = False
        self._ids: list[str] = []
        self._scene: foxglove.SceneBuilder | None = None
        self._scene_scenario: Scenario | None = None
        self._static_ids: tuple[str, ...] = ()  # static scene entities in the log (sent once, again on an edit)
        self._static_due = True
        self._next_fleet = 0  # index k of the next /fleet sample, due at k / fleet_rate_hz
        self._next_scene = 0
        self._last_fleet_t: float | None = None  # time of the last /fleet sample queued, s
        self._next_flush = 0.0
        self._dirty = False
        self._pending: deque[Any] = deque()  # snapshots not encoded yet (see _drain)
        self._rings_cache: tuple[Any, Any] | None = None
        self._lock = threading.Lock()  # the writer is shared with the writer thread
        self._stop = threading.Event()
        self._wake = threading.Event()  # on_step -> the writer thread: a batch is queued or a flush is due
        self._flusher: threading.Thread | None = None

    # --- observer hooks -------------------------------------------------------------------------------

    def on_start(self, sim: Simulation) -> None:
        if self._writer is None and not self._finished:
            self._open(sim)

    def sample_steps(self, sim: Simulation, until: int) -> list[int]:
        """The steps in (sim.step_index, until] with a /fleet or a /scene sample due (Simulation's sampling
        protocol: the compiled kernel records the fleet there without stopping; Simulation keeps the schedule
        for its SAMPLE_HORIZON_STEPS)."""
        if self._writer is None:
            return []
        fleet = _due_steps(sim.step_index, sim.dt_s, self._next_fleet, self.fleet_rate_hz, until)
        scene = _due_steps(sim.step_index, sim.dt_s, self._next_scene, self.scene_rate_hz, until)
        # the defaults: every scene sample is also a fleet sample
        return fleet if set(scene) <= set(fleet) else sorted(set(fleet) | set(scene))

    def on_samples(self, sim: Simulation, steps: list[int], cols: Any, modes: Any) -> None:
        """Queue the samples of `steps` (cols (K, 24, N) as fleet_columns(derived=False), modes (N,))."""
        if self._writer is None:
            return
        dt, fr, sr = sim.dt_s, self.fleet_rate_hz, self.scene_rate_hz
        for k, s in enumerate(steps):
            t = s * dt  # sim.t_s at that step
            if t * fr >= self._next_fleet - 1e-6:
                self._pending.append((_FLEET, t, cols[k], modes))
                self._last_fleet_t = t
                self._next_fleet = math.floor(t * fr + 1e-6) + 1
            if t * sr >= self._next_scene - 1e-6:
                self._pending.append((_SCENE, t, cols[k], modes, sim.scenario, sim.partition,
                                      tuple(getattr(sim, "paths", ()))))
                self._next_scene = math.floor(t * sr + 1e-6) + 1

    def on_step(self, sim: Simulation) -> None:
        if self._writer is None:
            if self._finished:
                return
            self._open(sim)
        if not (len(self._pending) >= self.batch_messages or time.monotonic() >= self._next_flush):
            return
        if self.background and len(self._pending) < _MAX_PENDING_BATCHES * self.batch_messages:
            self._wake.set()  # the writer thread encodes, compresses and writes (see _write_loop)
            return
        # Without the writer thread, or it falls behind (a slow disk, a starved core): here, as the queue grows.
        now = time.monotonic()
        if now >= self._next_flush:
            self.flush(now)
        else:
            with self._lock:
                self._drain()

    def steps_until_due(self, sim: Simulation) -> int:
        """No stop needed for the samples (`sample_steps`); on_step only flushes (at the kernel's CVT stops)."""
        return 1 if self._writer is None else 1 << 30

    def on_coverage(self, sim: Simulation, partition: Any) -> None:
        if self._writer is None:
            return
        # The partition is a new object at every update (never changed after): kept as is until encoded.
        self._pending.append((_COVERAGE, sim.t_s, partition, tuple(getattr(sim, "partition_ids", ()))))

    def on_event(self, sim: Simulation, event: Any) -> None:
        if self._writer is None:
            return
        data = event.to_dict() if hasattr(event, "to_dict") else dict(event)
        self._pending.append((_JSON, float(data.get("t_s", sim.t_s)), "/events", foxglove.event_log(data)))

    def on_edit(self, sim: Simulation, record: dict[str, Any]) -> None:
        if self._writer is None:
            return
        self._pending.append((_JSON, float(record.get("t_s", sim.t_s)), "/params", record))

    def on_finish(self, sim: Simulation, summary: dict[str, Any]) -> None:
        if self._finished:
            return
        if self._writer is None:
            self._open(sim)
        t = sim.t_s
        # the final state, so a replay compares the very end too
        if self._last_fleet_t is None or t_ns(t) != t_ns(self._last_fleet_t):
            cols, modes = sim.fleet_columns(derived=False)
            self._pending.append((_FLEET, t, cols, modes))
            self._last_fleet_t = t
        self._pending.append((_JSON, t, "/summary", summary))
        self.close()

    # --- file -----------------------------------------------------------------------------------------

    def flush(self, now: float | None = None) -> None:
        """Close the open chunk, write it and flush the file (no fsync: it survives a killed process)."""
        with self._lock:
            if self._writer is None:
                return
            self._drain()
            if self._dirty:
                flush = getattr(self._writer, "flush", None)
                if flush is not None:
                    flush()
                else:  # pragma: no cover - mcap < 1.6 has no Writer.flush; we then write unchunked (see _open)
                    assert self._stream is not None
                    self._stream.flush()
                self._dirty = False
                self.n_flushes += 1
            self._next_flush = (time.monotonic() if now is None else now) + self.flush_interval_s

    def close(self) -> None:
        """Finish the MCAP (summary, indexes, footer) and close the file. Idempotent."""
        self._stop.set()
        self._wake.set()
        with self._lock:
            if self._finished:
                return
            self._finished = True
            if self._writer is not None:
                self._drain()
                self._writer.finish()
                self._writer = None
            if self._stream is not None:
                self._stream.close()
                self._stream = None
        if self._flusher is not None and self._flusher is not threading.current_thread():
            self._flusher.join(timeout=5.0)

    def _write_loop(self) -> None:
        # The writer thread: woken by on_step when a batch is queued or a flush is due, and by itself a few
        # times a flush interval, so the crash-loss bound holds whatever the simulation does (a paused run,
        # a step slower than the interval). Encoding (numba kernels and zstd release the GIL) and compression
        # then run beside the simulation, not in its thread.
        while not self._stop.is_set():
            self._wake.wait(self.flush_interval_s / 4)
            self._wake.clear()
            if self._stop.is_set():
                break
            if time.monotonic() >= self._next_flush:
                self.flush()
            elif len(self._pending) >= self.batch_messages:
                with self._lock:
                    if not self._finished:
                        self._drain()

    @property
    def finished(self) -> bool:
        return self._finished

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        # A run that died without `sim.finish()` still gets a finished file (and the flusher thread stops).
        self.close()

    def _open(self, sim: Simulation) -> None:
        scenario: Scenario = sim.scenario
        self._ids = [v.id for v in scenario.vehicles]
        # The compiled JSON writers (loaded with the control step's kernel; the Python templates, which write
        # the same bytes, until they are ready: a cold cache compiles in the background).
        compiled.ensure_ready()
        if self.zstd_level is None:
            self.zstd_level = zstd_level_for(len(self._ids))
        x0, y0, x1, y1 = scenario.polygon().bounds
        self._draw_decimals = foxglove.draw_decimals(max(x1 - x0, y1 - y0))
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._stream = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        chunked = hasattr(Writer, "flush")
        writer = _BatchWriter(
            self._stream,
            chunk_size=self.chunk_size,
            compression=CompressionType.ZSTD,
            use_chunking=chunked,
        )
        writer.start(profile="", library=f"rsv-coverage/{engine_version()}")
        for topic, name, schema in _topic_schema_bytes():
            schema_id = writer.register_schema(name, SCHEMA_ENCODING, schema)
            self._channels[topic] = writer.register_channel(topic, MESSAGE_ENCODING, schema_id)
        self._writer = writer
        scenario_json = scenario.model_dump(mode="json")
        writer.add_metadata("scenario", {"name": scenario.name, "json": json.dumps(scenario_json)})
        writer.add_metadata(
            "rsv",
            {
                "engine_version": engine_version(),
                "engine_fingerprint": engine_fingerprint(),
                "fleet_rate_hz": repr(self.fleet_rate_hz),
                "scene_rate_hz": repr(self.scene_rate_hz),
                "flush_interval_s": repr(self.flush_interval_s),
                "log_time": "simulation time, ns",
                "publish_time": "wall clock when written, Unix ns",
            },
        )
        t0 = sim.t_s
        self._write("/scenario", t0, scenario_json)
        cols, modes = sim.fleet_columns(derived=False)
        self._pending.append((_FLEET, t0, cols, modes))
        self._last_fleet_t = t0
        self._next_fleet = math.floor(t0 * self.fleet_rate_hz + 1e-6) + 1
        self._pending.append((_SCENE, t0, cols, modes, scenario, sim.partition, tuple(getattr(sim, "paths", ()))))
        self._next_scene = math.floor(t0 * self.scene_rate_hz + 1e-6) + 1
        self.flush()
        self._flusher = threading.Thread(target=self._write_loop, name="mcap-writer", daemon=True)
        self._flusher.start()

    def _write(self, topic: str, t_s: float, message: Any) -> None:
        self._write_bytes(topic, t_s, encode_json(message))

    def _write_bytes(self, topic: str, t_s: float, data: bytes, publish_ns: int | None = None) -> None:
        # Callers hold self._lock (or own the writer alone, as _open does).
        assert self._writer is not None
        self._writer.add_message(self._channels[topic], t_ns(t_s), data,
                                 time.time_ns() if publish_ns is None else publish_ns)
        self._dirty = True
        self.message_counts[topic] += 1

    # --- messages -------------------------------------------------------------------------------------
    # The hooks only take cheap snapshots (arrays, references to objects the simulation never changes) and
    # queue them; `_drain` encodes the queue in order, /fleet vectorised over the whole batch, at the latest
    # every flush interval. Until then the queue is lost with a killed process, as is an unflushed chunk.

    def _drain(self) -> None:
        """Encode and write every queued message, in order (the caller holds self._lock)."""
        _zstd_level.level = self.zstd_level  # for the chunks the writer closes on this thread (until the next)
        pending = self._pending
        items = [pending.popleft() for _ in range(len(pending))]  # a deque: appends meanwhile wait for the next
        if not items or self._writer is None:
            return
        fleet = iter(self._fleet_messages([it for it in items if it[0] is _FLEET]))
        scene_texts = iter(self._scene_texts(items))
        coverage = iter(self._coverage_texts([it for it in items if it[0] is _COVERAGE]))
        channels, counts = self._channels, self.message_counts
        fleet_ch, scene_ch, coverage_ch = channels["/fleet"], channels["/scene"], channels["/coverage"]
        ids: list[int] = []
        datas: list[bytes] = []
        for item in items:
            kind = item[0]
            if kind is _FLEET:
                ids.append(fleet_ch)
                datas.append(next(fleet))
            elif kind is _SCENE:
                ids.append(scene_ch)
                datas.append(self._scene_bytes(*item[1:], texts=next(scene_texts)))
            elif kind is _COVERAGE:
                ids.append(coverage_ch)
                datas.append(next(coverage))
            else:
                topic = item[2]
                if topic == "/params":
                    self._scene_scenario = None  # stations or density may have changed: static entities again
                ids.append(channels[topic])
                datas.append(encode_json(item[3]))
        chans = np.array(ids, dtype=np.int64)
        per_channel = np.bincount(chans, minlength=max(channels.values()) + 1).tolist()
        for topic, channel_id in channels.items():
            counts[topic] += per_channel[channel_id]
        log_ns = t_ns_array([it[1] for it in items])
        # One publish time per batch (when it was written): ns digits per message would be ~1% of the log.
        self._writer.add_batch(chans, log_ns, datas, time.time_ns())
        self._dirty = True

    def _fleet_messages(self, items: list[Any]) -> list[bytes]:
        """The /fleet messages of queued (kind, t, cols (24, N), modes (N,)) snapshots, columnar JSON."""
        if not items:
            return []
        cols = complete_fleet_columns(np.stack([it[2] for it in items]))  # (K, 24, N), not rounded
        return jsonfmt.fleet_messages([it[1] for it in items], cols, np.stack([it[3] for it in items]),
                                      ids=self._ids, mode_names=_MODE_NAMES, scalars=FLEET_SCALARS,
                                      decimals=_FLEET_DECIMALS, use_kernel=jsonscene.available())

    def _scene_texts(self, items: list[Any]) -> list[tuple[bytes | None, bytes | None, bytes | None]]:
        """Per queued scene, its vehicle entities, its Voronoi edges and its centroids and status as JSON, each
        kind in one pass (SceneBuilder.vehicles_json_batch, voronoi_json_batch, marks_json_batch) when the
        scene builder stays the same over the batch (else None: the scene encodes its own)."""
        scenes = [it for it in items if it[0] is _SCENE]
        builder = self._scene
        if (not scenes or builder is None or not self._ids
                or any(it[4] is not self._scene_scenario for it in scenes)
                or any(it[0] is _JSON and it[2] == "/params" for it in items)):
            return [(None, None, None)] * len(scenes)
        cols = np.stack([it[2] for it in scenes])  # (K, 24, N)
        modes = np.stack([it[3] for it in scenes])
        stamps = [foxglove.stamp_json(it[1]) for it in scenes]
        vehicles = builder.vehicles_json_batch(stamps, encode_json, ids=self._ids, modes=modes, x=cols[:, 0],
                                               y=cols[:, 1], psi_b=cols[:, 2], energy_mv=cols[:, 9],
                                               h_en_mv=cols[:, 10]) or [None] * len(scenes)
        drawn = [k for k, it in enumerate(scenes) if it[5] is not None and it[5].n]
        voronoi: list[bytes | None] = [None] * len(scenes)
        edges = builder.voronoi_json_batch([stamps[k] for k in drawn], encode_json,
                                           [scenes[k][5].flat_cells() for k in drawn])
        if edges is not None:
            for k, text in zip(drawn, edges, strict=True):
                voronoi[k] = text
        parts = [it[5] for it in scenes]
        marks = builder.marks_json_batch([it[1] for it in scenes], stamps, encode_json,
                                         [None if p is None else p.centroids for p in parts],
                                         [None if p is None else float(p.H) for p in parts])
        return list(zip(vehicles, voronoi, marks, strict=True))

    def _coverage_bytes(self, t: float, partition: Any, ids: tuple[str, ...]) -> bytes:
        """A /coverage message by the Python template (the reference of jsonscene's kernel)."""
        n_sites = len(partition.masses)
        ids = self._coverage_ids(partition, ids)
        # Vertices as drawn (foxglove.draw_decimals: 1 cm in a 100 m area), centroids and targets to 1 mm, masses
        # and costs to 5 significant digits (H itself in full); a target is left out where it is the centroid.
        flat, lengths = self._rounded_rings(partition)
        centroids = np.round(np.asarray(partition.centroids, dtype=float), 3).tolist()
        targets = np.round(np.asarray(partition.targets, dtype=float), 3).tolist()
        masses, costs = _five_digits(partition.masses), _five_digits(partition.costs)
        cells, k0 = [], 0
        for k in range(n_sites):
            cell_rings = []
            for m in lengths[k]:
                cell_rings.append(flat[k0:k0 + m])
                k0 += m
            cell = {"id": ids[k], "rings": cell_rings, "centroid": centroids[k], "mass": masses[k], "cost": costs[k]}
            if targets[k] != centroids[k]:
                cell["target"] = targets[k]
            cells.append(cell)
        return encode_json({"t_s": t, "H": float(partition.H), "cells": cells})

    def _coverage_texts(self, items: list[Any]) -> list[bytes]:
        """The /coverage messages of queued (kind, t, partition, ids) snapshots: one jsonscene call for the
        batch (the same bytes as _coverage_bytes) where it holds the same cells throughout, else one by one."""
        if not items:
            return []
        parts = [it[2] for it in items]
        ids = self._coverage_ids(parts[0], items[0][3])
        n = len(parts[0].masses)
        same = all(len(p.masses) == n and self._coverage_ids(p, it[3]) == ids
                   for p, it in zip(parts, items, strict=True))
        if jsonscene.available() and n and same:
            # each number as encode_json writes it alone, all in one call
            times = encode_json([float(it[1]) for it in items])[1:-1].split(b",")
            hs = encode_json([float(p.H) for p in parts])[1:-1].split(b",")
            heads = [b'{"t_s":%b,"H":%b,"cells":[' % th for th in zip(times, hs, strict=True)]
            flats = [p.flat_cells() for p in parts]
            flat, lengths, counts = (np.concatenate([f[k] for f in flats]) for k in range(3))
            masses = encode_json(_five_digits(np.concatenate([p.masses for p in parts])))
            costs = encode_json(_five_digits(np.concatenate([p.costs for p in parts])))
            texts = jsonscene.coverage_json(heads, foxglove.escaped_ids(ids, encode_json), flat, lengths, counts,
                                            self._draw_decimals, np.stack([p.centroids for p in parts]),
                                            np.stack([p.targets for p in parts]), masses, costs)
            if texts is not None:
                return texts
        return [self._coverage_bytes(it[1], it[2], it[3]) for it in items]

    @staticmethod
    def _coverage_ids(partition: Any, ids: tuple[str, ...]) -> tuple[str, ...]:
        """The cells' ids: the vehicles of the partition, in its order (site<k> where they do not match)."""
        n_sites = len(partition.masses)
        return ids if len(ids) == n_sites else tuple(f"site{k}" for k in range(n_sites))

    def _rounded_rings(self, partition: Any) -> tuple[list[list[float]], list[list[int]]]:
        """foxglove.rounded_rings of a partition, once for its /coverage and its scene."""
        cached = self._rings_cache
        if cached is None or cached[0] is not partition:
            cached = self._rings_cache = (partition, foxglove.rounded_rings(partition.cells, self._draw_decimals))
        return cached[1]

    def _scene_bytes(
        self, t: float, cols: Any, modes: Any, scenario: Scenario, partition: Any, paths: tuple[Any, ...], *,
        texts: tuple[bytes | None, bytes | None, bytes | None] = (None, None, None),
    ) -> bytes:
        deleted: list[str] = []
        if self._scene is None or scenario is not self._scene_scenario:
            self._scene = foxglove.SceneBuilder.from_scenario(scenario)
            self._scene_scenario = scenario
            ids = self._scene.static_ids()
            deleted = [i for i in self._static_ids if i not in ids]  # e.g. the density after a uniform edit
            self._static_ids = ids
            self._static_due = True
        # Static entities (area, land, density, docks) persist in Foxglove (lifetime 0: until replaced), so
        # they are sent with the first scene and again after an edit; the rest at the scene rate.
        with_static, self._static_due = self._static_due, False
        vehicles_text, voronoi_text, marks_text = texts  # from _scene_texts
        if vehicles_text is not None:  # the per-vehicle lists are not needed
            vehicles: dict[str, Any] = {"vehicles_text": vehicles_text}
        else:
            vehicles = {"ids": self._ids, "modes": [_MODE_NAMES[m] for m in modes.tolist()], "x": cols[0].tolist(),
                        "y": cols[1].tolist(), "psi_b": cols[2].tolist(), "energy_mv": cols[9].tolist(),
                        "h_en_mv": cols[10].tolist()}
        return self._scene.encode(
            t,
            encode_json,
            with_static=with_static,
            deleted=deleted,
            cells_raw=partition.cells if voronoi_text is None and partition is not None and partition.n else None,
            centroids=partition.centroids if partition is not None else None,
            H=float(partition.H) if partition is not None else None,
            paths=paths,
            voronoi_text=voronoi_text,
            marks_text=marks_text,
            **vehicles,
        )
