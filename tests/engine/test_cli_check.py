"""`rsv check` and the check before `rsv simulate`: exit codes, findings on stdout, warnings on stderr."""

from __future__ import annotations

import json
import subprocess
import sys

SQUARE = [[0.0, 0.0], [100.0, 0.0], [100.0, 100.0], [0.0, 100.0]]


def rsv(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "rsv_engine.cli", *args], capture_output=True, text=True,
                          timeout=600)


def write(tmp_path, name, vehicles, **kw):
    d = {"region": SQUARE, "stations": [{"id": "d1", "position": [5.0, 50.0]}], "vehicles": vehicles,
         "duration_s": 1.0}
    d.update(kw)
    path = tmp_path / name
    path.write_text(json.dumps(d))
    return str(path)


def test_check_exit_codes_and_output(tmp_path):
    ok = write(tmp_path, "ok.json", [{"id": "b1", "position": [50.0, 50.0], "energy_mv": 4000.0, "station": "d1"}])
    proc = rsv("check", ok)
    assert proc.returncode == 0, proc.stderr
    assert "dock d1: 1 boats on 1 berth(s), sustains 11" in proc.stdout and not proc.stderr.strip()

    # 45 m from the dock: 3524 + 0.4 * 44 = 3541.6 mV needed; 3542 mV is 0.4 mV above: doubtful (stderr only).
    near = write(tmp_path, "near.json", [{"id": "b1", "position": [50.0, 50.0], "energy_mv": 3542.0,
                                         "station": "d1"}])
    proc = rsv("check", near)
    assert proc.returncode == 0 and "start_near_reserve" in proc.stderr and "warning" in proc.stderr

    low = write(tmp_path, "low.json", [{"id": "b1", "position": [95.0, 95.0], "energy_mv": 3540.0, "station": "d1"}])
    proc = rsv("check", low)
    assert proc.returncode == 2
    assert "infeasible" in proc.stdout and "start_below_reserve" in proc.stdout
    assert "vehicles.0.energy_mv" in proc.stdout
    assert proc.stderr.strip().splitlines()[-1].startswith("rsv check: error: 1 infeasible finding(s)")
    report = json.loads(rsv("check", low, "--json").stdout)
    assert report["feasible"] is False and report["findings"][0]["subject"] == "b1"

    # Invalid: every field on its own line, then the one-line error, exit 2.
    bad = write(tmp_path, "bad.json", [{"id": "b1", "position": [150.0, 50.0], "energy_mv": 4000.0, "station": "d1"},
                                       {"id": "b2", "position": [1.0, 50.0], "energy_mv": 4000.0, "station": "d9"}])
    proc = rsv("check", bad)
    assert proc.returncode == 2
    lines = proc.stdout.splitlines()
    assert any(ln.startswith("invalid  vehicles.0.position: boat b1 is not in the water") for ln in lines)
    assert any(ln.startswith("invalid  vehicles.1.position: boat b2 is 1 m from land") for ln in lines)
    assert any(ln.startswith("invalid  vehicles.1.station: boat b2 names dock 'd9'") for ln in lines)
    assert "(and 2 more)" in proc.stderr


def test_simulate_refuses_an_infeasible_plan_unless_allowed(tmp_path):
    low = write(tmp_path, "low.json", [{"id": "b1", "position": [95.0, 95.0], "energy_mv": 3540.0, "station": "d1"}])
    proc = rsv("simulate", low, "--out", str(tmp_path / "o1"), "--no-log")
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert "infeasible plan: boat b1 starts with 3540 mV" in lines[0] and "--allow-infeasible" in lines[0]
    assert not (tmp_path / "o1" / "summary.json").exists()
    proc = rsv("simulate", low, "--out", str(tmp_path / "o2"), "--no-log", "--allow-infeasible")
    assert proc.returncode == 0, proc.stderr
    assert "infeasible, run anyway" in proc.stderr and (tmp_path / "o2" / "summary.json").is_file()
