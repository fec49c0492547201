"""Scenario validation: every invalid class is rejected with the field named; JSON round trip; presets."""

import json
import math

import pytest
from pydantic import ValidationError

from rsv_engine.mission.edits import EditError, ParamEdit, apply_edit
from rsv_engine.mission.presets import get_preset, preset_names
from rsv_engine.mission.scenario import MAX_DURATION_S, MAX_VEHICLES, Scenario, scenario_json_schema


def paper_dict():
    return get_preset("paper").model_dump(mode="json")


def rejected(data) -> str:
    with pytest.raises(ValidationError) as info:
        Scenario.model_validate(data)
    err = info.value.errors()[0]
    return ".".join(str(p) for p in err["loc"]) + " | " + err["msg"]


def test_paper_preset_is_spec_section_12():
    sc = get_preset("paper")
    assert [v.id for v in sc.vehicles] == [f"rsv{i}" for i in range(1, 7)]
    assert [v.position for v in sc.vehicles] == [(28, 15), (65, 43), (37, 20), (12, 15), (55, 50), (51, 12)]
    assert [v.energy_mv for v in sc.vehicles] == [3600, 3900, 4100, 3800, 4000, 3700]
    assert [s.position for s in sc.stations] == [(2.0, 85.0 - 15.0 * i) for i in range(6)]
    assert sc.vehicles[2].heading_rad == pytest.approx(-4 * math.pi / 5)
    assert sc.battery.discharge_mv_per_s == 0.2 and sc.battery.charge_mv_per_s == 2.1
    assert sc.gains.observer.k3 == 100 and sc.gains.differentiator.k3 == 2.5
    assert sc.duration_s == 700 and sc.dt_s == 0.01


@pytest.mark.parametrize("name", preset_names())
def test_presets_round_trip_through_json(name):
    sc = get_preset(name)
    assert Scenario.model_validate_json(sc.model_dump_json()) == sc
    assert Scenario.model_validate(json.loads(sc.model_dump_json())) == sc


def test_json_schema_exports():
    schema = scenario_json_schema()
    assert "region" in schema["properties"] and "vehicles" in schema["required"]


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda d: d.update(region=[[0, 0], [10, 10], [10, 0], [0, 10]]), "region"),  # self-intersecting
        (lambda d: d.update(region=[[0, 0], [1, 1], [2, 2]]), "region"),  # zero area
        (lambda d: d["vehicles"][1].update(position=[150.0, 50.0]), "vehicles.1.position"),
        (lambda d: d["stations"][2].update(position=[-5.0, 50.0]), "stations.2.position"),
        (lambda d: d["vehicles"][0].update(energy_mv=2900.0), "vehicles.0.energy_mv"),
        (lambda d: d["vehicles"][0].update(energy_mv=4300.0), "vehicles.0.energy_mv"),
        (lambda d: d["gains"]["observer"].update(k1=0.0), "gains.observer.k1"),
        (lambda d: d["gains"]["control"].update(k2=-1.0), "gains.control.k2"),
        (lambda d: d["vessel"].update(m_u_kg=0.0), "vessel.m_u_kg"),
        (lambda d: d["vessel"].update(m_r_kg_m2=-2.0), "vessel.m_r_kg_m2"),
        (lambda d: d.update(duration_s=MAX_DURATION_S + 1), "duration_s"),
        (lambda d: d.update(vehicles=d["vehicles"] * (MAX_VEHICLES // 6 + 1)), "vehicles"),
        (lambda d: d["vehicles"][3].update(heading_rad=float("nan")), "vehicles.3.heading_rad"),
        (lambda d: d["battery"].update(reserve_mv=float("inf")), "battery.reserve_mv"),
        (lambda d: d.update(dt_s=False), "dt_s"),  # booleans are not numbers here
        (lambda d: d["vehicles"][0].update(station="nowhere"), "vehicles.0.station"),
        (lambda d: d["vehicles"][1].update(id="rsv1"), "vehicles"),  # duplicate id
        (lambda d: d["battery"].update(e_min_mv=4300.0), "e_min_mv"),
        (lambda d: d["gains"]["differentiator"].update(k3=2.0), "gains.differentiator.k3"),
        (lambda d: d.update(extra_field=1), "extra_field"),
    ],
)
def test_invalid_scenario_is_rejected_naming_the_field(mutate, field):
    d = paper_dict()
    mutate(d)
    assert field in rejected(d)


def test_edit_applies_and_validates_like_a_scenario():
    sc = get_preset("paper")
    new = apply_edit(sc, ParamEdit.model_validate({
        "add_gaussians": [{"mean": [50, 50], "sigma": [5, 5], "weight": 2}],
        "stations": [{"id": "base1", "position": [10, 10], "radius_m": 2.0}],
        "gains": {"guidance": {"k_q_m_per_s": 2.0}},
    }))
    assert new.density.kind == "gaussian_mixture" and len(new.density.components) == 1
    assert new.stations[0].position == (10, 10) and new.stations[0].radius_m == 2.0
    assert new.gains.guidance.k_q_m_per_s == 2.0
    assert sc.gains.guidance.k_q_m_per_s == 1.0  # the original is untouched
    removed = apply_edit(new, ParamEdit(remove_gaussians=[0]))
    assert removed.density.components == []


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        ({"stations": [{"id": "base1", "position": [500, 10]}]}, "stations.0.position"),
        ({"stations": [{"id": "ghost", "position": [5, 10]}]}, "stations.0.id"),
        ({"gains": {"observer": {"a": 1.5}}}, "gains.observer.a"),
        ({"gains": {"guidance": {"no_such_gain": 1.0}}}, "gains.guidance.no_such_gain"),
        ({"remove_gaussians": [0]}, "remove_gaussians"),
    ],
)
def test_invalid_edit_names_the_field(edit, field):
    with pytest.raises(EditError) as info:
        apply_edit(get_preset("paper"), ParamEdit.model_validate(edit))
    assert info.value.field == field
