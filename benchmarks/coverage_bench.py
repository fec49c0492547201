"""Coverage step speed: `partition` with a uniform density and with Gaussian mixtures of 8 and 32 bumps,
on a square and on the same square with three islands, against a bare shapely Voronoi baseline.

The mixture columns use the tabulated antiderivatives (built once per density object, outside the timing,
as a live density edit does once); `K32n` has 32 bumps of sigma = side/30 (finer tiles, more Gauss points);
`closed32` is the closed form the table replaced, for reference, and `c_err/L` the largest distance between
their K = 32 centroids over the region's side.
The baseline is what a plain implementation would do per CVT update: `shapely.voronoi_polygons`, the
intersection of every cell with the region and `.centroid` of each cell (uniform density only, no masses or
costs). Times are medians of the CPU time of this thread in ms (a loaded machine inflates wall time much
more than CPU time), the variants of one row measured in turns. Run: `.venv/bin/python benchmarks/coverage_bench.py`.
"""

from __future__ import annotations

import functools
import os
import time
from collections.abc import Callable

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import numpy.typing as npt  # noqa: E402
import shapely  # noqa: E402

from rsv_engine.coverage import cvt as coverage  # noqa: E402
from rsv_engine.coverage.cvt import partition  # noqa: E402
from rsv_engine.world.density import Density, GaussianMixtureDensity, UniformDensity  # noqa: E402

__all__ = ["coverage_table", "main", "shapely_baseline"]

SIZE_M = 1000.0  # side of the square region
SIZES = (6, 50, 200, 1000)
BLOCK = 4  # consecutive calls per turn (see `_interleaved_ms`)
ISLANDS = (((300.0, 300.0), 80.0), ((700.0, 450.0), 120.0), ((400.0, 750.0), 60.0))  # centre, radius in m


def shapely_baseline(points: npt.NDArray[np.float64], region: shapely.Polygon) -> list[shapely.Point]:
    """Voronoi cells of points (N, 2) clipped to the region, and their geometric centroids."""
    cells = shapely.get_parts(
        shapely.voronoi_polygons(shapely.MultiPoint(points), extend_to=region, ordered=True)
    )
    return [c.centroid for c in shapely.intersection(cells, region)]


def _interleaved_ms(
    fns: dict[str, Callable[[], object]], min_rounds: int = 5, budget_s: float = 1.5
) -> dict[str, float]:
    """Median CPU ms of each function, measured in turns (round-robin), so that a load that comes and goes
    on the machine weighs on all of them alike and their ratios stay meaningful. Each turn runs a function
    BLOCK times in a row and keeps all but the first (warm caches, as in a benchmark loop)."""
    for fn in fns.values():
        fn()  # warm-up (tables, kernels)
    times: dict[str, list[float]] = {k: [] for k in fns}
    t_end = time.perf_counter() + budget_s
    rounds = 0
    while rounds < min_rounds or (time.perf_counter() < t_end and rounds < 100):
        for k, fn in fns.items():
            for i in range(BLOCK):
                t0 = time.thread_time()
                fn()
                if i:
                    times[k].append(time.thread_time() - t0)
        rounds += 1
    return {k: 1e3 * float(np.median(v)) for k, v in times.items()}


def _part(pts: npt.NDArray[np.float64], region: shapely.Polygon, density: Density) -> object:
    return partition(pts, region, density, clearance_m=2.0)


def _closed_form(fn: Callable[[], object]) -> Callable[[], object]:
    def run() -> object:
        coverage._TABULATE = False
        try:
            return fn()
        finally:
            coverage._TABULATE = True

    return run


def _mixture(rng: np.random.Generator, k: int, sigma_m: float = SIZE_M / 10) -> GaussianMixtureDensity:
    """k bumps of sigma = size/10 (default) and peak 1..4 over a floor of 0.1 (as `presets.random_fleet`)."""
    return GaussianMixtureDensity(
        floor=0.1,
        means=rng.uniform(0.1 * SIZE_M, 0.9 * SIZE_M, size=(k, 2)),
        sigmas=np.full((k, 2), sigma_m),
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
    narrow32 = _mixture(rng, 32, sigma_m=SIZE_M / 30)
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
            t = _interleaved_ms(
                {
                    "uniform": functools.partial(_part, pts, region, uniform),
                    "K=8": functools.partial(_part, pts, region, mix8),
                    "K=32": functools.partial(_part, pts, region, mix32),
                    "K32n": functools.partial(_part, pts, region, narrow32),
                    "closed32": _closed_form(functools.partial(_part, pts, region, mix32)),
                    "shapely": functools.partial(shapely_baseline, pts, region),
                }
            )
            tab = _part(pts, region, mix32)
            exact = _closed_form(functools.partial(_part, pts, region, mix32))()
            err = float(np.abs(tab.centroids - exact.centroids).max()) / SIZE_M  # type: ignore[attr-defined]
            rows.append(
                {
                    "region": "islands" if islands else "square",
                    "N": n,
                    "uniform": t["uniform"],
                    "K=8": t["K=8"],
                    "K=32": t["K=32"],
                    "K8/unif": t["K=8"] / t["uniform"],
                    "K32/unif": t["K=32"] / t["uniform"],
                    "K32n/unif": t["K32n"] / t["uniform"],
                    "closed32": t["closed32"],
                    "shapely": t["shapely"],
                    "c_err/L": err,
                }
            )
    return rows


FLOOR_TABLE_SIZES = (6, 128, 1000)
FLOORS = (0.0, 1e-15, 0.1)  # x the highest peak
SIGMAS = (10, 30)  # side / sigma


def floor_table(sizes: tuple[int, ...] = FLOOR_TABLE_SIZES, seed: int = 0,
                budget_s: float = 1.0) -> list[dict[str, float | int | str]]:
    """One row per (N, sigma) on the square: K = 32 bumps (peaks 1..4) over floors of 0, 1e-15 and 0.1 x the
    highest peak, the partition's CPU time over the uniform's, the largest distance between the centroids and
    those of the closed form (over the side), and the share of cells that took the closed form (those whose
    mass is too small for the table's absolute error; with floor 0 the cells far from every bump). The
    closed form is the only exact option there; `closed/unif` bounds that route: every cell in closed form."""
    coverage.warm_up()
    region = _water(False)
    rows: list[dict[str, float | int | str]] = []
    for n in sizes:
        rng = np.random.default_rng(seed + n)
        pts = rng.uniform(0.0, SIZE_M, size=(n, 2))
        for sig in SIGMAS:
            base = _mixture(np.random.default_rng(seed + sig), 32, sigma_m=SIZE_M / sig)
            peak = float(base.weights.max())
            dens = {f: GaussianMixtureDensity(floor=f * peak, means=base.means, sigmas=base.sigmas,
                                              weights=base.weights) for f in FLOORS}
            fns: dict[str, Callable[[], object]] = {"uniform": functools.partial(_part, pts, region,
                                                                                 UniformDensity(floor=1.0))}
            for f, d in dens.items():
                fns[f"{f:g}"] = functools.partial(_part, pts, region, d)
            fns["closed"] = _closed_form(functools.partial(_part, pts, region, dens[0.0]))
            t = _interleaved_ms(fns, budget_s=budget_s)
            row: dict[str, float | int | str] = {"N": n, "sigma": f"L/{sig}", "uniform": t["uniform"]}
            err = 0.0
            for f, d in dens.items():
                row[f"f={f:g}"] = t[f"{f:g}"] / t["uniform"]
                before = list(coverage.table_cell_counts)
                tab = _part(pts, region, d)
                cells, closed = (a - b for a, b in zip(coverage.table_cell_counts, before, strict=True))
                row[f"cf%{f:g}"] = 100.0 * closed / max(cells, 1)
                exact = _closed_form(functools.partial(_part, pts, region, d))()
                err = max(err, float(np.abs(tab.centroids - exact.centroids).max()) / SIZE_M)  # type: ignore[attr-defined]
            row["closed/unif"] = t["closed"] / t["uniform"]
            row["c_err/L"] = err
            rows.append(row)
    return rows


def thread_table(sizes: tuple[int, ...] = (1000, 4000), seed: int = 0,
                 rounds: int = 15) -> list[dict[str, float | int | str]]:
    """Wall ms of `partition` on one and on two threads (numba.set_num_threads; the per-site cell pass and
    the tabulated Gauss points are split between them, rsv_engine._jit.chunked), in turns, and their ratio:
    uniform, K = 32 (sigma side/10, floor 0.1) and the pure mixture (floor 0, sigma side/30)."""
    import numba

    coverage.warm_up()
    region = _water(False)
    base = _mixture(np.random.default_rng(seed), 32)
    narrow = _mixture(np.random.default_rng(seed + 1), 32, sigma_m=SIZE_M / 30)
    pure = GaussianMixtureDensity(floor=0.0, means=narrow.means, sigmas=narrow.sigmas, weights=narrow.weights)
    rows: list[dict[str, float | int | str]] = []
    before = numba.get_num_threads()
    try:
        for n in sizes:
            pts = np.random.default_rng(seed + n).uniform(0.0, SIZE_M, size=(n, 2))
            for name, dens in (("uniform", UniformDensity(floor=1.0)), ("K=32", base), ("pure K=32", pure)):
                times: dict[int, list[float]] = {1: [], 2: []}
                for threads in (1, 2):
                    numba.set_num_threads(threads)
                    _part(pts, region, dens)
                for _ in range(rounds):
                    for threads in (1, 2):
                        numba.set_num_threads(threads)
                        for i in range(BLOCK):
                            t0 = time.perf_counter()
                            _part(pts, region, dens)
                            if i:
                                times[threads].append(time.perf_counter() - t0)
                one, two = (1e3 * float(np.median(times[k])) for k in (1, 2))
                rows.append({"N": n, "density": name, "1 thread": one, "2 threads": two, "speed-up": one / two})
    finally:
        numba.set_num_threads(before)
    return rows


def _print(rows: list[dict[str, float | int | str]]) -> None:
    keys = list(rows[0])
    print("  ".join(f"{k:>11s}" for k in keys))
    for r in rows:
        cells = []
        for k, v in r.items():
            if k == "c_err/L":
                cells.append(f"{v:>11.1e}")
            else:
                cells.append(f"{v:>11.3f}" if isinstance(v, float) else f"{v:>11}")
        print("  ".join(cells))


def main() -> None:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--floors-only", action="store_true", help="only the floor / sigma table")
    parser.add_argument("--threads-only", action="store_true", help="only the one / two threads table")
    args = parser.parse_args()
    if args.threads_only:
        print("partition wall ms (median) on one and two threads, 1000 m square, clearance 2 m")
        _print(thread_table())
        return
    print("K = 32 bumps over floors of 0, 1e-15 and 0.1 x the peak: partition CPU over the uniform's (median), "
          f"{SIZE_M:.0f} m square; cf% = cells in closed form; closed/unif = all in closed form (floor 0)")
    _print(floor_table())
    if args.floors_only:
        return
    print(f"partition CPU ms (median), {SIZE_M:.0f} m square, islands: 3 (tabulated mixtures, clearance 2 m)")
    rows = coverage_table()
    keys = list(rows[0])
    print("  ".join(f"{k:>9s}" for k in keys))
    for r in rows:
        cells = []
        for k, v in r.items():
            if k == "c_err/L":
                cells.append(f"{v:>9.1e}")
            else:
                cells.append(f"{v:>9.3f}" if isinstance(v, float) else f"{v:>9}")
        print("  ".join(cells))


if __name__ == "__main__":
    main()
