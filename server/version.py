"""The service version (the installed distribution's, else the source tree's)."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

__all__ = ["__version__"]

try:
    __version__ = version("rsv-coverage")
except PackageNotFoundError:  # running from a source checkout
    __version__ = "0.1.0"
