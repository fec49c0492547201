"""Invariants of real waters on seeded random scenarios: random simple polygons with 0-3 islands, random fleets
and docks. Each run is short (6 s of simulated time at dt = 0.05 s) so the 50 of them stay well under a minute;
a failure names its seed (reproduce with `random_water_scenario(seed)`)."""

import math

import numpy as np
import pytest
from shapely.geometry import Point, Polygon

from rsv_engine.mission.scenario import Scenario
from rsv_engine.sim.simulation import Simulation
from rsv_engine.world.water import Water

N_SEEDS = 50
SIM_S = 6.0


def _star(rng: np.random.Generator, centre: np.ndarray, r_min: float, r_max: float, n: int) -> list[list[float]]:
    """A simple (star-shaped) polygon around `centre`: sorted angles, random radii."""
    ang = np.arange(n) * (2 * math.pi / n) + rng.uniform(-0.3, 0.3, n) * (2 * math.pi / n)
    r = rng.uniform(r_min, r_max, len(ang))
    return [[float(centre[0] + ri * math.cos(a)), float(centre[1] + ri * math.sin(a))]
            for ri, a in zip(r, ang, strict=True)]


def _sample(rng: np.random.Generator, area, k: int, *, apart: float, avoid=()) -> list[np.ndarray]:
    lo = np.array(area.bounds[:2])
    hi = np.array(area.bounds[2:])
    out: list[np.ndarray] = []
    for _ in range(400 * k):
        if len(out) == k:
            break
        q = rng.uniform(lo, hi)
        if area.contains(Point(q)) and all(np.hypot(*(q - o)) >= apart for o in [*out, *avoid]):
            out.append(q)
    return out


def random_water_scenario(seed: int) -> Scenario:
    rng = np.random.default_rng(seed)
    size = rng.uniform(40.0, 70.0)
    exterior = _star(rng, np.zeros(2), 0.55 * size, size, int(rng.integers(5, 11)))
    outer = Polygon(exterior)
    clearance = float(rng.choice([1.0, 2.0, 3.0]))
    d_safe = float(rng.choice([1.5, 2.0, 3.0]))
    holes: list[list[list[float]]] = []
    for _ in range(int(rng.integers(0, 4))):
        room = outer.buffer(-(12.0 + clearance))
        for other in holes:
            room = room.difference(Polygon(other).buffer(2 * clearance + 6.0))
        if room.is_empty:
            break
        c = _sample(rng, room, 1, apart=0.0)
        if c:
            holes.append(_star(rng, c[0], 2.0, 6.0, int(rng.integers(3, 8))))
    water = Polygon(exterior, holes)
    w = Water(water, clearance_m=clearance)
    inner = w.nav.buffer(-1.0)
    docks = _sample(rng, inner, int(rng.integers(1, 3)), apart=8.0)
    boats = _sample(rng, inner, int(rng.integers(2, 5)), apart=d_safe + 2.0, avoid=docks)
    home = rng.integers(0, len(docks), len(boats))
    dist = w.geodesic_distance(np.array(boats), np.array(docks)[home])
    # In the safe set, a few mV above the geodesic reserve: some turn home within the run.
    energy = np.minimum(3000.0 + 524.0 + 0.4 * np.maximum(dist - 1.5, 0) + rng.uniform(1.5, 6.0, len(boats)), 4200.0)
    return Scenario.model_validate({
        "name": f"random{seed}", "seed": seed, "region": {"exterior": exterior, "holes": holes},
        "clearance_m": clearance, "d_safe_m": d_safe, "dt_s": 0.05, "duration_s": SIM_S,
        # Every dock has a berth for each of its boats: the energies above are a few mV over the trip-home reserve,
        # which is the whole reserve only where no boat can have to wait for a berth (the queue-aware reserve adds
        # the wait otherwise; queues are the harbour tests' subject).
        "stations": [{"id": f"d{k}", "position": [float(p[0]), float(p[1])], "radius_m": 1.0,
                      "capacity": max(int(rng.integers(1, 3)), int(np.sum(home == k)))} for k, p in enumerate(docks)],
        "vehicles": [{"id": f"b{i}", "position": [float(p[0]), float(p[1])],
                      "heading_rad": float(rng.uniform(-math.pi, math.pi)), "energy_mv": float(energy[i]),
                      "station": f"d{home[i]}"} for i, p in enumerate(boats)],
    })


@pytest.mark.parametrize("seed", range(N_SEEDS))
def test_random_water_keeps_every_invariant(seed):
    sc = random_water_scenario(seed)
    s = Simulation(sc).run()
    inv = s["invariants"]
    where = f"seed {seed} (random_water_scenario({seed})): "
    assert inv["max_outside_m"] <= 0.1, where + f"max_outside_m = {inv['max_outside_m']}"
    if inv["min_separation_m"] is not None:
        assert inv["min_separation_m"] >= sc.d_safe_m - 0.1, where + f"min_separation_m = {inv['min_separation_m']}"
    assert inv["min_h_en_mv"] >= -1.0, where + f"min_h_en_mv = {inv['min_h_en_mv']}"
    assert inv["violations"] == [], where + str(inv["violations"])
    assert all(e is not None and np.isfinite(e) for e in s["final"]["energies_mv"]), where + "NaN"


def test_the_generator_makes_islands_and_docks():
    scs = [random_water_scenario(s) for s in range(N_SEEDS)]
    assert {len(sc.holes()) for sc in scs} >= {0, 1, 2}
    assert any(len(sc.stations) == 2 for sc in scs) and all(len(sc.vehicles) >= 2 for sc in scs)
