"""Gated plans (a lexicographic LP), the heading, and the mixture Wasserstein distance."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog

from sammp_ext.trajectories.emd import emd_batch
from sammp_ext.trajectories.gaussians import w2_squared
from sammp_ext.trajectories.plan import gate, gated_cost, mixture_w2_squared, typical_step


def lp(a, b, c, extra_eq=None):
    m, n = c.shape
    rows = np.kron(np.eye(m), np.ones(n))
    cols = np.kron(np.ones(m), np.eye(n))
    a_eq, b_eq = [rows, cols], [a, b]
    if extra_eq is not None:
        a_eq.append(extra_eq[0][None])
        b_eq.append([extra_eq[1]])
    res = linprog(c.ravel(), A_eq=np.vstack(a_eq), b_eq=np.concatenate(b_eq), bounds=(0, None))
    assert res.status == 0
    return res.fun


@pytest.mark.slow
def test_gated_plan_moves_the_least_gated_mass_then_is_cheapest():
    rng = np.random.default_rng(0)
    for _ in range(40):
        m = 5
        a, b = rng.dirichlet(np.ones(m)), rng.dirichlet(np.ones(m))
        cost = rng.uniform(0, 20, (m, m))
        allowed = rng.random((m, m)) < 0.5
        gated = (~allowed).astype(float)
        plan = emd_batch(a[None], b[None], gated_cost(cost, allowed)[None])[0][0]
        least = lp(a, b, gated)  # the least gated mass the weights force
        assert (plan * gated).sum() == pytest.approx(least, abs=1e-9)
        cheapest = lp(a, b, cost, extra_eq=(gated.ravel(), least))
        assert (plan * cost).sum() == pytest.approx(cheapest, abs=1e-7)


def test_heading_ignores_a_weight_swap_and_gate_blocks_the_jump():
    t_len = 25
    y = 5.0 * np.arange(t_len)
    means = np.zeros((1, t_len, 2, 2))
    means[0, :, 0, 1] = y
    means[0, :, 1, 0], means[0, :, 1, 1] = 3.7, y
    wa = np.where(np.arange(t_len) < 12, 0.9, 0.1)
    weights = np.stack([wa, 1 - wa], axis=-1)[None]
    heading, step = typical_step(means, weights)
    # the mixture mean jumps 3 m sideways at the swap; the 5-step chord still points along y
    assert np.all(heading[0, :, 1] > 0.98)
    np.testing.assert_allclose(step[0, :, 1], 5.0, atol=0.4)  # the step stays along the road
    assert np.abs(step[0, :, 0]).max() < 1.0
    ok = gate(means, heading, step, 1.5, None)
    np.testing.assert_array_equal(ok[0, 11], [[True, False], [False, True]])


def test_stopped_agent_gate_is_a_disc():
    means = np.zeros((1, 3, 2, 2))
    means[0, :, 1] = [[0.0, 1.0], [0.0, 1.0], [0.0, 1.0]]  # second component 1 m away
    weights = np.full((1, 3, 2), 0.5)
    heading, step = typical_step(means, weights)
    assert np.all(heading == 0)
    ok = gate(means, heading, step, 0.5, None)
    np.testing.assert_array_equal(ok[0, 0], [[True, False], [False, True]])


@pytest.mark.slow
def test_mixture_w2():
    rng = np.random.default_rng(1)
    means = rng.normal(size=(3, 4, 2))
    sx, sy = rng.uniform(0.2, 2, (2, 3, 4))
    covs = np.stack([sx * sx, 0.2 * sx * sy, sy * sy], -1)
    w = rng.dirichlet(np.ones(4), 3)
    perm = rng.permutation(4)
    self_dist, _ = mixture_w2_squared(means, covs, w, means[:, perm], covs[:, perm], w[:, perm])
    np.testing.assert_allclose(self_dist, 0.0, atol=1e-12)
    one, plan = mixture_w2_squared(means[:, :1], covs[:, :1], np.ones((3, 1)), means, covs, w)
    want = (w * w2_squared(means[:, :1], covs[:, :1], means, covs)).sum(-1)
    np.testing.assert_allclose(one, want, rtol=1e-12)
    np.testing.assert_allclose(plan[:, 0], w)
