"""What every `rsv` subcommand shares: its error types and reading a scenario from a file or a preset."""

from __future__ import annotations

import json
from pathlib import Path

from pydantic import ValidationError

__all__ = ["CliError", "RunFailed", "format_validation_error", "load_scenario", "validation_lines"]


class CliError(Exception):
    """Bad input: the CLI prints the message on one line and exits with code 2."""


class RunFailed(Exception):
    """The run itself failed (numerically): one line and exit code 1; summary.json and the log are written."""


def format_validation_error(exc: ValidationError) -> str:
    """One line naming the first invalid field and the reason (and how many more there are)."""
    from rsv_engine.mission.scenario import field_errors

    errs = field_errors(exc)
    first = errs[0]
    loc = ".".join(str(p) for p in first["loc"])
    msg = first["msg"].removeprefix("Value error, ")
    more = f" (and {len(errs) - 1} more)" if len(errs) > 1 else ""
    return f"{loc}: {msg}{more}" if loc else f"{msg}{more}"


def validation_lines(exc: ValidationError) -> list[str]:
    """Every invalid field of `exc`, one line each: `loc: reason`."""
    from rsv_engine.mission.scenario import field_errors

    out = []
    for e in field_errors(exc):
        loc = ".".join(str(p) for p in e["loc"])
        msg = e["msg"].removeprefix("Value error, ")
        out.append(f"{loc}: {msg}" if loc else msg)
    return out


def load_scenario(path: str | None, preset: str | None, *, all_errors: bool = False):  # -> Scenario
    """A scenario from a JSON file or a preset name, with one-line errors for the CLI (`all_errors`: each
    invalid field printed on its own line to stdout first)."""
    from rsv_engine.mission.presets import get_preset
    from rsv_engine.mission.scenario import Scenario

    if preset is not None:
        try:
            return get_preset(preset)
        except KeyError as exc:
            raise CliError(str(exc.args[0])) from None
    assert path is not None
    p = Path(path)
    if not p.is_file():
        raise CliError(f"{path}: no such scenario file")
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise CliError(f"{path}: not a UTF-8 text file") from None
    except json.JSONDecodeError as exc:
        raise CliError(f"{path}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    except RecursionError:
        raise CliError(f"{path}: JSON nested too deeply to be a scenario") from None
    except OSError as exc:
        raise CliError(f"{path}: cannot read the file ({exc.strerror})") from None
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        if all_errors:
            for line in validation_lines(exc):
                print(f"invalid  {line}")
        raise CliError(f"{path}: invalid scenario: {format_validation_error(exc)}") from None
    except RecursionError:
        raise CliError(f"{path}: invalid scenario: nested too deeply") from None


def out_dir(path: str) -> Path:
    """`--out`'s directory, created if needed (a CliError naming the option if it cannot be)."""
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CliError(f"--out {path}: cannot create the directory ({exc.strerror})") from None
    return out
