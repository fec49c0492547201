"""Coverage step speed: `partition` with a uniform density and with Gaussian mixtures of 8 and 32 bumps,
on a square and on the same square with three islands, against a bare shapely Voronoi baseline.

The mixture columns use the tabulated antiderivatives (built once per density object, outside the timing,
as a live density edit does once); `closed32` is the closed form the table replaced, for reference.
The baseline is what a plain implementation would do per CVT update: `shapely.voronoi_polygons`, the
intersection of every cell with the region and `.centroid` of each cell (uniform density only, no masses or
costs). Times are medians of the CPU time of this thread (a loaded machine inflates wall time, much less
CPU time), in ms. Run: `.venv/bin/python benchmarks/coverage_bench.py`.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import numpy.typing as npt  # noqa: E402
import shapely  # noqa: E402

from rsv_engine import coverage  # noqa: E402
from rsv_engine.coverage import partition  # noqa: E402
from rsv_engine.density import GaussianMixtureDensity, UniformDensity  # noqa: E402

__all__ = ["coverage_table", "main", "shapely_baseline"]

SIZE_M = 1000.0  # side of the square region
SIZES = (6, 50, 200, 1000)
ISLANDS = (((300.0, 300.0), 80.0), ((700.0, 450.0), 120.0), ((400.0, 750.0), 60.0))  # centre, radius in m


def shapely_baseline(points: npt.NDArray[np.float64], region: shapely.Polygon) -> list[shapely.Point]:
    """Voronoi cells of points (N, 2) clipped to the region, and their geometric centroids."""
    cells = shapely.get_parts(
        shapely.voronoi_polygons(shapely.MultiPoint(points), extend_to=region, ordered=True)
    )
    return [c.centroid for c in shapely.intersection(cells, region)]


def _median_ms(fn: Callable[[], object], min_repeats: int = 7, budget_s: float = 0.4) -> float:
    fn()  # warm-up
    times: list[float] = []
    t_end = time.perf_counter() + budget_s
    while len(times) < min_repeats or (time.perf_counter() < t_end and len(times) < 200):
        t0 = time.thread_time()
        fn()
        times.append(time.thread_time() - t0)
    return 1e3 * float(np.median(times))


def _mixture(rng: np.random.Generator, k: int) -> GaussianMixtureDensity:
    """k bumps of sigma = size/10 and peak 1..4 over a floor of 0.1 (as `presets.random_fleet`)."""
    return GaussianMixtureDensity(
        floor=0.1,
        means=rng.uniform(0.1 * SIZE_M, 0.9 * SIZE_M, size=(k, 2)),
        sigmas=np.full((k, 2), SIZE_M / 10),
        weights=rng.uniform(1.0, 4.0, size=k),
    )


def _water(islands: bool) -> shapely.Polygon:
    square = shapely.box(0.0, 0.0, SIZE_M, SIZE_M)
    if not islands:
        return square
    holes = [shapely.Point(c).buffer(r, quad_segs=4).exterior.coords for c, r in ISLANDS]
    return shapely.Polygon(square.exterior.coords, holes)


def coverage_table(sizes: tuple[int, ...] = SIZES, seed: int = 0) -> list[dict[str, float | int | str]]:
    """One row per (region, N): partition CPU times in ms and the mixture / uniform ratios."""
    coverage.warm_up()
    rng = np.random.default_rng(seed)
    uniform, mix8, mix32 = UniformDensity(floor=1.0), _mixture(rng, 8), _mixture(rng, 32)
    rows: list[dict[str, float | int | str]] = []
    for islands in (False, True):
        region = _water(islands)
        for n in sizes:
            pts = rng.uniform(0.0, SIZE_M, size=(n, 2))
            pts = pts[shapely.contains_xy(region, pts[:, 0], pts[:, 1])]
            while pts.shape[0] < n:  # sites in the water
                more = rng.uniform(0.0, SIZE_M, size=(n, 2))
                pts = np.vstack([pts, more[shapely.contains_xy(region, more[:, 0], more[:, 1])]])
            pts = pts[:n]
            t_uni = _median_ms(lambda pts=pts, region=region: partition(pts, region, uniform, clearance_m=2.0))
            t_8 = _median_ms(lambda pts=pts, region=region: partition(pts, region, mix8, clearance_m=2.0))
            t_32 = _median_ms(lambda pts=pts, region=region: partition(pts, region, mix32, clearance_m=2.0))
            coverage._TABULATE = False
            t_c32 = _median_ms(lambda pts=pts, region=region: partition(pts, region, mix32, clearance_m=2.0))
            coverage._TABULATE = True
            t_base = _median_ms(lambda pts=pts, region=region: shapely_baseline(pts, region))
            rows.append(
                {
                    "region": "islands" if islands else "square",
                    "N": n,
                    "uniform": t_uni,
                    "K=8": t_8,
                    "K=32": t_32,
                    "K8/unif": t_8 / t_uni,
                    "K32/unif": t_32 / t_uni,
                    "closed32": t_c32,
                    "shapely": t_base,
                }
            )
    return rows


def main() -> None:
    print(f"partition CPU ms (median), {SIZE_M:.0f} m square, islands: 3 (tabulated mixtures, clearance 2 m)")
    rows = coverage_table()
    keys = list(rows[0])
    print("  ".join(f"{k:>9s}" for k in keys))
    for r in rows:
        cells = []
        for v in r.values():
            cells.append(f"{v:>9.3f}" if isinstance(v, float) else f"{v:>9}")
        print("  ".join(cells))


if __name__ == "__main__":
    main()
