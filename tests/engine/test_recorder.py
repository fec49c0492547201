"""The MCAP run log: schema-valid on every topic, Foxglove-readable, crash-safe under SIGKILL."""

import json
import math
import multiprocessing
import os
import random
import re
import signal
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from jsonschema.validators import validator_for
from mcap.reader import NonSeekingReader, make_reader
from mcap.stream_reader import StreamReader

from rsv_engine.control.modes import MARGIN_WARN_MV
from rsv_engine.log.recorder import FLEET_SCALARS, TOPICS, McapRecorder, t_ns
from rsv_engine.mission.presets import get_preset
from rsv_engine.sim.simulation import Simulation

BIN = Path(sys.executable).parent
RSV = (
    [str(BIN / "rsv")] if (BIN / "rsv").exists() else [sys.executable, "-m", "rsv_engine.cli"]
)


def rsv(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([*RSV, *args], capture_output=True, text=True, timeout=timeout)


def read_topics(path: Path, *topics: str) -> dict[str, list[tuple[bytes, int]]]:
    """Raw messages and log times of some topics, with the seeking reader (needs a footer)."""
    out: dict[str, list[tuple[bytes, int]]] = {t: [] for t in topics}
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(topics=list(topics), log_time_order=False):
            out[channel.topic].append((message.data, message.log_time))
    return out


def decoded(messages: list[tuple[bytes, int]]) -> list[tuple[dict, int]]:
    return [(json.loads(data), log_time) for data, log_time in messages]


def read_prefix(path: Path) -> tuple[list, list, Exception | None]:
    """Messages and channels of a possibly cut file with the standard non-seeking reader, up to the cut."""
    messages, error = [], None
    reader = NonSeekingReader(open(path, "rb"))
    channels: dict[int, str] = {}
    try:
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            channels[channel.id] = channel.topic
            messages.append(message)
    except Exception as exc:  # the reader stops at the cut with an mcap/struct/zstd error
        error = exc
    return messages, list(channels.values()), error


@pytest.fixture(scope="module")
def paper_run(paper_reproduction):
    """The suite's whole 700 s paper run (`rsv reproduce`), recorded as every user run is."""
    out, _stdout = paper_reproduction
    return out


def test_a_run_writes_its_log_beside_the_summary(paper_run):
    assert (paper_run / "summary.json").is_file() and (paper_run / "run.mcap").is_file()
    assert (paper_run / "run.mcap").read_bytes()[:8] == b"\x89MCAP0\r\n"


# The `jsonschema` package is pure Python (~1 ms per /fleet message, ~9 ms per /scene message; ~47 s of the
# suite on 2 cores for the 24 000 messages of a paper run): by default it checks every message, as the issue
# asks. RSV_QUICK_SCHEMA_CHECK=1 (for local iterations) checks every STRIDE-th message of the high-rate
# topics only. jsonschema_rs, a compiled validator of the same drafts, checks every message either way.
HIGH_RATE = {"/fleet", "/scene", "/coverage"}
STRIDE = 10 if os.environ.get("RSV_QUICK_SCHEMA_CHECK") else 1


def _schemas(path: Path) -> dict[int, tuple[str, dict]]:
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return {c.id: (c.topic, json.loads(summary.schemas[c.schema_id].data)) for c in summary.channels.values()}


def _validate_share(path: Path, share: int, n_shares: int) -> tuple[int, str | None]:
    """Validate this worker's share of the messages chosen for the `jsonschema` package."""
    validators = {}
    for cid, (_topic, doc) in _schemas(path).items():
        cls = validator_for(doc)  # the dialect the schema declares (draft 2020-12)
        cls.check_schema(doc)
        validators[cid] = cls(doc)  # compiled once per schema
    seen: dict[int, int] = {}
    chosen = count = 0
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            k = seen[channel.id] = seen.get(channel.id, -1) + 1
            if channel.topic in HIGH_RATE and k % STRIDE:
                continue
            chosen += 1
            if chosen % n_shares != share:
                continue
            error = next(validators[channel.id].iter_errors(json.loads(message.data)), None)
            if error is not None:
                return count, f"{channel.topic} at {message.log_time} ns: {error.message} at {list(error.path)}"
            count += 1
    return count, None


def test_every_message_validates_against_its_channel_schema(paper_run):
    path = paper_run / "run.mcap"
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    for channel in summary.channels.values():
        assert channel.message_encoding == "json" and summary.schemas[channel.schema_id].encoding == "jsonschema"
    assert {c.topic for c in summary.channels.values()} == set(TOPICS)
    counts = {c.topic: summary.statistics.channel_message_counts.get(c.id, 0) for c in summary.channels.values()}
    n = max(1, min(4, os.cpu_count() or 1))
    with ProcessPoolExecutor(n, mp_context=multiprocessing.get_context("fork")) as pool:
        results = list(pool.map(_validate_share, [path] * n, range(n), [n] * n))
    for _count, error in results:
        assert error is None, error
    expected = sum(-(-c // STRIDE) if t in HIGH_RATE else c for t, c in counts.items())
    assert sum(c for c, _ in results) == expected and counts["/scene"] > 3000
    # Every message with the compiled validator.
    jsonschema_rs = pytest.importorskip("jsonschema_rs")
    compiled = {cid: jsonschema_rs.validator_for(doc) for cid, (_t, doc) in _schemas(path).items()}
    n_all = 0
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            doc = json.loads(message.data)
            if not compiled[channel.id].is_valid(doc):
                error = next(compiled[channel.id].iter_errors(doc))
                pytest.fail(f"{channel.topic} at {message.log_time} ns: {error}")
            n_all += 1
    assert n_all == summary.statistics.message_count > 20_000


def test_both_validators_reject_a_scene_without_its_required_fields(paper_run):
    """The schemas have teeth: a SceneUpdate entity without `frame_id`, a pose without orientation fail."""
    ((data, _),) = read_topics(paper_run / "run.mcap", "/scene")["/scene"][-1:]
    schema = next(doc for _cid, (t, doc) in _schemas(paper_run / "run.mcap").items() if t == "/scene")
    good = json.loads(data)
    no_frame = json.loads(data)
    del no_frame["entities"][0]["frame_id"]
    no_orientation = json.loads(data)
    del no_orientation["entities"][-1]["arrows"][0]["pose"]["orientation"]
    checkers = [validator_for(schema)(schema).is_valid]
    jsonschema_rs = pytest.importorskip("jsonschema_rs")
    checkers.append(jsonschema_rs.validator_for(schema).is_valid)
    for is_valid in checkers:
        assert is_valid(good) and not is_valid(no_frame) and not is_valid(no_orientation)


def test_reader_reads_the_file_end_to_end(paper_run):
    path = paper_run / "run.mcap"
    with open(path, "rb") as f:
        reader = make_reader(f)
        stats = reader.get_summary().statistics
        n = sum(1 for _ in reader.iter_messages())
    assert n == stats.message_count
    # The sequential reader agrees and reaches the footer without error.
    streamed, _, error = read_prefix(path)
    assert error is None and len(streamed) == stats.message_count
    records = list(StreamReader(open(path, "rb"), validate_crcs=True).records)
    assert type(records[-1]).__name__ == "Footer"


def test_topics_rates_and_log_times(paper_run):
    out = paper_run
    by_topic = read_topics(out / "run.mcap", "/scenario", "/fleet", "/scene", "/coverage", "/summary")
    for topic in ("/scenario", "/fleet", "/summary"):
        by_topic[topic] = decoded(by_topic[topic])
    summary = json.loads((out / "summary.json").read_text())
    duration = summary["sim_time_s"]
    # /scenario once at t = 0 and the same scenario as MCAP metadata.
    ((scenario, t0),) = by_topic["/scenario"]
    assert t0 == 0 and scenario == get_preset("paper").model_dump(mode="json")
    with open(out / "run.mcap", "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert json.loads(meta["scenario"]["json"]) == scenario
    # /fleet at 20 Hz of simulation time; log time = simulation time in ns.
    fleet = by_topic["/fleet"]
    times = np.array([m["t_s"] for m, _ in fleet])
    assert len(fleet) == round(duration * 20) + 1
    assert np.allclose(np.diff(times), 0.05, atol=1e-9)
    assert all(lt == round(m["t_s"] * 1e9) for m, lt in fleet)
    # Columnar: ids, modes, one array per field and the targets, each with one entry per vehicle.
    assert all(len(m[k]) == 6 for m, _ in fleet for k in ("id", "mode", *FLEET_SCALARS, "target"))
    # /scene at ~5 Hz, /coverage at every CVT update (10 Hz), /summary = summary.json at the end.
    assert len(by_topic["/scene"]) == round(duration * 5) + 1
    assert abs(len(by_topic["/coverage"]) - duration * 10) <= 20
    ((final, t_end),) = by_topic["/summary"]
    assert t_end == round(duration * 1e9)
    assert {k: v for k, v in final.items() if k != "wall_time_s" and k != "real_time_factor"} == {
        k: v for k, v in summary.items() if k != "wall_time_s" and k != "real_time_factor"
    }
    # /coverage carries polygons, centroids, masses and H.
    ((cov, _),) = decoded(by_topic["/coverage"][-1:])
    assert math.isclose(cov["H"], sum(c["cost"] for c in cov["cells"]), rel_tol=1e-4)  # costs to 5 digits
    assert sum(c["mass"] for c in cov["cells"]) == pytest.approx(100.0 * 100.0, rel=1e-4)  # masses to 5 digits


def test_events_are_foxglove_logs_of_the_mode_changes(paper_run):
    out = paper_run
    logs = [m for m, _lt in decoded(read_topics(out / "run.mcap", "/events")["/events"])]
    summary = json.loads((out / "summary.json").read_text())
    modes = [e for e in summary["events"]]
    mode_logs = [m for m in logs if "->" in m["message"]]
    assert len(mode_logs) == len(modes) and modes
    for log, event in zip(mode_logs, modes, strict=True):
        assert log["level"] == 2 and log["name"] == event["vehicle"]  # INFO, named after the vehicle
        assert log["timestamp"]["sec"] + log["timestamp"]["nsec"] * 1e-9 == pytest.approx(event["t_s"], abs=1e-9)
    alerts = [m for m in logs if m["level"] == 3]
    assert len(alerts) == len(summary["alerts"])


def test_scene_update_draws_boats_cells_stations_and_battery_bars(paper_run):
    got = read_topics(paper_run / "run.mcap", "/fleet", "/scene")
    scenes = decoded(got["/scene"][:: max(1, len(got["/scene"]) // 40)])  # 40 scenes spread over the run
    wanted = {lt for _, lt in scenes}
    fleet = {lt: m for m, lt in decoded([(d, lt) for d, lt in got["/fleet"] if lt in wanted])}
    scenario = get_preset("paper")
    stations = {s.id: s for s in scenario.stations}
    # Static entities (area, stations) once, with the first scene (no edit in this run): they persist.
    all_ids = [[e["id"] for e in decoded([m])[0][0]["entities"]] for m in got["/scene"]]
    assert "stations" in all_ids[0] and "region" in all_ids[0]
    assert sum(ids.count("stations") + ids.count("region") for ids in all_ids[1:]) == 0
    first = {e["id"]: e for e in decoded(got["/scene"][:1])[0][0]["entities"]}
    cyl = first["stations"]["cylinders"]
    assert [c["size"]["x"] for c in cyl] == [2 * s.radius_m for s in stations.values()]
    for scene, lt in scenes:
        assert scene["deletions"] == []
        ents = {e["id"]: e for e in scene["entities"]}
        for e in ents.values():
            assert e["frame_id"] == "map"
            assert e["timestamp"]["sec"] * 10**9 + e["timestamp"]["nsec"] == lt
        f = fleet[lt]
        state = {vid: {k: f[k][i] for k in ("mode", "psi_b", "E", "h_en")} for i, vid in enumerate(f["id"])}
        for vid, v in state.items():
            ent = ents[f"vehicle/{vid}"]
            (arrow,) = ent["arrows"]
            q = arrow["pose"]["orientation"]
            # drawn to 1e-3 of the quaternion (heading within ~2 mrad), logged to 1 mrad
            assert math.isclose(q["x"] ** 2 + q["y"] ** 2 + q["z"] ** 2 + q["w"] ** 2, 1.0, rel_tol=3e-3)
            heading = 2 * math.atan2(q["z"], q["w"])
            assert abs(math.remainder(heading - v["psi_b"], 2 * math.pi)) < 3e-3
            (bar,) = ent["cubes"]
            frac = (v["E"] - 3000.0) / 1200.0
            assert bar["size"]["z"] == pytest.approx(max(frac, 0.01) * 2 * 2.5, abs=1e-3)
            green, amber, red = (0.15, 0.80, 0.25), (1.0, 0.7, 0.0), (0.9, 0.1, 0.1)
            expected = green if v["h_en"] > MARGIN_WARN_MV else amber if v["h_en"] > 1 else red
            assert (bar["color"]["r"], bar["color"]["g"], bar["color"]["b"]) == expected
            (label,) = ent["texts"]
            assert label["text"].startswith(f"{vid} {v['mode']}")
        if lt == 0:  # the first scene is drawn before the first CVT update
            assert "voronoi" not in ents and "centroids" not in ents
            continue
        (edges,) = ents["voronoi"]["lines"]
        assert edges["type"] == 2 and len(edges["indices"]) % 2 == 0
        assert max(edges["indices"]) < len(edges["points"])
        n_active = sum(v["mode"] in ("COVER", "LEAVE") for v in state.values())
        assert len(ents["centroids"]["spheres"]) == n_active


# A wall-clock latency bound (the recorder's writer thread must be scheduled within it): meaningful on a quiet
# machine only, so in the timing tier. CI's crash-loss checks are the SIGKILL tests (recovered log, loss window).
@pytest.mark.timing
def test_timed_flush_bounds_what_a_crash_loses(tmp_path):
    """Without finishing the file, what is on disk lags the simulation by at most the flush interval."""
    path = tmp_path / "live.mcap"
    interval = 0.25
    # Chunks far larger than what a second of this run writes: only the timed flush puts data on disk.
    rec = McapRecorder(path, flush_interval_s=interval, chunk_size=512 * 1024 * 1024)
    sim = Simulation(get_preset("paper"), observers=[rec])
    history: list[tuple[float, float]] = []  # (wall, sim time) after each step
    start = time.monotonic()
    # 1.5 s of stepping, and at least 4 timed flushes (a stall of the machine, e.g. kernels loading in the
    # background on a cold process, may take some of those 1.5 s: the bound must hold all the same)
    while time.monotonic() - start < 1.5 or (rec.n_flushes < 4 and time.monotonic() - start < 30.0):
        sim.step()
        history.append((time.monotonic(), sim.t_s))
    now = time.monotonic()
    messages, _, error = read_prefix(path)
    assert rec.n_flushes >= 4
    last_on_disk = max(m.log_time for m in messages) * 1e-9
    # The sim time reached `interval` (plus one step of slack) before now must be on disk.
    reached = max(t for w, t in history if w <= now - interval - 0.05)
    assert last_on_disk >= reached - 0.05 - 1e-9, (last_on_disk, reached, sim.t_s)
    assert error is not None  # no footer yet: the test really reads the prefix of an unfinished file
    rec.close()


def test_a_paused_run_is_flushed_too(tmp_path):
    """Data written just before the simulation stops stepping (paused, or one very slow step) reaches disk."""
    path = tmp_path / "paused.mcap"
    rec = McapRecorder(path, flush_interval_s=0.2, chunk_size=512 * 1024 * 1024)
    sim = Simulation(get_preset("paper"), observers=[rec])
    sim.step()  # the first flush (at start), then data that only a timed flush can write
    for _ in range(99):
        sim.step()
    assert max(m.log_time for m in read_prefix(path)[0]) < t_ns(sim.t_s)
    time.sleep(0.6)  # no steps: only the recorder's idle flusher can write now
    assert max(m.log_time for m in read_prefix(path)[0]) == t_ns(sim.t_s)
    rec.close()


def _progress_sim_time(stderr: str) -> float | None:
    """The last sim time in the CLI's progress output, if it prints one."""
    found = re.findall(r"(\d+(?:\.\d+)?)/\d+(?:\.\d+)? sim s", stderr)
    return float(found[-1]) if found else None


def test_sigkill_at_random_moments_leaves_a_recoverable_log(tmp_path):
    rng = random.Random(int(os.environ.get("RSV_KILL_SEED", "20261214")))
    # Five runs side by side, each killed at a random moment of its first seconds (one per 0.5 s window).
    delays = [rng.uniform(0.3 + 0.5 * k, 0.8 + 0.5 * k) for k in range(5)]
    runs = []
    for k in range(5):
        out = tmp_path / f"kill{k}"
        proc = subprocess.Popen(
            [*RSV, "simulate", "--preset", "paper", "--out", str(out)],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        runs.append({"proc": proc, "log": out / "run.mcap", "delay": delays[k], "started": None, "killed": None})
    try:
        deadline = time.monotonic() + 120
        while any(r["killed"] is None for r in runs):
            assert time.monotonic() < deadline, "the runs did not start"
            for r in runs:
                if r["killed"] is not None:
                    continue
                assert r["proc"].poll() is None, r["proc"].stderr.read()[-2000:]
                if r["started"] is None and r["log"].exists() and r["log"].stat().st_size > 0:
                    r["started"] = time.monotonic()  # the recorder has written its first flush
                if r["started"] is not None and time.monotonic() >= r["started"] + r["delay"]:
                    r["killed"] = time.time_ns()
                    os.kill(r["proc"].pid, signal.SIGKILL)
            time.sleep(0.005)
        for r in runs:
            _, r["stderr"] = r["proc"].communicate(timeout=30)
    finally:
        for r in runs:
            if r["proc"].poll() is None:
                r["proc"].kill()
    for k, r in enumerate(runs):
        what = f"kill {k} after {r['delay']:.2f} s"
        assert r["proc"].returncode == -signal.SIGKILL, f"{what}: the run ended before the kill"
        messages, _, _ = read_prefix(r["log"])
        assert messages, f"{what}: nothing readable"
        # Readable up to ~1 s of wall time before the kill (the 1 s flush interval + scheduling slack), by
        # the wall clock each message carries as its publish time.
        lag_s = (r["killed"] - max(m.publish_time for m in messages)) * 1e-9
        assert lag_s <= 1.5, f"{what}: the file stops {lag_s:.2f} s of wall time before the kill"
        reached = _progress_sim_time(r["stderr"])
        last_t = max(m.log_time for m in messages) * 1e-9
        if reached is not None:
            # Cross-check on the CLI's own clock: its progress line is at most ~0.5 s old, so the log may end
            # at most ~1.5 s of wall time (at the run's real-time factor) before the sim time it printed.
            rtf = reached / r["delay"]
            assert last_t >= reached - 1.5 * rtf - 1.0, (what, last_t, reached, rtf)
        # `rsv log recover` writes a finished file that the standard (seeking) reader opens.
        fixed = tmp_path / f"fixed{k}.mcap"
        rec = rsv("log", "recover", str(r["log"]), str(fixed))
        assert rec.returncode == 0, rec.stderr
        kept = int(re.search(r"kept (\d+) messages", rec.stdout).group(1))
        assert kept == len(messages)
        with open(fixed, "rb") as f:
            reader = make_reader(f)
            assert reader.get_summary().statistics.message_count == kept
            again = list(reader.iter_messages(log_time_order=False))
        assert [m.data for _s, _c, m in again] == [m.data for m in messages]


def test_scene_kernels_write_the_bytes_of_the_dict_messages(monkeypatch):
    """The scene's two encoders: jsonscene's kernels (vehicles, Voronoi edges) give, byte for byte, the dict
    builder's message encoded (the plain reference, which the recorder takes without the kernels or where they
    decline: ids that need JSON escaping, non-finite values)."""
    from rsv_engine.log import foxglove, jsonscene
    from rsv_engine.log.recorder import encode_json
    from rsv_engine.sim import compiled

    compiled.warm_up()  # (the writers load with the control step's kernel)
    assert jsonscene.available()
    scenario = get_preset("paper").model_copy(update={"duration_s": 3.0})
    sim = Simulation(scenario)
    sim.run()
    st, p = sim.state(), sim.partition
    builder = foxglove.SceneBuilder.from_scenario(scenario)
    ids = ['rsv"1', "rsv\\2", "rsv3 é", "rsv4", "rsv5", "rsv6"]
    for energy in (st.E.tolist(), [float("nan"), *st.E.tolist()[1:]]):
        kw = dict(ids=ids, modes=list(st.modes), x=st.x.tolist(), y=st.y.tolist(), psi_b=st.psi_b.tolist(),
                  energy_mv=energy, h_en_mv=st.h_en.tolist(), centroids=p.centroids, H=float(p.H),
                  paths=())  # fmt: skip
        want = encode_json(builder.message(3.0, cells=p.cells, **kw))
        rounded = foxglove.rounded_rings(p.cells, builder.decimals)
        assert builder.encode(3.0, encode_json, cells_raw=p.cells, **kw) == want
        assert builder.encode(3.0, encode_json, cells_rounded=rounded, **kw) == want
        with monkeypatch.context() as m:
            m.setattr(jsonscene, "available", lambda: False)
            assert builder.encode(3.0, encode_json, cells_raw=p.cells, **kw) == want
    stamps = [foxglove.stamp_json(3.0)]
    edges = builder.voronoi_json_batch(stamps, encode_json, [p.flat_cells()])
    assert edges == [encode_json(foxglove.voronoi_entity(foxglove.timestamp(3.0), *rounded))]
    assert builder.decimals == 2  # a 100 m area is drawn to 1 cm
    assert [foxglove.draw_decimals(e) for e in (5.0, 100.0, 1000.0, 5000.0, 1e5)] == [3, 2, 1, 0, 0]


def test_marks_template_writes_the_bytes_of_the_dict_entities():
    """The scene's centroids and status text (SceneBuilder.marks_json, a template per message) are the bytes
    the dict builder's entities encode to: negative zero, NaN, large and tiny values, no centroids, no H."""
    from rsv_engine.log import foxglove
    from rsv_engine.log.recorder import encode_json

    builder = foxglove.SceneBuilder.from_scenario(get_preset("paper"))
    rng = np.random.default_rng(3)
    cases = [rng.uniform(-50.0, 150.0, (6, 2)), np.array([[-0.0, 0.004], [float("nan"), 1e7], [1e-9, -3.3333]]),
             np.zeros((0, 2))]
    batch: list[tuple[float, object, float | None, bytes]] = []
    for t, centroids in zip((0.25, 1234.5, 3.0), cases, strict=True):
        for H in (float(rng.uniform(0, 1e6)), None):
            stamp = foxglove.timestamp(t)
            want = encode_json(builder.cell_entities(t, stamp, centroids=centroids, H=H))[1:-1]
            assert builder.marks_json(t, foxglove.stamp_json(t), encode_json, centroids, H) == want
            batch.append((t, centroids, H, want))
    batch.insert(2, (7.5, None, None, b""))  # a scene before the first partition
    # marks_json_batch (the recorder's: one encode call for the centroids of all) gives each message's bytes
    times, cents, Hs, wants = zip(*batch, strict=True)
    stamps = [foxglove.stamp_json(t) for t in times]
    assert builder.marks_json_batch(times, stamps, encode_json, cents, Hs) == list(wants)


@pytest.mark.parametrize("preset", ["paper", "harbour"])
def test_coverage_batches_are_the_bytes_of_the_template_one_by_one(tmp_path, monkeypatch, preset):
    """A batch of /coverage messages written by one jsonscene call (McapRecorder._coverage_texts) is, message
    for message, what the Python template writes; the kernel does not decline on a real run (islands too)."""
    from rsv_engine.log import jsonscene
    from rsv_engine.sim import compiled

    compiled.warm_up()
    parts: list[tuple[str, float, object, tuple[str, ...]]] = []

    class Keep(McapRecorder):
        def on_coverage(self, sim, partition):
            parts.append(("coverage", sim.t_s, partition, tuple(sim.partition_ids)))

    rec = Keep(tmp_path / "run.mcap")
    Simulation(get_preset(preset).model_copy(update={"duration_s": 3.0}), observers=[rec]).run()
    assert len(parts) >= 20
    calls: list[object] = []
    kernel = jsonscene.coverage_json
    monkeypatch.setattr(jsonscene, "coverage_json", lambda *a: calls.append(kernel(*a)) or calls[-1])
    batch = rec._coverage_texts(parts)
    monkeypatch.undo()
    assert len(calls) == 1 and calls[0] is not None
    assert batch == [rec._coverage_bytes(t, p, ids) for _, t, p, ids in parts]

def _messages(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    out: dict[str, list[tuple[int, bytes]]] = {}
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append((message.log_time, message.data))
    return out


@pytest.mark.parametrize("rates", [(20.0, 5.0), (7.0, 3.0)])
def test_kernel_samples_log_the_same_messages_as_the_numpy_steps(tmp_path, rates):
    """The compiled kernel records the /fleet and /scene samples without stopping (Simulation.sample_steps);
    its log is the numpy engine's, message for message, at any rates (7 / 3 Hz: samples between CVT stops).
    Two recorders on one run (different rates) each get exactly their own samples."""
    from rsv_engine.sim import compiled

    compiled.warm_up()  # else a stale numba cache would mean numpy steps while it compiles
    fleet_hz, scene_hz = rates
    base = get_preset("paper").model_copy(update={"duration_s": 6.0})
    logs = {}
    for engine in ("numpy", "compiled"):
        path, other = tmp_path / f"{engine}.mcap", tmp_path / f"{engine}-other.mcap"
        recorders = [McapRecorder(path, fleet_rate_hz=fleet_hz, scene_rate_hz=scene_hz)]
        if engine == "compiled":
            recorders.append(McapRecorder(other, fleet_rate_hz=4.0, scene_rate_hz=1.0))
        sim = Simulation(base.model_copy(update={"engine": engine}), observers=recorders)
        sim.run()
        assert sim._numpy_steps == (sim.step_index if engine == "numpy" else 0)
        logs[engine] = _messages(path)
    a, b = logs["numpy"], logs["compiled"]
    assert len(a["/fleet"]) == math.floor(6.0 * fleet_hz + 1e-6) + 1
    assert len(a["/scene"]) == math.floor(6.0 * scene_hz + 1e-6) + 1
    for topic in ("/fleet", "/scene", "/coverage", "/events", "/params"):
        assert a.get(topic) == b.get(topic), topic
    solo = tmp_path / "solo.mcap"
    Simulation(base, observers=[McapRecorder(solo, fleet_rate_hz=4.0, scene_rate_hz=1.0)]).run()
    two, one = _messages(tmp_path / "compiled-other.mcap"), _messages(solo)
    assert len(one["/fleet"]) == 25
    for topic in ("/fleet", "/scene", "/coverage"):
        assert two[topic] == one[topic], topic


def test_each_recorder_compresses_at_its_own_level_on_any_thread(tmp_path):
    """The zstd level is per recorder (the fast one for small fleets, 5 for large ones), also with two
    recorders writing at once on two threads; a level outside zstd's 1..22 is refused."""
    import threading

    from rsv_engine.log.recorder import zstd_level_for

    assert zstd_level_for(6) == 1 and zstd_level_for(200) == 5
    scenario = get_preset("paper").model_copy(update={"duration_s": 20.0})

    def run(level: int) -> None:
        # one chunk per run (no timed flush within it): its size says which level compressed it
        Simulation(scenario, observers=[McapRecorder(tmp_path / f"{level}.mcap", zstd_level=level,
                                                     flush_interval_s=3600.0)]).run()

    threads = [threading.Thread(target=run, args=(level,)) for level in (1, 19)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    fast, strong = ((tmp_path / f"{level}.mcap").stat().st_size for level in (1, 19))
    run(1)
    alone = (tmp_path / "1.mcap").stat().st_size
    assert strong < 0.9 * fast
    assert abs(alone - fast) < 0.01 * fast  # (publish times differ between runs, so not to the byte)
    for bad in (0, 23, 2.5):
        with pytest.raises(ValueError, match="zstd_level"):
            McapRecorder(tmp_path / "bad.mcap", zstd_level=bad)


@pytest.mark.parametrize("preset", ["paper", "harbour"])
def test_compiled_json_writers_log_the_bytes_of_the_python_templates(tmp_path, monkeypatch, preset):
    """jsonfmt (/fleet) and jsonscene (the scene's vehicles and Voronoi edges, /coverage) write exactly what
    the Python templates write: a run with them and one without give the same messages, byte for byte, over
    mode changes and live edits (a density edit, then the mixture removed: the scene's deletion)."""
    from rsv_engine.log import jsonfmt, jsonscene
    from rsv_engine.mission.edits import ParamEdit
    from rsv_engine.sim import compiled

    compiled.warm_up()  # (the writers load with the control step's kernel)
    assert jsonscene.available()
    base = get_preset(preset).model_copy(update={"duration_s": 30.0 if preset == "paper" else 12.0})
    # the first boat starts near its trigger, so it goes home and charges within the run (mode changes)
    low = base.vehicles[0].model_copy(update={"energy_mv": base.battery.e_min_mv + 120.0})
    base = base.model_copy(update={"vehicles": [low, *base.vehicles[1:]]})

    def run(path: Path) -> dict[str, list[tuple[int, bytes]]]:
        sim = Simulation(base, observers=[McapRecorder(path)])
        sim.run(until_s=4.0)
        sim.submit_edit(ParamEdit.model_validate({"add_gaussians": [{"mean": [30.0, 40.0], "sigma": [8.0, 8.0],
                                                                     "weight": 2.0}]}))
        sim.run(until_s=8.0)
        sim.submit_edit(ParamEdit.model_validate({"density": {"kind": "uniform"}}))
        sim.run()
        return _messages(path)

    fast = run(tmp_path / "compiled.mcap")
    for name in ("_vehicles", "_coverage", "_voronoi"):
        monkeypatch.setattr(jsonscene, name, None)
    monkeypatch.setattr(jsonfmt, "_kernel", None)
    slow = run(tmp_path / "python.mcap")
    assert fast.keys() == slow.keys()
    for topic in fast:
        if topic != "/summary":  # (it holds wall times)
            assert fast[topic] == slow[topic], topic
    scenes = [json.loads(data) for _, data in fast["/scene"]]
    assert any(d["id"] == "density" for s in scenes for d in s["deletions"])
    modes = {m for _, data in fast["/fleet"] for m in json.loads(data)["mode"]}
    assert len(modes) >= 2, modes  # mode changes in the window


@pytest.mark.parametrize("chunk_size", [1, 700, 4096, 1 << 20])
def test_batch_writer_writes_the_bytes_of_mcaps_add_message(chunk_size):
    """_BatchWriter.add_batch (heads packed by numpy, a chunk's messages written in one go) gives the file
    mcap's Writer.add_message gives message by message: the same chunks, indexes and statistics, with
    chunks closed where mcap closes them (after the message that takes one over its size)."""
    import io

    from mcap.writer import CompressionType, Writer

    from rsv_engine.log.recorder import _BatchWriter

    rng = np.random.default_rng(3)
    n = 300
    channels = rng.integers(0, 3, size=n)
    log_times = np.sort(rng.integers(0, 10**10, size=n)).astype(np.int64)
    datas = [bytes(rng.integers(32, 127, size=int(rng.integers(1, 900)), dtype=np.uint8)) for _ in range(n)]
    batches = np.split(np.arange(n), [7, 8, 150, 290])  # uneven batches, one of a single message

    def write(batched: bool) -> bytes:
        out = io.BytesIO()
        w = (_BatchWriter if batched else Writer)(out, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        w.start(profile="", library="test")
        sid = w.register_schema("s", "jsonschema", b"{}")
        ids = [w.register_channel(f"/t{k}", "json", sid) for k in range(3)]
        for publish, batch in enumerate(batches):
            chans = np.array([ids[c] for c in channels[batch]], dtype=np.int64)
            if batched:
                w.add_batch(chans, log_times[batch], [datas[k] for k in batch], publish)
            else:
                for c, k in zip(chans.tolist(), batch.tolist(), strict=True):
                    w.add_message(c, int(log_times[k]), datas[k], publish)
        w.finish()
        return out.getvalue()

    ours, theirs = write(True), write(False)
    assert ours == theirs
    messages = list(make_reader(io.BytesIO(ours)).iter_messages(log_time_order=False))
    assert [m.data for _, _, m in messages] == datas


def test_recorder_counts_the_messages_the_file_holds(tmp_path):
    rec = McapRecorder(tmp_path / "run.mcap", batch_messages=16)  # several batches, each of all kinds
    Simulation(get_preset("paper").model_copy(update={"duration_s": 6.0}), observers=[rec]).run()
    with open(tmp_path / "run.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    in_file = {c.topic: summary.statistics.channel_message_counts.get(c.id, 0) for c in summary.channels.values()}
    assert rec.message_counts == in_file and in_file["/fleet"] == 121 and in_file["/scene"] == 31


def test_the_sample_schedule_is_the_step_loops_for_any_rate_and_step():
    # The vectorised schedule (candidates where floor(s dt rate + 1e-6) goes up, each checked) against the
    # step-by-step rule it stands for, over rates and steps that do and do not divide each other.
    from rsv_engine.log.recorder import _due_steps, _due_steps_loop

    rnd = random.Random(11)
    for _ in range(3000):
        dt = rnd.choice([0.01, 0.02, 0.05, 0.1, 0.001, rnd.uniform(0.001, 0.2)])
        rate = rnd.choice([20.0, 5.0, 1.0, 3.0, 7.0, 1 / 0.3, rnd.uniform(0.1, 50.0)])
        step0 = rnd.randint(0, 5000)
        until = step0 + rnd.randint(0, 600)
        k = math.floor(step0 * dt * rate + 1e-6) + rnd.choice([-1, 0, 1, 1, 2])
        assert _due_steps(step0, dt, k, rate, until) == _due_steps_loop(step0, dt, k, rate, until)
