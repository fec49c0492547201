"""Every numeric field of the scenario and of ParamEdit has a physical range: NaN, +-inf, +-1e308 and the
string "1e999" are refused naming the field (engine level; the HTTP fuzz lives with the server tests)."""

import copy
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from pydantic import BaseModel, ValidationError

from rsv_engine.cli.main import CliError, load_scenario
from rsv_engine.mission.edits import ParamEdit
from rsv_engine.mission.presets import get_preset
from rsv_engine.mission.scenario import Scenario, field_errors

BAD = [math.nan, math.inf, -math.inf, 1e308, -1e308, "1e999"]
BAD_IDS = ["nan", "inf", "-inf", "1e308", "-1e308", "str-1e999"]


def full_scenario(*, holes: bool = True) -> Scenario:
    """The paper scenario with every optional numeric field set (actuator limits, a Gaussian mixture, a
    region with a hole and a geographic origin; or the plain-list region)."""
    data = get_preset("paper").model_dump(mode="json")
    data["vessel"].update(tau_u_max_n=2.0, tau_r_max_nm=1.5)
    if holes:
        data["region"] = {"exterior": data["region"],
                          "holes": [[[70.0, 70.0], [80.0, 70.0], [80.0, 80.0], [70.0, 80.0]]]}
        data["geo"] = {"lon_deg": 10.0, "lat_deg": 54.0, "projection": "aeqd"}
    data["density"] = {"kind": "gaussian_mixture", "floor": 1.0,
                       "components": [{"mean": [30.0, 30.0], "sigma": [10.0, 12.0], "weight": 3.0}]}
    return Scenario.model_validate(data)


def full_edit() -> ParamEdit:
    sc = full_scenario()
    gains = {group: dict(values) for group, values in sc.gains.model_dump().items()}
    return ParamEdit.model_validate({
        "density": sc.density.model_dump(mode="json"),
        "remove_gaussians": [0],
        "add_gaussians": [{"mean": [40.0, 40.0], "sigma": [5.0, 5.0], "weight": 2.0}],
        "stations": [{"id": sc.stations[0].id, "position": [10.0, 10.0], "radius_m": 2.0}],
        "gains": gains,
        "speed": 2.0,
    })


def numeric_leaves(obj: Any, path: tuple = (), owner: str = "", field: str = ""):
    """(path, owner model name, field name) of every number inside a model instance."""
    if isinstance(obj, BaseModel):
        for name in type(obj).model_fields:
            yield from numeric_leaves(getattr(obj, name), (*path, name), type(obj).__name__, name)
    elif isinstance(obj, dict):
        for k, v in obj.items():
            yield from numeric_leaves(v, (*path, k), owner, field)
    elif isinstance(obj, list | tuple):
        for k, v in enumerate(obj):
            yield from numeric_leaves(v, (*path, k), owner, field)
    elif isinstance(obj, int | float) and not isinstance(obj, bool):
        yield path, owner, field


def schema_numeric_fields(model: type[BaseModel]) -> set[tuple[str, str]]:
    """(definition title, property) of every property of the JSON schema that holds a number."""
    schema = model.model_json_schema()
    defs = {**schema.get("$defs", {}), schema["title"]: schema}

    def holds_number(s: Any) -> bool:
        if isinstance(s, dict):
            if s.get("type") in ("number", "integer"):
                return True
            return any(holds_number(v) for k, v in s.items() if k != "$ref")
        if isinstance(s, list):
            return any(holds_number(v) for v in s)
        return False

    return {(title, prop) for title, d in defs.items() for prop, sub in d.get("properties", {}).items()
            if holds_number(sub)}


def set_path(data: Any, path: tuple, value: Any) -> Any:
    data = copy.deepcopy(data)
    node = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return data


SCENARIOS = [full_scenario(holes=True), full_scenario(holes=False)]
SCENARIO_LEAVES = [(k, p) for k, sc in enumerate(SCENARIOS)
                   for p in sorted({p for p, _, _ in numeric_leaves(sc)}, key=str)]
EDIT_LEAVES = sorted({p for p, _, _ in numeric_leaves(full_edit())}, key=str)


@pytest.mark.parametrize("model", [Scenario, ParamEdit])
def test_the_fuzz_reaches_every_numeric_field_of_the_schema(model):
    instances = SCENARIOS if model is Scenario else [full_edit()]
    reached = {(owner, field) for inst in instances for _, owner, field in numeric_leaves(inst)}
    missing = schema_numeric_fields(model) - reached
    # A GainsPatch group is a dict of gains: its entries are reached through the group's field.
    assert not missing, f"numeric fields the fuzz does not reach: {sorted(missing)}"


def loc_of(exc: ValidationError) -> set[str]:
    """Where the first reported error is (what the CLI prints; union-member labels dropped)."""
    return {".".join(str(p) for p in field_errors(exc)[0]["loc"])}


@pytest.mark.parametrize("bad", BAD, ids=BAD_IDS)
def test_every_numeric_scenario_field_refuses_non_finite_and_huge_values_naming_it(bad):
    bases = [sc.model_dump(mode="json") for sc in SCENARIOS]
    failures = []
    for k, path in SCENARIO_LEAVES:
        try:
            Scenario.model_validate(set_path(bases[k], path, bad))
            failures.append((path, "accepted"))
        except ValidationError as exc:
            want = ".".join(str(p) for p in path)
            if want not in loc_of(exc):
                failures.append((path, sorted(loc_of(exc))))
    assert not failures, failures[:10]
    assert len(SCENARIO_LEAVES) > 150


@pytest.mark.parametrize("bad", BAD, ids=BAD_IDS)
def test_every_numeric_param_edit_field_refuses_non_finite_and_huge_values_naming_it(bad):
    base = full_edit().model_dump(mode="json")
    failures = []
    for path in EDIT_LEAVES:
        try:
            ParamEdit.model_validate(set_path(base, path, bad))
            failures.append((path, "accepted"))
        except ValidationError as exc:
            want = ".".join(str(p) for p in path)
            if want not in loc_of(exc):
                failures.append((path, sorted(loc_of(exc))))
    assert not failures, failures[:10]
    assert len(EDIT_LEAVES) > 40


def test_scenario_file_with_a_bad_number_is_one_line_naming_the_field(tmp_path):
    """Through the CLI's loader, for every field and the JSON spellings NaN / Infinity / 1e999 / 1e308."""
    bases = [sc.model_dump(mode="json") for sc in SCENARIOS]
    path = tmp_path / "s.json"
    for k, leaf in SCENARIO_LEAVES:
        want = ".".join(str(p) for p in leaf)
        for literal in ("NaN", "-Infinity", "1e999", "1e308"):
            path.write_text(json.dumps(set_path(bases[k], leaf, "@@")).replace('"@@"', literal))
            with pytest.raises(CliError) as err:
                load_scenario(str(path), None)
            msg = str(err.value)
            assert "\n" not in msg and f"invalid scenario: {want}:" in msg, (literal, msg)


RSV = [sys.executable, "-m", "rsv_engine.cli"]


def one_line_exit_2(*args: str) -> str:
    proc = subprocess.run([*RSV, *args], capture_output=True, text=True, timeout=120)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    return lines[0]


def test_cli_refuses_hostile_files_with_one_line_and_exit_2(tmp_path: Path):
    data = full_scenario(holes=False).model_dump(mode="json")
    huge_vertex = set_path(data, ("region", 1, 0), 1e308)
    (tmp_path / "huge.json").write_text(json.dumps(huge_vertex))
    assert "region.1.0" in one_line_exit_2("simulate", str(tmp_path / "huge.json"), "--out", str(tmp_path / "o"))
    (tmp_path / "nested.json").write_text("[" * 200_000 + "]" * 200_000)
    assert "nested" in one_line_exit_2("simulate", str(tmp_path / "nested.json"), "--out", str(tmp_path / "o"))
    nested_value = json.dumps({**data, "name": "@@"}).replace('"@@"', "[" * 500 + "]" * 500)
    (tmp_path / "deep.json").write_text(nested_value)  # parses, then fails validation naming the field
    assert "name" in one_line_exit_2("simulate", str(tmp_path / "deep.json"), "--out", str(tmp_path / "o"))
    (tmp_path / "latin1.json").write_bytes(b'{"name": "\xe9t\xe9"}')
    assert "UTF-8" in one_line_exit_2("simulate", str(tmp_path / "latin1.json"), "--out", str(tmp_path / "o"))
    (tmp_path / "nan.json").write_text(json.dumps(set_path(data, ("gains", "observer", "k1"), math.nan)))
    assert "gains.observer.k1" in one_line_exit_2("simulate", str(tmp_path / "nan.json"), "--out", str(tmp_path))
    # Every subcommand that reads a file, whoever wrote its parser (RecursionError is caught for all).
    assert "nested" in one_line_exit_2("sweep", str(tmp_path / "nested.json"), "--out", str(tmp_path / "s"))
    for bad_log in ("huge.json", "nested.json", "latin1.json"):
        one_line_exit_2("replay", str(tmp_path / bad_log), "--out", str(tmp_path / "r"))
        one_line_exit_2("log", "info", str(tmp_path / bad_log))


@pytest.mark.parametrize(
    ("region", "want"),
    [
        ([[0.0, 0.0], [1e308, 0.0], [100.0, 100.0]], ("region", 1, 0)),
        ({"exterior": [[0.0, 0.0], [100.0, 0.0], [100.0, 100.0]], "holes": [[[1.0, 1.0], [math.nan, 2.0], [2.0, 1.0]]]},
         ("region", "holes", 0, 1, 0)),
        ("square", ("region",)),  # fits no member: one error at the field itself
    ],
)
def test_field_errors_drop_union_member_labels(region, want):
    data = {**full_scenario(holes=False).model_dump(mode="json"), "region": region}
    with pytest.raises(ValidationError) as err:
        Scenario.model_validate(data)
    first = field_errors(err.value)
    assert first[0]["loc"] == want
    assert field_errors(err.value.errors()) == first  # an error list (FastAPI's) works the same
    assert all(not isinstance(p, str) or "[" not in p and p != "RegionSpec" for e in first for p in e["loc"])
