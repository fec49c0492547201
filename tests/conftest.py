"""Fixtures shared across the suite."""

import subprocess
import sys

import pytest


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
