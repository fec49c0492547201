"""Set-up cost of the water's path graph against its node count (RSV_MAX_PATH_NODES): a star-shaped coast of
n vertices (every other one reflex), clearance 2 m. Prints nodes, boundary vertices, build time and peak RSS."""

from __future__ import annotations

import math
import resource
import sys
import time

from shapely.geometry import Polygon

from rsv_engine.world.water import Water, graph_size


def star(n: int, r_out: float = 500.0, r_in: float = 420.0) -> Polygon:
    pts = [((r_out if k % 2 == 0 else r_in) * math.cos(2 * math.pi * k / n),
            (r_out if k % 2 == 0 else r_in) * math.sin(2 * math.pi * k / n)) for k in range(n)]
    return Polygon(pts)


def main(sizes: list[int]) -> None:
    print(f"{'vertices':>8} {'nodes':>6} {'boundary':>8} {'count_ms':>8} {'build_s':>8} {'rss_MB':>7}")
    for n in sizes:
        poly = star(n)
        t0 = time.perf_counter()
        nodes, boundary = graph_size(poly, clearance_m=2.0)
        t1 = time.perf_counter()
        Water(poly, clearance_m=2.0)
        t2 = time.perf_counter()
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(f"{n:>8} {nodes:>6} {boundary:>8} {1e3 * (t1 - t0):>8.1f} {t2 - t1:>8.2f} {rss:>7.0f}")


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [100, 200, 300, 400])
