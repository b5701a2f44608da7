"""Traffic statistics of recordings and their comparison (``sammp-ext stats``).

``traffic_stats`` computes distributions (speed, acceleration, jerk, lateral speed,
headways, scene sizes and speed variance) and scalars (lane-change rate, share of slow
rows, rows, vehicles, vehicle-km) of recordings; ``compare_stats`` compares two sets by
two-sample Kolmogorov-Smirnov distances and relative errors; ``load_recordings_for_stats``
reads a scene cache or raw data with the ``prepare`` adapters. See docs/stats.md.
"""

from sammp_ext.stats.compare import compare_stats
from sammp_ext.stats.load import load_recordings_for_stats
from sammp_ext.stats.traffic import DISTRIBUTIONS, SCALARS, TrafficStats, traffic_stats

__all__ = [
    "DISTRIBUTIONS",
    "SCALARS",
    "TrafficStats",
    "compare_stats",
    "load_recordings_for_stats",
    "traffic_stats",
]
