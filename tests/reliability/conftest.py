"""The fault suite: real `rsv serve` subprocesses killed, corrupted and restarted."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from rsv_testing import ServerProcess


@pytest.fixture
def server_factory(tmp_path: Path) -> Iterator[Callable[..., ServerProcess]]:
    """Start real servers (stopped at the end of the test)."""
    started: list[ServerProcess] = []

    def start(data_dir: Path | None = None, **kw: Any) -> ServerProcess:
        kw.setdefault("clean_env", True)
        srv = ServerProcess(data_dir or tmp_path / "data", **kw).start(timeout=90)  # a loaded CI machine
        started.append(srv)
        return srv

    yield start
    for srv in started:
        srv.stop()
