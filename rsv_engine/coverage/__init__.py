"""Centroidal Voronoi partitions of the water under a density (eq. (3))."""

from rsv_engine.coverage.cvt import Partition, flat_rings, nearest_inside, partition, tabulation_ready, warm_up

__all__ = ["Partition", "flat_rings", "nearest_inside", "partition", "tabulation_ready", "warm_up"]
