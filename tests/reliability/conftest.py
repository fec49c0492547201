"""The fault suite: real `rsv serve` subprocesses killed, corrupted and restarted."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))  # rsv_fault_testing, whatever the import mode
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # rsv_testing

from rsv_testing import ServerProcess  # noqa: E402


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
