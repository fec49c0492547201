"""Reading run logs: per-vehicle arrays, `rsv log info / export / recover`, one-line errors for bad files."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import NonSeekingReader, make_reader

from rsv_engine.log.logfile import IndexedLog, LogError, TruncatedLogError, load_log, log_info, recover
from rsv_engine.log.recorder import FLEET_DECIMALS, FLEET_SCALARS
from rsv_engine.mission.presets import get_preset

BIN = Path(sys.executable).parent
RSV = (
    [str(BIN / "rsv")] if (BIN / "rsv").exists() else [sys.executable, "-m", "rsv_engine.cli"]
)
DURATION_S = 60.0


def rsv(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*RSV, *args], capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A 60 s paper run through `rsv simulate`; returns (log path, summary.json beside it)."""
    out = tmp_path_factory.mktemp("run")
    proc = rsv("simulate", "--preset", "paper", "--duration", str(DURATION_S), "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-2000:]
    return out / "run.mcap", json.loads((out / "summary.json").read_text())


def prefix_messages(path: Path) -> list:
    messages = []
    try:
        for _s, _c, m in NonSeekingReader(open(path, "rb")).iter_messages(log_time_order=False):
            messages.append(m)
    except Exception:
        pass
    return messages


def test_load_log_gives_arrays_per_vehicle(run):
    path, summary = run
    log = load_log(path)
    assert log.finished and log.stop_reason is None
    assert log.ids == [v.id for v in get_preset("paper").vehicles]
    k = round(DURATION_S * 20) + 1
    assert log.t.shape == (k,) and log.t[0] == 0.0 and log.t[-1] == pytest.approx(DURATION_S)
    final = summary["final"]
    assert final["ids"] == log.ids
    for i, vid in enumerate(log.ids):
        track = log.vehicles[vid]
        for name in FLEET_SCALARS:
            assert track[name].shape == (k,) and track[name].dtype == np.float64
        assert track.target.shape == (k, 2) and track.mode.shape == (k,)
        assert set(track.mode) <= {"COVER", "RETURN", "CHARGE", "LEAVE"}
        # The final sample is the simulation's final state at the logged precision (FLEET_DECIMALS).
        assert [track.x[-1], track.y[-1]] == np.round(final["positions"][i], FLEET_DECIMALS["x"]).tolist()
        assert track.E[-1] == np.round(final["energies_mv"][i], FLEET_DECIMALS["E"])
        assert track.x[0] == get_preset("paper").vehicles[i].position[0]
        assert np.all(np.diff(track.E) <= 1e-9)  # nobody charges in the first minute
    assert log.positions().shape == (k, 6, 2)
    assert log.scenario == get_preset("paper").model_copy(update={"duration_s": DURATION_S}).model_dump(mode="json")
    assert log.summary is not None and log.summary["final"] == final
    assert len(log.coverage) == log.counts["/coverage"] and log.coverage[-1]["H"] > 0
    assert log.counts["/fleet"] == k and log.n_messages == sum(log.counts.values())


def test_log_info_reports_scenario_duration_topics_events(run):
    path, summary = run
    info = log_info(path)
    assert info["finished"] and info["scenario"] == "paper" and info["n_vehicles"] == 6
    assert info["duration_s"] == pytest.approx(DURATION_S)
    assert info["topics"]["/fleet"] == {"schema": "rsv.FleetState", "messages": round(DURATION_S * 20) + 1}
    assert info["topics"]["/scene"]["schema"] == "foxglove.SceneUpdate"
    n_events = sum(len(summary[k]) for k in ("events", "alerts", "coverage_achieved_s", "coverage_lost_s"))
    assert len(info["events"]) == n_events
    proc = rsv("log", "info", str(path))
    assert proc.returncode == 0, proc.stderr
    text = proc.stdout
    for needle in ("paper", "finished:  yes", "/fleet", "/scene", "foxglove.Log", "60.0 s simulated"):
        assert needle in text, text
    as_json = json.loads(rsv("log", "info", str(path), "--json").stdout)
    assert as_json["n_messages"] == info["n_messages"]


def test_export_csv_writes_one_file_per_vehicle(run, tmp_path):
    path, _ = run
    proc = rsv("log", "export", str(path), "--csv", str(tmp_path / "csv"))
    assert proc.returncode == 0, proc.stderr
    log = load_log(path)
    for vid, track in log.vehicles.items():
        with open(tmp_path / "csv" / f"{vid}.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        assert len(rows) == len(track)
        assert list(rows[0]) == ["t_s", "mode", *FLEET_SCALARS, "target_x", "target_y"]
        assert [float(r["x"]) for r in rows] == track.x.tolist()  # exact round trip
        assert [r["mode"] for r in rows] == track.mode.tolist()
    for name in ("coverage.csv", "events.csv", "params.csv"):
        assert (tmp_path / "csv" / name).is_file()


@pytest.mark.parametrize("fraction", [0.13, 0.5, 0.77, 0.999])
def test_recover_keeps_everything_readable_before_a_cut(run, tmp_path, fraction):
    path, _ = run
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * fraction)])
    readable = prefix_messages(cut)
    log = load_log(cut)
    assert not log.finished and log.n_messages == len(readable)
    with pytest.raises(LogError, match="truncated"):
        load_log(cut, require_finished=True)
    fixed = tmp_path / "fixed.mcap"
    assert recover(cut, fixed) == len(readable)
    with open(fixed, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        got = [m for _s, _c, m in reader.iter_messages(log_time_order=False)]
        metadata = {m.name for m in reader.iter_metadata()}
    assert [(m.log_time, m.publish_time, m.data) for m in got] == [
        (m.log_time, m.publish_time, m.data) for m in readable
    ]
    assert {c.topic for c in summary.channels.values()} == set(log.schemas)
    assert {s.name for s in summary.schemas.values()} == set(log.schemas.values())
    assert {"scenario", "rsv"} <= metadata
    assert load_log(fixed).finished


def test_recover_of_a_finished_log_keeps_every_message(run, tmp_path):
    path, _ = run
    fixed = tmp_path / "copy.mcap"
    proc = rsv("log", "recover", str(path), str(fixed))
    assert proc.returncode == 0, proc.stderr
    n = log_info(path)["n_messages"]
    assert f"kept {n} messages" in proc.stdout and "already finished" in proc.stdout
    assert log_info(fixed)["topics"] == log_info(path)["topics"]


def bad_files(tmp_path: Path, good: Path) -> dict[str, Path]:
    data = good.read_bytes()
    files = {
        "missing": tmp_path / "missing.mcap",
        "empty": tmp_path / "empty.mcap",
        "not-mcap": tmp_path / "notes.mcap",
        "cut-in-magic": tmp_path / "magic.mcap",
        "cut-in-header": tmp_path / "header.mcap",
        "directory": tmp_path,
    }
    files["empty"].write_bytes(b"")
    files["not-mcap"].write_text('{"this": "is json, not MCAP"}\n' * 20)
    files["cut-in-magic"].write_bytes(data[:5])
    files["cut-in-header"].write_bytes(data[:14])
    return files


@pytest.mark.parametrize("kind", ["missing", "empty", "not-mcap", "cut-in-magic", "cut-in-header", "directory"])
def test_bad_files_get_one_line_errors_and_exit_code_2(run, tmp_path, kind):
    path, _ = run
    bad = bad_files(tmp_path, path)[kind]
    commands = [
        ["log", "info", str(bad)],
        ["log", "export", str(bad), "--csv", str(tmp_path / "c")],
        ["log", "recover", str(bad), str(tmp_path / "r.mcap")],
        ["replay", str(bad), "--out", str(tmp_path)],
    ]
    for args in commands:
        proc = rsv(*args)
        assert proc.returncode == 2, (args, proc.stdout, proc.stderr)
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
        assert str(bad) in lines[0]
    with pytest.raises(LogError):
        load_log(bad)


def test_indexed_reads_equal_the_full_pass(run, tmp_path):
    """Through the chunk index: a topic's messages in time order, bounded (inclusive) and reversed, equal the
    file-order pass; a cut log (no summary) is a TruncatedLogError, and a bad file the same LogError as load_log."""
    path, _ = run
    log = load_log(path)
    with IndexedLog(path) as ix:
        assert ix.t_end_s == log.t_end_s and ix.counts() == log.counts
        assert ix.metadata()["rsv"] == log.metadata["rsv"]
        fleet = [(t, m) for t, m in ix.decoded("/fleet")]
        assert [m["t_s"] for _, m in fleet] == log.t.tolist()
        assert [m for _, m in ix.decoded("/params")] == log.edits
        t0, t1 = float(log.t[100]), float(log.t[200])
        window = [t for _, t, _ in ix.messages(["/fleet"], start_s=t0, end_s=t1)]
        assert window == [t for t, _ in fleet[100:201]]
        back = list(ix.messages(["/fleet", "/coverage"], end_s=t1, reverse=True))
        times = [t for _, t, _ in back]
        assert times[0] <= round(t1 * 1e9) and times == sorted(times, reverse=True)
        assert {topic for topic, _, _ in back} == {"/fleet", "/coverage"}
        again = IndexedLog(path, summary=ix.summary)  # an earlier read's summary: nothing re-read
        with again:
            assert [t for _, t, _ in again.messages(["/fleet"], end_s=0.0)] == [0]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(TruncatedLogError, match=f"{cut}: truncated"):
        IndexedLog(cut)
    for kind, bad in bad_files(tmp_path, path).items():
        with pytest.raises(LogError) as got:
            IndexedLog(bad)
        if kind == "cut-in-header":  # a valid magic, then nothing readable: no summary either
            assert isinstance(got.value, TruncatedLogError)
            continue
        with pytest.raises(LogError) as full:
            load_log(bad)
        assert str(got.value) == str(full.value), kind


def test_truncated_log_is_refused_with_a_hint_unless_partial(run, tmp_path):
    path, _ = run
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    for args in (["log", "info", str(cut)], ["log", "export", str(cut), "--csv", str(tmp_path / "c")],
                 ["replay", str(cut), "--out", str(tmp_path / "r")]):  # fmt: skip
        proc = rsv(*args)
        assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
        assert "truncated" in proc.stderr and "rsv log recover" in proc.stderr
    proc = rsv("log", "info", str(cut), "--partial")
    assert proc.returncode == 0 and "finished:  no" in proc.stdout, proc.stderr


def test_logs_with_per_vehicle_fleet_records_read_the_same(run, tmp_path):
    """Logs written before the columnar /fleet (one record per vehicle) give the same arrays."""
    from rsv_testing import rewrite_fleet_as_records

    path, _ = run
    old = tmp_path / "records.mcap"
    rewrite_fleet_as_records(path, old)
    new_log, old_log = load_log(path), load_log(old)
    assert np.array_equal(new_log.t, old_log.t) and new_log.ids == old_log.ids
    for vid in new_log.ids:
        a, b = new_log.vehicles[vid], old_log.vehicles[vid]
        for name in FLEET_SCALARS:
            assert np.array_equal(a[name], b[name], equal_nan=True), name
        assert np.array_equal(a.target, b.target) and list(a.mode) == list(b.mode)


def test_log_times_of_a_batch_are_t_ns_of_each():
    from rsv_engine.log.logfile import t_ns, t_ns_array

    rng = np.random.default_rng(8)
    # steps of the paper's dt, random times, halves of a ns (ties round to even), negatives (clamped to 0)
    times = np.concatenate([np.arange(0, 30001) * 0.01, rng.uniform(0, 1e5, 5000), [0.5e-9, 1.5e-9, 2.5e-9],
                            [-1.0, -1e-12, 0.0]])
    got = t_ns_array(times)
    assert got.dtype == np.int64
    assert got.tolist() == [t_ns(t) for t in times.tolist()]


@pytest.mark.parametrize("fraction", [0.0001, 0.13, 0.5, 0.77, 0.999, 1.0])
def test_a_cut_logs_readable_prefix_and_the_tail_are_a_finished_mcap(run, tmp_path, fraction):
    """What the server streams for an active run's log: the whole records before the cut, then DataEnd + Footer."""
    from rsv_engine.log.logfile import FINISHING_TAIL, readable_prefix

    path, _ = run
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * fraction)] if fraction > 0.001 else data[:20])
    with open(cut, "rb") as f:
        n = readable_prefix(f)
    if fraction < 0.001:  # cut inside the header record: nothing to serve
        assert n is None
        return
    assert n is not None and n <= len(data)
    served = tmp_path / "served.mcap"
    served.write_bytes(data[:n] + FINISHING_TAIL)
    readable = prefix_messages(cut)
    with open(served, "rb") as f:
        got = [m for _s, _c, m in make_reader(f).iter_messages(log_time_order=False)]
    # Every message before the cut (a finished file: all of them, its own summary replaced by the tail).
    assert [(m.log_time, m.data) for m in got] == [(m.log_time, m.data) for m in readable]
    log = load_log(served, require_finished=True)
    assert log.finished and log.n_messages == len(readable)
