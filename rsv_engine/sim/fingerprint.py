"""One fingerprint of the code that decides a run's result.

A run's trajectory is decided by the packages below the log: the shared numerics, the mission (scenario,
presets, edits), the plant, the control laws, the world, the coverage partition and the closed loop. The log
writers, sweeps and the command line only record, repeat or present a run, so editing them leaves the
fingerprint alone: `rsv replay` and a sweep's resume keys then still see the same engine.
"""

from __future__ import annotations

import hashlib
from functools import cache
from importlib import resources
from importlib.metadata import PackageNotFoundError, version
from importlib.resources.abc import Traversable

__all__ = ["RESULT_PACKAGES", "engine_fingerprint", "engine_version", "package_version"]

# The subpackages (and top-level modules) of rsv_engine whose source decides a result.
RESULT_PACKAGES = ("_math.py", "mission", "plant", "control", "world", "coverage", "sim")


def _sources(entry: Traversable, prefix: str) -> list[tuple[str, Traversable]]:
    if entry.is_file():
        return [(prefix, entry)] if entry.name.endswith(".py") else []
    out: list[tuple[str, Traversable]] = []
    for child in entry.iterdir():
        if child.name != "__pycache__":
            out += _sources(child, f"{prefix}/{child.name}")
    return out


@cache
def engine_fingerprint() -> str:
    """16 hex digits of SHA-256 over the RESULT_PACKAGES' .py files (relative path and bytes, sorted)."""
    root = resources.files("rsv_engine")
    files: list[tuple[str, Traversable]] = []
    for name in RESULT_PACKAGES:
        files += _sources(root / name, name)
    digest = hashlib.sha256()
    for rel, entry in sorted(files, key=lambda f: f[0]):
        digest.update(rel.encode() + b"\0" + entry.read_bytes() + b"\0")
    return digest.hexdigest()[:16]


@cache
def package_version() -> str:
    """The installed distribution's version."""
    try:
        return version("rsv-coverage")
    except PackageNotFoundError:  # pragma: no cover - running from a source tree without install
        return "0+unknown"


@cache
def engine_version() -> str:
    """The package version and the fingerprint: a sweep run's identity across code changes."""
    return f"{package_version()}+{engine_fingerprint()[:12]}"
