"""Built-in scenarios: `paper` is SPEC section 12 exactly; the others are starting points for users."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from rsv_engine.mission.scenario import DensitySpec, GaussianSpec, RegionSpec, Scenario, StationSpec, VehicleSpec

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


def _fleet(starts: list[tuple[float, float]], homes: list[str], energies: list[float]) -> list[VehicleSpec]:
    return [
        VehicleSpec(id=f"rsv{i + 1}", position=(float(x), float(y)), heading_rad=0.0, energy_mv=float(e), station=h)
        for i, ((x, y), h, e) in enumerate(zip(starts, homes, energies, strict=True))
    ]


def harbour() -> Scenario:
    """A harbour basin with an island, a 20 m wide channel to the east and a dock at each end of the channel
    (one at its mouth, one at its head), each shared by three boats (capacity 1: they queue)."""
    exterior = [(0.0, 0.0), (100.0, 0.0), (100.0, 30.0), (200.0, 30.0), (200.0, 50.0), (100.0, 50.0),
                (100.0, 100.0), (0.0, 100.0)]
    island = [(35.0, 40.0), (60.0, 35.0), (65.0, 55.0), (45.0, 65.0), (30.0, 55.0)]
    stations = [
        StationSpec(id="dock_mouth", position=(104.0, 40.0), radius_m=1.5),
        StationSpec(id="dock_head", position=(196.0, 40.0), radius_m=1.5),
    ]
    starts = [(15.0, 15.0), (80.0, 15.0), (15.0, 85.0), (80.0, 85.0), (130.0, 40.0), (170.0, 40.0)]
    homes = ["dock_mouth", "dock_mouth", "dock_mouth", "dock_head", "dock_head", "dock_head"]
    energies = [3650.0, 3750.0, 3900.0, 3800.0, 3700.0, 4000.0]
    return Scenario(
        name="harbour", region=RegionSpec(exterior=exterior, holes=[island]), stations=stations,
        vehicles=_fleet(starts, homes, energies), duration_s=3600.0,
    )


def archipelago() -> Scenario:
    """A 300 m bay with three islands, twelve boats sharing three docks, traffic hotspots between islands."""
    exterior = [(0.0, 0.0), (300.0, 0.0), (300.0, 120.0), (270.0, 170.0), (300.0, 220.0), (220.0, 240.0),
                (160.0, 200.0), (110.0, 250.0), (40.0, 230.0), (0.0, 160.0)]
    islands = [
        [(60.0, 60.0), (95.0, 50.0), (110.0, 80.0), (85.0, 105.0), (55.0, 90.0)],
        [(170.0, 40.0), (205.0, 45.0), (215.0, 75.0), (185.0, 90.0), (160.0, 70.0)],
        [(120.0, 140.0), (150.0, 130.0), (165.0, 160.0), (140.0, 180.0), (115.0, 165.0)],
    ]
    stations = [
        StationSpec(id="dock_w", position=(6.0, 20.0), radius_m=1.5),
        StationSpec(id="dock_e", position=(294.0, 20.0), radius_m=1.5),
        StationSpec(id="dock_n", position=(110.0, 240.0), radius_m=1.5),
    ]
    starts = [(20.0, 40.0), (40.0, 20.0), (30.0, 130.0), (60.0, 190.0), (250.0, 30.0), (270.0, 80.0),
              (230.0, 120.0), (240.0, 200.0), (100.0, 220.0), (140.0, 110.0), (190.0, 150.0), (130.0, 20.0)]
    homes = ["dock_w", "dock_w", "dock_w", "dock_n", "dock_e", "dock_e", "dock_e", "dock_n", "dock_n",
             "dock_w", "dock_n", "dock_e"]
    energies = [3700.0, 3850.0, 4000.0, 3750.0, 3720.0, 3900.0, 4050.0, 3800.0, 3950.0, 4100.0, 3650.0, 4150.0]
    density = DensitySpec(
        kind="gaussian_mixture",
        floor=0.2,
        components=[
            GaussianSpec(mean=(130.0, 110.0), sigma=(25.0, 20.0), weight=3.0),  # the passage between islands
            GaussianSpec(mean=(240.0, 100.0), sigma=(20.0, 30.0), weight=2.0),  # the eastern approach
            GaussianSpec(mean=(60.0, 170.0), sigma=(20.0, 20.0), weight=1.5),  # the north-west cove
        ],
    )
    return Scenario(
        name="archipelago", region=RegionSpec(exterior=exterior, holes=islands), density=density,
        stations=stations, vehicles=_fleet(starts, homes, energies), duration_s=3600.0,
    )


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


PRESETS: dict[str, Callable[[], Scenario]] = {
    "paper": paper, "hotspot": hotspot, "harbour": harbour, "archipelago": archipelago,
}


def preset_names() -> list[str]:
    return sorted(PRESETS)


def get_preset(name: str) -> Scenario:
    try:
        return PRESETS[name]()
    except KeyError:
        raise KeyError(f"unknown preset '{name}' (known: {', '.join(preset_names())})") from None
