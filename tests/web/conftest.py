"""Fixtures of the browser tests: a real `rsv serve` subprocess, headless Debian chromium, an output folder."""

from __future__ import annotations

import shutil
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from rsv_web_testing import CHROMIUM_ARGS, OUTPUT, Server, manager_settings, start_manager


@pytest.fixture(scope="session")
def output_dir() -> Path:
    """Where screenshots and downloads go (test-output/web/ at the repo root)."""
    OUTPUT.mkdir(parents=True, exist_ok=True)
    return OUTPUT


@pytest.fixture(scope="session")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """One real server for the browser tests."""
    srv = Server(tmp_path_factory.mktemp("web") / "data").start()
    yield srv
    srv.stop()


@pytest.fixture(scope="session")
def browser() -> Iterator[Any]:
    """Debian's chromium, headless, driven by Playwright."""
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("chromium is not installed (apt-get install chromium; .ci/run does it)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=exe, headless=True, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture
def context(browser: Any, output_dir: Path) -> Iterator[Any]:
    """A fresh browser context (downloads accepted)."""
    ctx = browser.new_context(viewport={"width": 1440, "height": 1000}, accept_downloads=True)
    yield ctx
    ctx.close()


@pytest.fixture
def make_manager(tmp_path: Path) -> Iterator[Callable[..., Any]]:
    """`make_manager(**settings)`: a real RunManager on a tmp data dir (real SQLite registry, real MCAP logs).

    Built as the service's lifespan builds it (1 ms GIL switch interval included); shut down after the test.
    """
    from server.main import GIL_SWITCH_INTERVAL_S

    managers: list[Any] = []
    switch = sys.getswitchinterval()
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)

    def make(**overrides: Any) -> Any:
        manager = start_manager(manager_settings(tmp_path / f"data{len(managers)}", **overrides))
        managers.append(manager)
        return manager

    try:
        yield make
    finally:
        for manager in managers:
            manager.shutdown(timeout_s=10.0)
        sys.setswitchinterval(switch)
