"""Validation reports every error of a scenario at once, each at its field, in a planner's words."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from rsv_engine.mission.scenario import Scenario, field_errors

SQUARE = [[0.0, 0.0], [100.0, 0.0], [100.0, 100.0], [0.0, 100.0]]
ISLAND = [[40.0, 40.0], [60.0, 40.0], [60.0, 60.0], [40.0, 60.0]]


def errors(data) -> dict[str, str]:
    with pytest.raises(ValidationError) as info:
        Scenario.model_validate(data)
    return {".".join(str(p) for p in e["loc"]): e["msg"] for e in field_errors(info.value)}


def test_every_semantic_error_at_once():
    data = {
        "region": {"exterior": SQUARE, "holes": [ISLAND]},
        "stations": [{"id": "dock_a", "position": [1.42, 50.0]}, {"id": "dock_a", "position": [90.0, 90.0]}],
        "vehicles": [
            {"id": "rsv1", "position": [20.0, 20.0], "energy_mv": 4000.0, "station": "dock_a"},
            {"id": "rsv3", "position": [50.0, 50.0], "energy_mv": 4000.0, "station": "dock_a"},  # on the island
            {"id": "rsv4", "position": [150.0, 50.0], "energy_mv": 4000.0, "station": "dock_a"},  # outside
            {"id": "rsv5", "position": [30.0, 80.0], "energy_mv": 2000.0, "station": "nowhere"},
        ],
        "duration_s": 10.005,
    }
    got = errors(data)
    assert got == {
        "stations.1.id": "dock id 'dock_a' is used twice (ids must be unique)",
        "stations.0.position": "dock dock_a is 1.42 m from land; the clearance is 2 m (move it 0.58 m further "
                               "out, or lower clearance_m)",
        "vehicles.1.position": "boat rsv3 is on land (on an island)",
        "vehicles.2.position": "boat rsv4 is not in the water (outside the area)",
        "vehicles.3.station": "boat rsv5 names dock 'nowhere', which does not exist (docks: dock_a, dock_a)",
        "vehicles.3.energy_mv": "boat rsv5 starts with 2000 mV, outside the battery's [3000, 4200] mV",
        "duration_s": "10.005 s is not a whole number of control steps dt_s = 0.01 s (use 10 or 10.01 s)",
    }


def test_every_bad_island_at_once_and_positions_skipped_when_the_water_is_invalid():
    bad_a = [[10.0, 10.0], [20.0, 20.0], [20.0, 10.0], [10.0, 20.0]]  # crosses itself
    bad_b = [[90.0, 90.0], [120.0, 90.0], [120.0, 120.0]]  # outside the area
    data = {"region": {"exterior": SQUARE, "holes": [bad_a, ISLAND, bad_b]},
            "stations": [{"id": "d", "position": [50.0, 50.0]}],
            "vehicles": [{"id": "b", "position": [50.0, 50.0], "energy_mv": 4000.0, "station": "d"}]}
    got = errors(data)
    assert got == {"region.holes.0": "island 0's outline crosses itself",
                   "region.holes.2": "island 2 must lie strictly inside the water's outline"}


def test_common_mistakes_read_as_a_planner_would_say_them():
    got = errors({"region": [], "stations": [], "vehicles": []})
    assert got == {"stations": "add at least one dock", "vehicles": "add at least one boat"}
    got = errors({"region": [[0.0, 0.0], [1.0, 0.0]], "stations": [{"id": "d", "position": [0.5, 0.0]}],
                  "vehicles": [{"id": "b", "position": [0.5, 0.0], "energy_mv": 4000.0, "station": "d"}]})
    assert got == {"region": "draw the water area: at least 3 points"}
