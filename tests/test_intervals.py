"""Seed intervals against scipy's t interval and a hand-worked case."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from sammp_ext.metrics.intervals import seed_interval


def test_matches_scipy_t_interval() -> None:
    values = [2.1, 2.5, 1.9, 2.4]
    got = seed_interval(values, 0.95)
    sem = stats.sem(values)
    low, high = stats.t.interval(0.95, len(values) - 1, loc=np.mean(values), scale=sem)
    assert (got.low, got.high) == pytest.approx((low, high))
    assert got.mean == pytest.approx(2.225) and got.n == 4


def test_hand_worked_three_seeds() -> None:
    # mean 2, s = 1, t(0.975, 2) = 4.3027: half-width 4.3027 / sqrt(3) = 2.4841
    got = seed_interval([1.0, 2.0, 3.0])
    assert got.half_width == pytest.approx(2.4841, abs=1e-4)
    assert got.format() == "2.00 ± 2.48"
    assert got.below(4.5) and not got.below(4.4)


def test_one_seed_has_no_interval() -> None:
    got = seed_interval([3.0])
    assert got.mean == 3.0 and math.isnan(got.low) and got.format() == "3.00"
    assert not got.below(100.0)  # no interval, no significance


@pytest.mark.parametrize(("values", "level"), [([], 0.95), ([1.0, 2.0], 1.0)])
def test_bad_input(values: list[float], level: float) -> None:
    with pytest.raises(ValueError, match="seed_interval"):
        seed_interval(values, level)
