"""Intervals over seeds: Student's t interval of the mean of a few independent runs.

With n seeds the 95 % interval of the mean is mean +- t(0.975, n - 1) s / sqrt(n), s the
sample standard deviation; it needs n >= 2 and widens fast for few seeds (t = 4.30 at n =
3), which is the point: three seeds that disagree give an interval that says so.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats


@dataclass(frozen=True)
class SeedInterval:
    """Mean over ``n`` seeds and its ``level`` interval [low, high] (NaN for n < 2)."""

    mean: float
    low: float
    high: float
    n: int
    level: float = 0.95

    @property
    def half_width(self) -> float:
        return (self.high - self.low) / 2

    def below(self, value: float) -> bool:
        """The whole interval lies below ``value`` (significantly smaller)."""
        return self.high < value

    def format(self, digits: int = 2) -> str:
        """``mean ± half-width`` (just the mean for a single seed)."""
        if not math.isfinite(self.half_width):
            return f"{self.mean:.{digits}f}"
        return f"{self.mean:.{digits}f} ± {self.half_width:.{digits}f}"


def seed_interval(values: Sequence[float], level: float = 0.95) -> SeedInterval:
    """Student's t interval of the mean of ``values`` (one per seed, finite)."""
    array = np.asarray(values, dtype=np.float64)
    if array.ndim != 1 or len(array) == 0:
        raise ValueError(f"seed_interval: expected a non-empty 1-D sequence, got {array.shape}")
    if not 0 < level < 1:
        raise ValueError(f"seed_interval: level must be in (0, 1), got {level}")
    mean = float(array.mean())
    n = len(array)
    if n < 2:
        return SeedInterval(mean, math.nan, math.nan, n, level)
    half = float(stats.t.ppf(0.5 + level / 2, n - 1) * array.std(ddof=1) / math.sqrt(n))
    return SeedInterval(mean, mean - half, mean + half, n, level)
