"""Real waters: the cost of paths + keep-in/keep-apart barriers, the archipelago's real-time factor, QP solves;
and navigation at chart scale (`--nav`: set-up, memory, fleet queries and path accuracy on seeded coasts).

Run alone (`.venv/bin/python benchmarks/water_bench.py [--quick]`) or as the last section of engine_bench.py.
The overhead is the wall time spent in the water-specific parts of the step (guidance refresh: paths,
geodesic anchors, constraint planning; the per-step keep-in/keep-apart rows and solves; the separation and
violation monitors) relative to the rest of the step, measured in the same run: on the paper preset
(convex, no extra constraint active) it is what the feature costs a run that does not need it.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import resource  # noqa: E402
import tracemalloc  # noqa: E402

import numpy as np  # noqa: E402
import shapely  # noqa: E402

from rsv_engine.mission.presets import get_preset  # noqa: E402
from rsv_engine.sim.simulation import Simulation  # noqa: E402
from rsv_engine.world.navigation import warm_up  # noqa: E402
from rsv_engine.world.synthetic import coast_water, reference_lengths  # noqa: E402
from rsv_engine.world.water import Water  # noqa: E402


def _timed(obj: Any, name: str, acc: list[float]) -> None:
    fn: Callable[..., Any] = getattr(obj, name)

    def wrapper(*a: Any, **k: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return fn(*a, **k)
        finally:
            acc[0] += time.perf_counter() - t0

    setattr(obj, name, wrapper)


def measure(name: str, sim_s: float, *, reference_routes: bool = False) -> dict[str, float | str]:
    """One run of a preset: real-time factor, the water-specific parts' share of the wall time, and the CPU
    spent in Water.route per simulated second. `reference_routes`: routes goal by goal in Python
    (Water._route_reference, what route was before its fleet kernel), for a before / after in one run."""
    sim = Simulation(get_preset(name).model_copy(update={"duration_s": sim_s}))
    if not sim.water.convex:
        assert sim.water.mesh is not None  # set-up (triangulation), not part of the steps
    acc = [0.0]
    for attr in ("_refresh_guidance", "_safety_alerts", "_record_violations"):
        _timed(sim, attr, acc)
    for attr in ("rows", "solve"):
        _timed(sim.safety, attr, acc)
    route_cpu = [0.0]
    fn = sim.water._route_reference if reference_routes else sim.water.route

    def route(*a: Any, **k: Any) -> Any:
        c0 = time.process_time()
        try:
            return fn(*a, **k)
        finally:
            route_cpu[0] += time.process_time() - c0

    sim.water.route = route  # type: ignore[method-assign]
    t0, c0 = time.perf_counter(), time.process_time()
    sim.run()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    steps = max(sim.step_index, 1)
    return {"case": name + (" (ref routes)" if reference_routes else ""), "n": sim.n, "sim_s": sim_s,
            "rtf": sim_s / wall, "cpu_rtf": sim_s / cpu, "overhead_pct": 100.0 * acc[0] / max(wall - acc[0], 1e-9),
            "route_ms": 1e3 * route_cpu[0] / sim_s, "qp_per_step": sim.safety.qp_solves / steps}


def _warm_reference() -> None:
    """Compile (or load) the reference route's own kernel (make install leaves it out) before any timing."""
    water = Water(shapely.Polygon([(0, 0), (60, 0), (60, 40), (0, 40)], [[(25, 10), (35, 10), (35, 30), (25, 30)]]),
                  clearance_m=2.0)
    p, g = np.array([[10.0, 20.0], [12.0, 5.0]]), np.array([[50.0, 20.0], [50.0, 20.0]])
    for _ in range(3):
        water._route_reference(p, g)


def water_table(quick: bool = False, reference: bool = True) -> list[dict[str, float | str]]:
    warm_up()  # the navigation kernels loaded once, before any timing
    if reference:
        _warm_reference()
    rows = [measure("paper", 30.0 if quick else 100.0)]
    for name, sim_s in (("harbour", 20.0 if quick else 60.0), ("archipelago", 10.0 if quick else 60.0)):
        rows.append(measure(name, sim_s))
        if reference:
            rows.append(measure(name, sim_s, reference_routes=True))
    return rows


def print_table(rows: list[dict[str, float | str]]) -> None:
    print("real waters (paths + keep-in/keep-apart barriers; overhead: their share of the wall time against the "
          "rest of the step; route: CPU ms in Water.route per simulated second; ref routes: the goal-by-goal "
          "Python reference instead of the fleet kernel, same run):")
    print(f"{'case':26s} {'N':>4s} {'sim s':>6s} {'real-time x':>12s} {'cpu x':>7s} {'overhead %':>11s} "
          f"{'route ms/s':>11s} {'QP solves/step':>15s}")
    for r in rows:
        print(f"{r['case']!s:26s} {r['n']:4d} {r['sim_s']:6.1f} {r['rtf']:12.1f} {r['cpu_rtf']:7.1f} "
              f"{r['overhead_pct']:11.1f} {r['route_ms']:11.2f} {r['qp_per_step']:15.3f}")


def _inside(w: Water, rng: np.random.Generator, k: int) -> np.ndarray:
    lo, hi = np.array(w.nav.bounds[:2]), np.array(w.nav.bounds[2:])
    out = np.zeros((0, 2))
    while len(out) < k:
        q = rng.uniform(lo, hi, (8 * k, 2))
        out = np.vstack([out, q[w.in_nav(q)]])
    return out[:k]


def nav_setup_row(n_vertices: int, n_islands: int, size_m: float, n_boats: int = 50, seed: int = 0
                  ) -> dict[str, float | str]:
    """Set-up of a Water on a seeded coast (wall, CPU, tracemalloc peak) and fleet route queries: the first
    (point-to-point searches), the second (each dock's distance field built), then hot queries with the
    boats moved 5 cm per call (a 10 Hz re-plan at 0.5 m/s), boats homing on 3 docks. Query times are CPU
    time of this process (time.process_time): on a shared machine wall time mostly measures the queue."""
    region = coast_water(seed, n_islands=n_islands, n_vertices=n_vertices, size_m=size_m)
    tracemalloc.start()
    t0, c0 = time.perf_counter(), time.process_time()
    w = Water(region, clearance_m=2.0)
    assert w.mesh is not None  # built at first use: part of the set-up here
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    rng = np.random.default_rng(seed + 1)
    p = _inside(w, rng, n_boats)
    docks = _inside(w, rng, 3)
    home = docks[np.arange(n_boats) % 3]
    t0 = time.process_time()
    r = w.route(p, home, with_paths=True)
    cold = time.process_time() - t0
    t0 = time.process_time()
    w.route(p, home, with_paths=True)
    fields = time.process_time() - t0
    # the same queries through the goal-by-goal Python reference, on a Water of its own, interleaved
    ref = Water(region, clearance_m=2.0)
    assert ref.mesh is not None
    ref._route_reference(p, home, with_paths=True)
    ref._route_reference(p, home, with_paths=True)
    hot, hot_ref = [], []
    step = rng.normal(size=(n_boats, 2))
    step *= 0.05 / np.hypot(*step.T)[:, None]
    # in blocks of 10 queries (each block's queries back to back, as a run makes them), alternating
    for k0 in range(1, 61, 10):
        for k in range(k0, k0 + 10):
            t0 = time.process_time()
            w.route(p + k * step, home, with_paths=True)
            hot.append(time.process_time() - t0)
        for k in range(k0, k0 + 10):
            t0 = time.process_time()
            ref._route_reference(p + k * step, home, with_paths=True)
            hot_ref.append(time.process_time() - t0)
    return {"case": f"{shapely.get_num_coordinates(region)} v / {len(region.interiors)} isl", "setup_s": wall,
            "setup_cpu_s": cpu, "peak_mb": peak / 1e6, "tri": len(w.mesh.T) if w.mesh else 0,
            "cold_ms": 1e3 * cold, "fields_ms": 1e3 * fields, "hot_ms": 1e3 * float(np.median(hot)),
            "hot_p90_ms": 1e3 * float(np.percentile(hot, 90)), "ref_ms": 1e3 * float(np.median(hot_ref)),
            "bent": int((~r.direct).sum())}


def nav_accuracy_row(seed: int, n_vertices: int = 150, n_islands: int = 8, pairs: int = 40
                     ) -> dict[str, float | str]:
    """Route lengths against the exact shortest (the O(n^3) pairwise visibility graph in the same shrunk
    water): the mesh search alone, and the routes with their bends pushed PATH_MARGIN_M off the corners."""
    region = coast_water(seed, n_islands=n_islands, n_vertices=n_vertices, size_m=300.0, min_gap_m=8.0)
    w = Water(region, clearance_m=2.0)
    rng = np.random.default_rng(seed)
    p, g = _inside(w, rng, pairs), _inside(w, rng, pairs)
    t0 = time.perf_counter()
    exact = reference_lengths(w.nav, p, g)
    ref_s = time.perf_counter() - t0
    assert w.mesh is not None
    tp, pn = w.mesh.locate(p)
    tg, gn = w.mesh.locate(g)
    seen = w.mesh.segments_free(tp, pn, tg, gn)
    mesh_len = np.where(seen, np.hypot(*(p - g).T), w.mesh.shortest(tp, pn, tg, gn)[0])
    route_len = w.route(p, g).length_m
    fin = np.isfinite(exact) & (exact > 0)
    mesh_r, route_r = mesh_len[fin] / exact[fin], route_len[fin] / exact[fin]
    return {"case": f"seed {seed}: {shapely.get_num_coordinates(w.nav)} shrunk v", "ref_s": ref_s,
            "mesh_max": float(mesh_r.max()), "mesh_min": float(mesh_r.min()), "route_max": float(route_r.max()),
            "route_mean": float(route_r.mean()), "bent": int((~seen[fin]).sum())}


def print_nav(setup: list[dict[str, float | str]], acc: list[dict[str, float | str]]) -> None:
    print("navigation at chart scale (N = 50 boats homing on 3 docks; clearance 2 m; set-up wall and CPU s, "
          "queries CPU ms; hot: median of 60 queries, boats moved 5 cm each; ref: the same queries goal by goal "
          "in Python, Water._route_reference, in alternating blocks of 10):")
    print(f"{'coast':18s} {'tri':>6s} {'set-up s':>9s} {'cpu s':>6s} {'peak MB':>8s} {'1st ms':>8s} "
          f"{'2nd ms':>8s} {'hot ms':>7s} {'p90 ms':>7s} {'ref ms':>7s} {'ratio':>6s} {'bent':>5s}")
    for r in setup:
        print(f"{r['case']!s:18s} {r['tri']:6d} {r['setup_s']:9.3f} {r['setup_cpu_s']:6.3f} {r['peak_mb']:8.1f} "
              f"{r['cold_ms']:8.1f} {r['fields_ms']:8.1f} {r['hot_ms']:7.3f} {r['hot_p90_ms']:7.3f} {r['ref_ms']:7.3f} "
              f"{r['ref_ms'] / max(r['hot_ms'], 1e-9):6.1f} {r['bent']:5d}")
    print(f"process max RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3:.0f} MB")
    print("path length / exact shortest (pairwise visibility graph, same shrunk water):")
    print(f"{'water':26s} {'ref s':>6s} {'mesh min':>9s} {'mesh max':>9s} {'route mean':>11s} {'route max':>10s} "
          f"{'bent':>5s}")
    for r in acc:
        print(f"{r['case']!s:26s} {r['ref_s']:6.1f} {r['mesh_min']:9.6f} {r['mesh_max']:9.6f} {r['route_mean']:11.5f} "
              f"{r['route_max']:10.5f} {r['bent']:5d}")


def nav_table(quick: bool = False) -> tuple[list[dict[str, float | str]], list[dict[str, float | str]]]:
    warm_up()
    _warm_reference()
    sizes = [(1000, 40, 900.0), (5000, 200, 2000.0)] if quick else [(1000, 40, 900.0), (5000, 200, 2000.0),
                                                                   (10000, 400, 2800.0)]
    return ([nav_setup_row(*s) for s in sizes], [nav_accuracy_row(seed) for seed in range(2 if quick else 4)])


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--nav", action="store_true", help="only the chart-scale navigation tables")
    args = ap.parse_args()
    if not args.nav:
        print_table(water_table(args.quick))
    print_nav(*nav_table(args.quick))
