"""Intervals over test scenes: the percentile bootstrap of a ratio of sums.

Every indicator of the paper is a ratio of sums over the test set's (agent, step) entries
(RMSE the square root of one): sum of squared errors / count, sum of NLL / count, ... The
bootstrap resamples whole **scenes** with replacement (the entries of one scene are not
independent), recomputes the ratio on each resample and takes the percentiles of the
resampled values: the ``level`` interval of the indicator over scenes.
"""

from __future__ import annotations

from collections.abc import Sequence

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
    values = _resampled_ratios([sums], counts, resamples, seed, level)[0]
    if sqrt:
        values = np.sqrt(values)
    return _percentiles(values, level)


def bootstrap_difference_interval(
    sums_a: np.ndarray | Sequence[np.ndarray],
    sums_b: np.ndarray | Sequence[np.ndarray],
    counts: np.ndarray,
    *,
    level: float = 0.95,
    resamples: int = 1000,
    seed: int = 0,
    sqrt: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """The paired percentile interval, over scenes, of ``mean_k f(a_k) - mean_k f(b_k)``,
    ``f(s) = sum(s) / sum(counts)`` (its square root with ``sqrt``).

    ``sums_a`` and ``sums_b`` are one ``(S, H)`` array each, or one per seed of each model
    (the mean over seeds of each seed's indicator, as an ablation reports it), all scored on
    the same scenes with the same ``counts``; every resample draws the same scenes for all.

    Returns ``(low, high)``, each ``(H,)``: an interval that excludes 0 says the difference
    is larger than the test scenes' own spread.
    """
    runs_a = [sums_a] if isinstance(sums_a, np.ndarray) else list(sums_a)
    runs_b = [sums_b] if isinstance(sums_b, np.ndarray) else list(sums_b)
    ratios = _resampled_ratios([*runs_a, *runs_b], counts, resamples, seed, level)
    if sqrt:
        ratios = [np.sqrt(r) for r in ratios]
    a = np.mean(ratios[: len(runs_a)], axis=0)
    b = np.mean(ratios[len(runs_a) :], axis=0)
    return _percentiles(a - b, level)


def _resampled_ratios(
    sums: list[np.ndarray],
    counts: np.ndarray,
    resamples: int,
    seed: int,
    level: float = 0.95,
) -> list[np.ndarray]:
    """For each of ``sums`` (each ``(S, H)``), ``(resamples, H)`` ratios of the resampled sums
    to the resampled counts; every array sees the same resampled scenes."""
    counts = np.asarray(counts, dtype=np.float64)
    arrays = [np.asarray(s, dtype=np.float64) for s in sums]
    if counts.ndim != 2 or any(s.shape != counts.shape for s in arrays):
        shapes = ", ".join(str(s.shape) for s in (*arrays, counts))
        raise ValueError(f"sums and counts: expected (S, H) arrays of one shape, got {shapes}")
    if not 0 < level < 1:
        raise ValueError(f"level: expected a coverage in (0, 1), got {level}")
    if resamples < 1:
        raise ValueError(f"resamples: expected >= 1, got {resamples}")
    S, H = counts.shape
    if S == 0:
        return [np.full((1, H), np.nan) for _ in arrays]
    rng = np.random.default_rng(seed)
    stacked = np.concatenate([*arrays, counts], axis=1)  # (S, (n + 1) H): one product for all
    totals = np.empty((resamples, stacked.shape[1]))
    for start in range(0, resamples, CHUNK):
        n = min(CHUNK, resamples - start)
        draws = rng.integers(0, S, size=(n, S))
        weights = np.stack([np.bincount(row, minlength=S) for row in draws]).astype(np.float64)
        totals[start : start + n] = weights @ stacked
    with np.errstate(invalid="ignore", divide="ignore"):
        return [totals[:, i * H : (i + 1) * H] / totals[:, -H:] for i in range(len(arrays))]


def _percentiles(values: np.ndarray, level: float) -> tuple[np.ndarray, np.ndarray]:
    tail = (1.0 - level) / 2.0 * 100.0
    with np.errstate(invalid="ignore"):
        low, high = np.nanpercentile(values, [tail, 100.0 - tail], axis=0)
    return low, high
