"""The batched network simplex against scipy's linprog (HiGHS) and POT's ot.emd."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog

from sammp_ext.trajectories.emd import emd_batch, emd_loop


def linprog_ot(a: np.ndarray, b: np.ndarray, cost: np.ndarray) -> tuple[float, np.ndarray]:
    m, n = cost.shape
    rows = np.kron(np.eye(m), np.ones(n))
    cols = np.kron(np.ones(m), np.eye(n))
    res = linprog(
        cost.ravel(),
        A_eq=np.vstack([rows, cols]),
        b_eq=np.concatenate([a, b]),
        bounds=(0, None),
        method="highs",
    )
    assert res.status == 0
    return float(res.fun), res.x.reshape(m, n)


def is_unique(a, b, cost, plan, rng, trials=8) -> bool:
    """The optimum is unique (numerically) if tilting the cost by a small random amount
    does not move the plan: every tilted optimum stays within 1e-6 of the plan."""
    for _ in range(trials):
        _, other = linprog_ot(a, b, cost + 1e-7 * rng.normal(size=cost.shape))
        if np.abs(other - plan).max() > 1e-5:
            return False
    return True


def check_feasible(a, b, plans):
    np.testing.assert_allclose(plans.sum(axis=2), a, atol=1e-12)
    np.testing.assert_allclose(plans.sum(axis=1), b, atol=1e-12)
    assert plans.min() >= 0.0


@pytest.mark.slow
@pytest.mark.parametrize("shape", [(6, 6), (3, 5), (5, 2), (1, 4), (4, 1), (8, 7)])
def test_cost_equals_linprog_on_random_problems(shape):
    rng = np.random.default_rng(sum(shape))
    m, n = shape
    bsz = 60
    a = rng.dirichlet(np.ones(m), bsz)
    b = rng.dirichlet(np.ones(n), bsz)
    cost = rng.uniform(0, 10, (bsz, m, n))
    plans, values, stats = emd_batch(a, b, cost)
    check_feasible(a, b, plans)
    assert stats.fallbacks == 0
    unique_checked = 0
    for k in range(bsz):
        want, ref = linprog_ot(a[k], b[k], cost[k])
        assert values[k] == pytest.approx(want, abs=1e-9)
        if k < 10 and is_unique(a[k], b[k], cost[k], ref, rng):
            np.testing.assert_allclose(plans[k], ref, atol=1e-7)
            unique_checked += 1
    assert unique_checked >= 5  # continuous random costs almost surely have a unique optimum


def test_degenerate_problems_equal_pot():
    """Uniform weights with integer costs: many ties and degenerate pivots."""
    rng = np.random.default_rng(7)
    bsz, m = 500, 6
    a = np.full((bsz, m), 1 / m)
    b = np.full((bsz, m), 1 / m)
    cost = rng.integers(0, 3, (bsz, m, m)).astype(float)
    plans, values, stats = emd_batch(a, b, cost)
    _, ref = emd_loop(a, b, cost)
    check_feasible(a, b, plans)
    np.testing.assert_allclose(values, ref, atol=1e-9)
    assert stats.fallbacks == 0


def test_zero_weights_and_translated_costs():
    """Zero masses are allowed; adding row/column constants changes the cost, not the plan."""
    rng = np.random.default_rng(8)
    bsz, m = 200, 6
    a = rng.dirichlet(np.ones(m), bsz) * (rng.random((bsz, m)) > 0.3)
    a[:, 0] += 1e-3
    a /= a.sum(axis=1, keepdims=True)
    b = rng.dirichlet(np.ones(m), bsz)
    cost = rng.uniform(0, 1, (bsz, m, m))
    plans, values, _ = emd_batch(a, b, cost)
    check_feasible(a, b, plans)
    np.testing.assert_allclose(values, emd_loop(a, b, cost)[1], atol=1e-9)
    shift_r, shift_c = rng.uniform(-50, 50, (2, bsz, m))
    shifted = cost + shift_r[:, :, None] + shift_c[:, None, :]
    _, values2, _ = emd_batch(a, b, shifted)
    offset = (a * shift_r).sum(1) + (b * shift_c).sum(1)
    np.testing.assert_allclose(values2, values + offset, atol=1e-9)


def test_bland_rule_and_fallback_are_exact():
    rng = np.random.default_rng(9)
    bsz, m = 100, 6
    a = rng.dirichlet(np.ones(m), bsz)
    b = rng.dirichlet(np.ones(m), bsz)
    cost = rng.uniform(0, 1, (bsz, m, m))
    ref = emd_loop(a, b, cost)[1]
    _, v_bland, _ = emd_batch(a, b, cost, bland_after=0)
    np.testing.assert_allclose(v_bland, ref, atol=1e-9)
    plans, v_fb, stats = emd_batch(a, b, cost, max_iter=0)
    np.testing.assert_allclose(v_fb, ref, atol=1e-9)
    assert 0 < stats.fallbacks <= bsz  # every non-optimal start went to ot.emd
    check_feasible(a, b, plans)


def test_chunks_give_the_same_result():
    rng = np.random.default_rng(10)
    a = rng.dirichlet(np.ones(6), 300)
    b = rng.dirichlet(np.ones(6), 300)
    cost = rng.uniform(0, 1, (300, 6, 6))
    p1, v1, _ = emd_batch(a, b, cost, chunk=7)
    p2, v2, _ = emd_batch(a, b, cost)
    np.testing.assert_array_equal(p1, p2)
    np.testing.assert_array_equal(v1, v2)


def test_empty_batch_and_bad_shapes():
    plans, values, _ = emd_batch(np.zeros((0, 3)), np.zeros((0, 4)), np.zeros((0, 3, 4)))
    assert plans.shape == (0, 3, 4) and values.shape == (0,)
    with pytest.raises(ValueError, match="do not match"):
        emd_batch(np.ones((2, 3)), np.ones((2, 3)), np.ones((2, 3, 4)))
