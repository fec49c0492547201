"""Fixtures: settings in a tmp data dir, an in-process TestClient, and real `rsv serve` subprocesses."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from rsv_server_testing import ServerProcess, make_settings

from server.core.config import Settings
from server.main import create_app


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    """Default test settings (tmp data dir, no viewer, thread batch executor)."""
    return make_settings(tmp_path / "data")


@pytest.fixture
def client(settings: Settings) -> Iterator[TestClient]:
    """A TestClient with the lifespan running."""
    with TestClient(create_app(settings)) as c:
        yield c


@pytest.fixture
def server_factory(tmp_path: Path) -> Iterator[Callable[..., ServerProcess]]:
    """Start real servers (stopped at the end of the test)."""
    started: list[ServerProcess] = []

    def start(data_dir: Path | None = None, **kw: Any) -> ServerProcess:
        srv = ServerProcess(data_dir or tmp_path / "data", **kw).start()
        started.append(srv)
        return srv

    yield start
    for srv in started:
        srv.stop()


@pytest.fixture(scope="module")
def live_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    """One real server shared by a module's tests (process-pool batch executor, viser viewer on a free port)."""
    srv = ServerProcess(tmp_path_factory.mktemp("srv") / "data", viser=True).start()
    yield srv
    srv.stop()
