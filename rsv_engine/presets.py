"""Built-in scenarios: `paper` is SPEC section 12 exactly; the others are starting points for users."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from rsv_engine.scenario import DensitySpec, GaussianSpec, Scenario, StationSpec, VehicleSpec

__all__ = ["PRESETS", "get_preset", "preset_names", "random_fleet"]

SQUARE_100 = [(0.0, 0.0), (100.0, 0.0), (100.0, 100.0), (0.0, 100.0)]


def paper() -> Scenario:
    """Gao et al. 2024, simulation section: six RSVs in a 100 m x 100 m square, phi = 1."""
    positions = [(28, 15), (65, 43), (37, 20), (12, 15), (55, 50), (51, 12)]
    headings = [0.0, math.pi / 2, -4 * math.pi / 5, math.pi / 4, math.pi, 0.0]
    energies = [3600.0, 3900.0, 4100.0, 3800.0, 4000.0, 3700.0]
    stations = [StationSpec(id=f"base{i + 1}", position=(2.0, 85.0 - 15.0 * i), radius_m=1.0) for i in range(6)]
    vehicles = [
        VehicleSpec(
            id=f"rsv{i + 1}",
            position=(float(positions[i][0]), float(positions[i][1])),
            heading_rad=headings[i],
            energy_mv=energies[i],
            station=f"base{i + 1}",
        )
        for i in range(6)
    ]
    return Scenario(name="paper", region=SQUARE_100, stations=stations, vehicles=vehicles, duration_s=700.0)


def hotspot() -> Scenario:
    """The paper's fleet over a density with two hotspots (e.g. a shipping lane and a harbour mouth)."""
    base = paper()
    density = DensitySpec(
        kind="gaussian_mixture",
        floor=0.2,
        components=[
            GaussianSpec(mean=(70.0, 70.0), sigma=(12.0, 12.0), weight=3.0),
            GaussianSpec(mean=(30.0, 60.0), sigma=(8.0, 20.0), weight=1.5),
        ],
    )
    return base.model_copy(update={"name": "hotspot", "density": density})


def harbour() -> Scenario:
    """A non-convex L-shaped area (a harbour basin) with two shared charging stations."""
    region = [(0.0, 0.0), (120.0, 0.0), (120.0, 40.0), (50.0, 40.0), (50.0, 100.0), (0.0, 100.0)]
    stations = [
        StationSpec(id="dock_a", position=(5.0, 5.0), radius_m=1.5),
        StationSpec(id="dock_b", position=(115.0, 5.0), radius_m=1.5),
    ]
    starts = [(10, 20), (30, 10), (60, 20), (90, 30), (20, 70), (40, 90)]
    vehicles = [
        VehicleSpec(
            id=f"rsv{i + 1}",
            position=(float(x), float(y)),
            heading_rad=0.0,
            energy_mv=3500.0 + 100.0 * i,
            station="dock_a" if x < 50 else "dock_b",
        )
        for i, (x, y) in enumerate(starts)
    ]
    return Scenario(name="harbour", region=region, stations=stations, vehicles=vehicles, duration_s=900.0)


def random_fleet(n: int, *, seed: int = 0, size_m: float = 1000.0, mixture: bool = False) -> Scenario:
    """N vehicles at random positions in a square (used by benchmarks), one station per 10 vehicles."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0.05 * size_m, 0.95 * size_m, size=(n, 2))
    n_st = max(1, n // 10)
    st = rng.uniform(0.05 * size_m, 0.95 * size_m, size=(n_st, 2))
    stations = [StationSpec(id=f"s{k}", position=(float(p[0]), float(p[1])), radius_m=2.0) for k, p in enumerate(st)]
    # Each vehicle charges at its nearest station and starts with at least 50 mV above its energy reserve
    # (E_min + E_res + K_dis / v_ret * distance home), so the fleet starts in the safe set.
    dist = np.hypot(*(pos[:, None, :] - st[None, :, :]).transpose(2, 0, 1))
    home = dist.argmin(axis=1)
    need = 3000.0 + 524.0 + 0.4 * dist[np.arange(n), home] + 50.0
    energy = np.minimum(np.maximum(rng.uniform(3600.0, 4200.0, n), need), 4200.0)
    vehicles = [
        VehicleSpec(
            id=f"v{i}",
            position=(float(p[0]), float(p[1])),
            heading_rad=float(rng.uniform(-math.pi, math.pi)),
            energy_mv=float(energy[i]),
            station=f"s{home[i]}",
        )
        for i, p in enumerate(pos)
    ]
    density = DensitySpec()
    if mixture:
        comps = [
            GaussianSpec(
                mean=(float(m[0]), float(m[1])), sigma=(size_m / 10, size_m / 10), weight=float(rng.uniform(1, 4))
            )
            for m in rng.uniform(0.1 * size_m, 0.9 * size_m, size=(8, 2))
        ]
        density = DensitySpec(kind="gaussian_mixture", floor=0.1, components=comps)
    square = [(0.0, 0.0), (size_m, 0.0), (size_m, size_m), (0.0, size_m)]
    return Scenario(
        name=f"random{n}", region=square, density=density, stations=stations, vehicles=vehicles, seed=seed
    )


PRESETS: dict[str, Callable[[], Scenario]] = {"paper": paper, "hotspot": hotspot, "harbour": harbour}


def preset_names() -> list[str]:
    return sorted(PRESETS)


def get_preset(name: str) -> Scenario:
    try:
        return PRESETS[name]()
    except KeyError:
        raise KeyError(f"unknown preset '{name}' (known: {', '.join(preset_names())})") from None
