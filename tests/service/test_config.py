"""Settings: RSV_* environment, command-line flags win, validation."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest
from pydantic import ValidationError

from server.cli import register
from server.core.config import Settings


def test_defaults_match_the_issue(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("RSV_HOST", "RSV_PORT", "RSV_VISER_PORT", "RSV_DATA_DIR", "RSV_API_KEY"):
        monkeypatch.delenv(name, raising=False)
    s = Settings()
    assert (s.host, s.port, s.viser_port, s.data_dir, s.api_key) == ("127.0.0.1", 8000, 0, Path("runs"), None)


def test_environment_is_read(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RSV_PORT", "9001")
    monkeypatch.setenv("RSV_MAX_VEHICLES", "12")
    monkeypatch.setenv("RSV_API_KEY", "s3cret-key")
    monkeypatch.setenv("RSV_ALLOWED_ORIGINS", "https://a.example, https://b.example")
    s = Settings()
    assert s.port == 9001 and s.max_vehicles == 12
    assert s.api_key is not None and s.api_key.get_secret_value() == "s3cret-key"
    assert s.allowed_origins == ["https://a.example", "https://b.example"]


def test_placeholder_key_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RSV_API_KEY", "changethis")
    with pytest.raises(ValidationError):
        Settings()


def test_serve_flags_win_over_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("RSV_PORT", "9001")
    monkeypatch.setenv("RSV_HOST", "10.0.0.1")
    seen: dict[str, Settings] = {}

    class FakeServer:
        def __init__(self, config: object) -> None:
            seen["settings"] = config.app.state.settings  # type: ignore[attr-defined]

        def run(self) -> None:
            pass

    monkeypatch.setattr("uvicorn.Server", FakeServer)
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["serve", "--port", "9123", "--data-dir", str(tmp_path), "--no-viser"])
    assert args.func(args) == 2 and "settings" not in seen  # 10.0.0.1 without RSV_API_KEY: refused
    args = parser.parse_args(["serve", "--port", "9123", "--data-dir", str(tmp_path), "--no-viser", "--insecure"])
    assert args.func(args) == 0
    s = seen["settings"]
    assert s.port == 9123 and s.host == "10.0.0.1" and s.data_dir == tmp_path and not s.viser_enabled


def test_rsv_console_script_has_serve() -> None:
    import shutil
    import subprocess
    import sys

    rsv = shutil.which("rsv") or str(Path(sys.executable).parent / "rsv")
    if not Path(rsv).exists():
        pytest.skip("the rsv console script is not installed")
    out = subprocess.run([rsv, "serve", "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "--viser-port" in out.stdout and "--data-dir" in out.stdout
