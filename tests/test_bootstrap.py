"""Scene-bootstrap intervals against scipy.stats.bootstrap and closed-form properties."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from sammp_ext.metrics.bootstrap import bootstrap_difference_interval, bootstrap_ratio_interval


def test_matches_scipy_percentile_bootstrap_of_the_ratio() -> None:
    rng = np.random.default_rng(1)
    counts = rng.integers(1, 6, size=(400, 1)).astype(float)
    sums = counts * rng.normal(2.0, 1.0, size=(400, 1))
    low, high = bootstrap_ratio_interval(sums, counts, resamples=4000, seed=3)
    ref = stats.bootstrap(
        (sums[:, 0], counts[:, 0]),
        lambda a, b, axis=-1: a.sum(axis=axis) / b.sum(axis=axis),
        paired=True,
        vectorized=True,
        n_resamples=4000,
        method="percentile",
        random_state=5,
    ).confidence_interval
    # two Monte Carlo estimates of the same percentiles
    width = ref.high - ref.low
    assert low[0] == pytest.approx(ref.low, abs=0.05 * width)
    assert high[0] == pytest.approx(ref.high, abs=0.05 * width)


def test_the_interval_holds_the_estimate_and_shrinks_with_more_scenes() -> None:
    rng = np.random.default_rng(0)

    def width(n: int) -> float:
        counts = np.ones((n, 2))
        sums = rng.normal(1.0, 1.0, size=(n, 2))
        low, high = bootstrap_ratio_interval(sums, counts, resamples=500)
        estimate = sums.sum(axis=0) / counts.sum(axis=0)
        assert np.all(low <= estimate) and np.all(estimate <= high)
        return float(np.mean(high - low))

    small, large = width(100), width(10_000)
    # the standard error goes as 1 / sqrt(n): 100 x the scenes, about a tenth of the width
    assert large == pytest.approx(small / 10, rel=0.3)


def test_identical_scenes_give_a_point_and_sqrt_is_applied() -> None:
    sums = np.full((50, 3), 4.0)
    counts = np.full((50, 3), 2.0)
    low, high = bootstrap_ratio_interval(sums, counts, resamples=50, sqrt=True)
    np.testing.assert_allclose(low, np.sqrt(2.0))
    np.testing.assert_allclose(high, np.sqrt(2.0))


def test_deterministic_for_a_seed_and_bad_input_refused() -> None:
    sums, counts = np.arange(20.0).reshape(10, 2), np.ones((10, 2))
    a = bootstrap_ratio_interval(sums, counts, resamples=100, seed=7)
    b = bootstrap_ratio_interval(sums, counts, resamples=100, seed=7)
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="level"):
        bootstrap_ratio_interval(sums, counts, level=1.5)
    with pytest.raises(ValueError, match=r"\(S, H\)"):
        bootstrap_ratio_interval(sums[:, 0], counts[:, 0])


def test_paired_difference_matches_scipy_and_pairing_narrows_it() -> None:
    """Two models scored on the same scenes: scipy's paired percentile bootstrap of the
    difference of the square-rooted ratios is the oracle; a shared per-scene difficulty
    cancels in the paired difference, so its interval is far narrower than the two models'
    own intervals."""
    rng = np.random.default_rng(2)
    counts = rng.integers(1, 6, size=(500, 1)).astype(float)
    hard = rng.gamma(2.0, 2.0, size=(500, 1))  # a scene's difficulty, shared by both models
    sums_a = counts * (hard + rng.normal(0.3, 0.2, size=(500, 1))) ** 2
    sums_b = counts * hard**2
    low, high = bootstrap_difference_interval(sums_a, sums_b, counts, resamples=4000, sqrt=True)
    ref = stats.bootstrap(
        (sums_a[:, 0], sums_b[:, 0], counts[:, 0]),
        lambda a, b, c, axis=-1: (
            np.sqrt(a.sum(axis=axis) / c.sum(axis=axis))
            - np.sqrt(b.sum(axis=axis) / c.sum(axis=axis))
        ),
        paired=True,
        vectorized=True,
        n_resamples=4000,
        method="percentile",
        random_state=5,
    ).confidence_interval
    width = ref.high - ref.low
    assert low[0] == pytest.approx(ref.low, abs=0.05 * width)
    assert high[0] == pytest.approx(ref.high, abs=0.05 * width)
    assert low[0] > 0  # model a is worse on every scene
    own_low, own_high = bootstrap_ratio_interval(sums_b, counts, resamples=4000, sqrt=True)
    assert high[0] - low[0] < 0.5 * (own_high[0] - own_low[0])


def test_per_seed_form_is_the_difference_of_seed_means_against_scipy() -> None:
    """Two seeds per model: each resample recomputes each seed's RMSE, averages the seeds and
    takes the difference; scipy's paired bootstrap of that statistic is the oracle."""
    rng = np.random.default_rng(4)
    counts = rng.integers(1, 4, size=(300, 1)).astype(float)
    hard = rng.gamma(2.0, 1.5, size=(300, 1))
    runs = [counts * (hard + rng.normal(m, 0.3, size=(300, 1))) ** 2 for m in (0.4, 0.5, 0.0, 0.1)]
    low, high = bootstrap_difference_interval(runs[:2], runs[2:], counts, resamples=4000, sqrt=True)

    def statistic(a1, a2, b1, b2, c, axis=-1):
        f = [np.sqrt(x.sum(axis=axis) / c.sum(axis=axis)) for x in (a1, a2, b1, b2)]
        return (f[0] + f[1]) / 2 - (f[2] + f[3]) / 2

    data = (*(r[:, 0] for r in runs), counts[:, 0])
    ref = stats.bootstrap(data, statistic, paired=True, vectorized=True, n_resamples=4000,
                          method="percentile", random_state=1).confidence_interval  # fmt: skip
    width = ref.high - ref.low
    assert low[0] == pytest.approx(ref.low, abs=0.05 * width)
    assert high[0] == pytest.approx(ref.high, abs=0.05 * width)
    point = statistic(*(d[:, None] for d in data), axis=0)[0]
    assert low[0] < point < high[0]
