"""Intervals over test scenes: the percentile bootstrap of a ratio of sums.

Every indicator of the paper is a ratio of sums over the test set's (agent, step) entries
(RMSE the square root of one): sum of squared errors / count, sum of NLL / count, ... The
bootstrap resamples whole **scenes** with replacement (the entries of one scene are not
independent), recomputes the ratio on each resample and takes the percentiles of the
resampled values: the ``level`` interval of the indicator over scenes.
"""

from __future__ import annotations

import numpy as np

CHUNK = 64  # resamples drawn at a time: a (CHUNK, S) weight matrix


def bootstrap_ratio_interval(
    sums: np.ndarray,
    counts: np.ndarray,
    *,
    level: float = 0.95,
    resamples: int = 1000,
    seed: int = 0,
    sqrt: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """The percentile interval of ``sum(sums) / sum(counts)`` over scenes.

    Args:
        sums: ``(S, H)`` per scene and horizon, the sum of the indicator's entries.
        counts: ``(S, H)`` the number of entries behind each sum.
        level: the interval's coverage in (0, 1).
        resamples: bootstrap resamples (each draws S scenes with replacement).
        seed: of the resampling (the interval is a function of the data and the seed).
        sqrt: report the square root of the ratio (RMSE from squared errors).

    Returns:
        ``(low, high)``, each ``(H,)``; NaN where no resample has an entry.
    """
    sums = np.asarray(sums, dtype=np.float64)
    counts = np.asarray(counts, dtype=np.float64)
    if sums.ndim != 2 or sums.shape != counts.shape:
        raise ValueError(
            f"sums and counts: expected two (S, H) arrays, got {sums.shape}, {counts.shape}"
        )
    if not 0 < level < 1:
        raise ValueError(f"level: expected a coverage in (0, 1), got {level}")
    if resamples < 1:
        raise ValueError(f"resamples: expected >= 1, got {resamples}")
    S, H = sums.shape
    if S == 0:
        nan = np.full(H, np.nan)
        return nan, nan.copy()
    rng = np.random.default_rng(seed)
    stacked = np.concatenate([sums, counts], axis=1)  # (S, 2H): one product for both
    values = np.empty((resamples, H))
    for start in range(0, resamples, CHUNK):
        n = min(CHUNK, resamples - start)
        draws = rng.integers(0, S, size=(n, S))
        weights = np.stack([np.bincount(row, minlength=S) for row in draws]).astype(np.float64)
        totals = weights @ stacked
        with np.errstate(invalid="ignore", divide="ignore"):
            values[start : start + n] = totals[:, :H] / totals[:, H:]
    if sqrt:
        values = np.sqrt(values)
    tail = (1.0 - level) / 2.0 * 100.0
    with np.errstate(invalid="ignore"):
        low, high = np.nanpercentile(values, [tail, 100.0 - tail], axis=0)
    return low, high
