"""The CLI answers every bad argument with one line on stderr and exit 2 (no traceback)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from rsv_engine.mission.presets import get_preset


def _rsv(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "rsv_engine.cli", *args], capture_output=True, text=True,
                          timeout=240, cwd=cwd)


def _one_line_exit_2(proc: subprocess.CompletedProcess[str], *words: str) -> None:
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert all(w in lines[0] for w in words), lines


@pytest.mark.parametrize("origin", ["500,500", "nan,nan", "10,95", "inf,0", "1,2,3", "a,b"])
def test_export_geojson_origin_out_of_range(tmp_path: Path, origin: str) -> None:
    sc = tmp_path / "s.json"
    sc.write_text(get_preset("paper").model_dump_json())
    _one_line_exit_2(_rsv("export-geojson", str(sc), "--origin", origin, cwd=tmp_path), "--origin")


@pytest.mark.parametrize("arg", [["--maxiter", "-1"], ["--popsize", "0"], ["--seed", "-3"]])
def test_plan_docks_negative_budget(tmp_path: Path, arg: list[str]) -> None:
    proc = _rsv("plan-docks", "--preset", "paper", "--docks", "2", *arg, "--out", str(tmp_path / "o"), cwd=tmp_path)
    _one_line_exit_2(proc, arg[0])


def test_log_recover_of_a_stub(tmp_path: Path) -> None:
    from mcap.writer import Writer

    # A 100-byte stub: the MCAP magic and a header, nothing else (a run killed at its first write).
    stub = tmp_path / "stub.mcap"
    with stub.open("wb") as f:
        Writer(f).start(profile="", library="rsv")
    with stub.open("ab") as f:
        f.write(b"\0" * max(0, 100 - stub.stat().st_size))
    out = tmp_path / "out.mcap"
    proc = _rsv("log", "recover", str(stub), str(out), cwd=tmp_path)
    assert proc.returncode != 0 and not out.exists(), (proc.returncode, proc.stdout, proc.stderr)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "nothing to recover" in lines[0], proc.stderr


def test_rsv_serve_settings_errors_go_to_stderr(tmp_path: Path) -> None:
    import os

    env = {**os.environ, "RSV_MAX_VEHICLES": "-5"}
    proc = subprocess.run([sys.executable, "-m", "server", "serve", "--data-dir", str(tmp_path / "d")],
                          capture_output=True, text=True, timeout=240, env=env, cwd=tmp_path)
    assert proc.returncode == 2 and proc.stdout == "", (proc.stdout, proc.stderr)
    assert "max_vehicles" in proc.stderr
