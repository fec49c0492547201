"""Fixtures shared across the suite, and its tiers."""

import subprocess
import sys
from pathlib import Path

import pytest

_FOLDER_MARKS = {"web": pytest.mark.web, "reliability": pytest.mark.reliability}


def pytest_collection_modifyitems(config, items):
    """A test's folder gives its tier (tests/web: `web`, tests/reliability: `reliability`)."""
    root = Path(__file__).resolve().parent
    for item in items:
        try:
            folder = Path(item.fspath).resolve().relative_to(root).parts[0]
        except ValueError:
            continue
        mark = _FOLDER_MARKS.get(folder)
        if mark is not None:
            item.add_marker(mark)


@pytest.fixture(scope="session")
def paper_reproduction(tmp_path_factory):
    """One whole 700 s paper run through `rsv reproduce` (summary, figures, MCAP log), shared by every test
    that needs a complete run: it is the longest thing the suite does."""
    out = tmp_path_factory.mktemp("paper_reproduction")
    proc = subprocess.run(
        [sys.executable, "-m", "rsv_engine.cli", "reproduce", "--out", str(out)],
        capture_output=True, text=True, timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, proc.stdout
