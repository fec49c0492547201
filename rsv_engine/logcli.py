"""The `rsv log ...` and `rsv replay` subcommands: inspect, recover, export and replay MCAP run logs."""

from __future__ import annotations

import argparse

try:
    from rsv_engine.cli import CliError
except ImportError:  # cli.py not there yet (or being imported): same contract, a one-line message

    class CliError(Exception):  # type: ignore[no-redef]
        """Bad input: the CLI prints the message on one line and exits with code 2."""


__all__ = ["CliError", "register"]


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `log` (info / recover / export) and `replay` to the `rsv` parser."""
    subparsers.add_parser("log", help="inspect, recover or export an MCAP run log (in progress)")
    subparsers.add_parser("replay", help="re-simulate a run log and compare positions (in progress)")
