"""`python -m server [serve] ...`: the same as `rsv serve ...` without installing the console script."""

from __future__ import annotations

import argparse
import sys

from server.cli import register


def main(argv: list[str] | None = None) -> int:
    """Parse `serve` arguments and run the service."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] != "serve":
        argv.insert(0, "serve")
    parser = argparse.ArgumentParser(prog="python -m server")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    raise SystemExit(main())
