"""Coverage step speed: `partition` (uniform, 8-bump mixture) against a bare shapely Voronoi baseline.

The baseline is what a plain implementation would do per CVT update: `shapely.voronoi_polygons`, the
intersection of every cell with the region and `.centroid` of each cell (uniform density only, no masses
or costs). Run: `.venv/bin/python benchmarks/coverage_bench.py`. Times are medians of several repeats.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import numpy.typing as npt  # noqa: E402
import shapely  # noqa: E402

from rsv_engine.coverage import partition  # noqa: E402
from rsv_engine.density import GaussianMixtureDensity, UniformDensity  # noqa: E402

__all__ = ["coverage_table", "main", "shapely_baseline"]

SIZE_M = 1000.0  # side of the square region
SIZES = (6, 50, 200, 1000)
N_COMPONENTS = 8


def shapely_baseline(points: npt.NDArray[np.float64], region: shapely.Polygon) -> list[shapely.Point]:
    """Voronoi cells of points (N, 2) clipped to the region, and their geometric centroids."""
    cells = shapely.get_parts(
        shapely.voronoi_polygons(shapely.MultiPoint(points), extend_to=region, ordered=True)
    )
    return [c.centroid for c in shapely.intersection(cells, region)]


def _median_s(fn: Callable[[], object], min_repeats: int = 7, budget_s: float = 0.5) -> float:
    fn()  # warm-up
    times: list[float] = []
    t_end = time.perf_counter() + budget_s
    while len(times) < min_repeats or (time.perf_counter() < t_end and len(times) < 200):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _mixture(rng: np.random.Generator) -> GaussianMixtureDensity:
    """Eight bumps of sigma = size/10 and peak 1..4 over a floor of 0.1 (as `presets.random_fleet`)."""
    return GaussianMixtureDensity(
        floor=0.1,
        means=rng.uniform(0.1 * SIZE_M, 0.9 * SIZE_M, size=(N_COMPONENTS, 2)),
        sigmas=np.full((N_COMPONENTS, 2), SIZE_M / 10),
        weights=rng.uniform(1.0, 4.0, size=N_COMPONENTS),
    )


def coverage_table(sizes: tuple[int, ...] = SIZES, seed: int = 0) -> list[dict[str, float | int]]:
    """One row per N: partition times (uniform, mixture), baseline time in ms, and the uniform ratio."""
    rng = np.random.default_rng(seed)
    region = shapely.box(0.0, 0.0, SIZE_M, SIZE_M)
    uniform, mixture = UniformDensity(floor=1.0), _mixture(rng)
    rows: list[dict[str, float | int]] = []
    for n in sizes:
        pts = rng.uniform(0.0, SIZE_M, size=(n, 2))
        t_uni = _median_s(lambda pts=pts: partition(pts, region, uniform))
        t_mix = _median_s(lambda pts=pts: partition(pts, region, mixture))
        t_base = _median_s(lambda pts=pts: shapely_baseline(pts, region))
        rows.append(
            {
                "N": n,
                "uniform_ms": 1e3 * t_uni,
                "mixture_ms": 1e3 * t_mix,
                "shapely_ms": 1e3 * t_base,
                "uniform/shapely": t_uni / t_base,
            }
        )
    return rows


def main() -> None:
    print(f"partition vs bare shapely baseline, {SIZE_M:.0f} m square, mixture of {N_COMPONENTS} bumps")
    rows = coverage_table()
    keys = list(rows[0])
    print("  ".join(f"{k:>15s}" for k in keys))
    for r in rows:
        print("  ".join(f"{v:>15.3f}" if isinstance(v, float) else f"{v:>15d}" for v in r.values()))


if __name__ == "__main__":
    main()
