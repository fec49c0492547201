"""The `rsv` CLI as a user runs it: real subprocesses, real files, one-line errors with exit code 2."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

RSV = [sys.executable, "-m", "rsv_engine.cli"]


def rsv(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    return subprocess.run([*RSV, *args], capture_output=True, text=True, timeout=600, cwd=cwd, env=env)


@pytest.fixture(scope="module")
def reproduced(paper_reproduction):
    return paper_reproduction


def test_reproduce_matches_the_papers_timeline(reproduced):
    out, stdout = reproduced
    s = json.loads((out / "summary.json").read_text())
    assert s["scenario"] == "paper" and s["sim_time_s"] == pytest.approx(700.0)
    assert s["coverage_achieved_s"][0] < 130.0
    mode_events = s["events"]
    returns = [e for e in mode_events if e["to"] == "RETURN"]
    assert returns[0]["vehicle"] == "rsv1" and 200.0 <= returns[0]["t_s"] <= 240.0
    assert all(e["vehicle"] == "rsv1" for e in returns if e["t_s"] < 630.0)
    rsv1 = [e["to"] for e in mode_events if e["vehicle"] == "rsv1"]
    assert rsv1[:3] == ["RETURN", "CHARGE", "LEAVE"]
    second = [t for t in s["coverage_achieved_s"] if t > returns[0]["t_s"]]
    assert second and 600.0 <= second[0] <= 670.0
    inv = s["invariants"]
    assert inv["min_energy_mv"] >= 3000.0 and inv["max_energy_mv"] <= 4200.0 + 1e-9
    assert inv["min_h_mv"] >= -1.0
    assert inv["max_outside_m"] <= 0.5
    assert "FAIL" not in stdout and "second optimal coverage" in stdout


def test_reproduce_writes_both_figures(reproduced):
    out, _ = reproduced
    for name in ("fig1a_coverage.png", "fig1b_energy.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 30_000


def test_simulate_writes_summary(tmp_path):
    proc = rsv("simulate", "--preset", "paper", "--duration", "5", "--out", str(tmp_path), "--no-log")
    assert proc.returncode == 0, proc.stderr
    assert json.loads((tmp_path / "summary.json").read_text())["sim_time_s"] == pytest.approx(5.0)


def test_preset_json_is_a_valid_scenario_file(tmp_path):
    proc = rsv("preset", "paper")
    assert proc.returncode == 0
    path = tmp_path / "paper.json"
    path.write_text(proc.stdout)
    proc = rsv("simulate", str(path), "--duration", "2", "--out", str(tmp_path / "o"), "--no-log")
    assert proc.returncode == 0, proc.stderr
    assert "paper" in rsv("presets").stdout


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        (None, "no such scenario file"),
        ("{not json", "invalid JSON at line 1"),
        ('{"region": [[0, 0], [1, 0], [1, 1]], "stations": [], "vehicles": []}', "stations"),
        ("BAD_ENERGY", "vehicles.0.energy_mv"),
    ],
)
def test_bad_scenario_file_gets_one_line_error_and_exit_2(tmp_path, content, needle):
    path = tmp_path / "s.json"
    if content == "BAD_ENERGY":
        proc = rsv("preset", "paper")
        data = json.loads(proc.stdout)
        data["vehicles"][0]["energy_mv"] = 99999
        content = json.dumps(data)
    if content is not None:
        path.write_text(content)
    proc = rsv("simulate", str(path), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in proc.stderr


def test_unknown_preset_and_bad_option_are_one_line_errors(tmp_path):
    proc = rsv("simulate", "--preset", "nope", "--out", str(tmp_path))
    assert proc.returncode == 2 and "unknown preset 'nope'" in proc.stderr
    proc = rsv("simulate", "--preset", "paper", "--duration", "-3", "--out", str(tmp_path))
    assert proc.returncode == 2 and "duration_s" in proc.stderr and "Traceback" not in proc.stderr


def test_seed_is_refused_where_nothing_is_random_and_used_where_it_is(tmp_path):
    proc = rsv("simulate", "--preset", "paper", "--duration", "1", "--seed", "3", "--out", str(tmp_path), "--no-log")
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and "--seed" in lines[0] and "random_phase" in lines[0]
    data = json.loads(rsv("preset", "paper").stdout)
    data["disturbance"]["random_phase"] = True
    data["duration_s"] = 1.0
    (tmp_path / "r.json").write_text(json.dumps(data))
    finals = []
    for seed in ("3", "3", "4"):
        out = tmp_path / f"o{len(finals)}"
        proc = rsv("simulate", str(tmp_path / "r.json"), "--seed", seed, "--out", str(out), "--no-log")
        assert proc.returncode == 0, proc.stderr
        finals.append(json.loads((out / "summary.json").read_text())["final"]["positions"])
    assert finals[0] == finals[1] and finals[0] != finals[2]


def test_run_that_blows_up_exits_1_with_one_line_a_failed_summary_and_a_finished_log(tmp_path):
    from rsv_engine.log.logfile import load_log

    data = json.loads(rsv("preset", "paper").stdout)
    data.update(duration_s=5.0, dt_s=0.05)
    data["gains"]["control"].update(k1=1000.0, k2=1000.0)  # valid, but stiff at the coarsest step
    (tmp_path / "b.json").write_text(json.dumps(data))
    proc = rsv("simulate", str(tmp_path / "b.json"), "--out", str(tmp_path / "o"))
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 1 and len(lines) == 1, proc.stderr
    assert "run failed" in lines[0] and "non-finite state" in lines[0] and "Traceback" not in proc.stderr
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["status"] == "failed" and "non-finite" in summary["reason"]
    log = load_log(tmp_path / "o" / "run.mcap", require_finished=True)
    assert log.finished and log.summary["status"] == "failed"
    # The log stops at the last finite state: a replay reproduces it exactly, up to there.
    proc = rsv("replay", str(tmp_path / "o" / "run.mcap"), "--out", str(tmp_path / "r"))
    assert proc.returncode == 0 and not proc.stderr.strip(), proc.stderr
    assert json.loads((tmp_path / "r" / "replay.json").read_text())["max_position_deviation_m"] == 0.0


@pytest.mark.parametrize("command", ["simulate", "reproduce"])
def test_duration_that_is_not_whole_steps_is_one_line_exit_2(tmp_path, command):
    args = ["--preset", "paper"] if command == "simulate" else []
    proc = rsv(command, *args, "--duration", "0.344", "--out", str(tmp_path), "--no-log")
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and "duration_s" in lines[0] and "0.34 or 0.35" in lines[0]
