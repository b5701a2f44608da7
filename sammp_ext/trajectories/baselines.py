"""Baselines that chain components, one trajectory per component (M per agent).

- ``index``: component k at every step is trajectory k (what a decoder whose indices are
  tied over time gives; meaningless when the order is arbitrary);
- ``greedy``: at each step, repeatedly link the closest pair of remaining means, after
  removing the mixture mean's displacement (the common motion);
- ``hungarian``: at each step, the minimum-cost one-to-one matching
  (``scipy.optimize.linear_sum_assignment``) on the W2^2 cost between components.

A chain's probability is the weight of its component at the last step (they sum to 1), as
for the OT trajectories. Results are ``TrajectoryBatch`` objects, comparable one to one.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from scipy.optimize import linear_sum_assignment

from sammp_ext.trajectories.gaussians import full2, pairwise_w2_squared
from sammp_ext.trajectories.mixture import Mixtures, validate_mixtures
from sammp_ext.trajectories.tracking import TrajectoryBatch

Baseline = Literal["index", "greedy", "hungarian"]
BASELINES: tuple[Baseline, ...] = ("index", "greedy", "hungarian")


def _greedy(cost: np.ndarray) -> np.ndarray:
    """Greedy matchings of B square problems (B, M, M) -> successor of each row (B, M)."""
    bsz, m, _ = cost.shape
    work = cost.reshape(bsz, m * m).copy()
    succ = np.empty((bsz, m), dtype=np.intp)
    rows = np.arange(bsz)
    for _ in range(m):
        i, j = np.divmod(np.argmin(work, axis=1), m)
        succ[rows, i] = j
        work.reshape(bsz, m, m)[rows, i, :] = np.inf
        work.reshape(bsz, m, m)[rows, :, j] = np.inf
    return succ


def _hungarian(cost: np.ndarray) -> np.ndarray:
    succ = np.empty(cost.shape[:2], dtype=np.intp)
    for b, c in enumerate(cost):
        rows, cols = linear_sum_assignment(c)
        succ[b, rows] = cols
    return succ


def _successors(mx: Mixtures, method: Baseline) -> np.ndarray:
    """(N, T-1, M): the component at t+1 that follows component m at t."""
    n, t, m = mx.shape
    if method == "index":
        return np.broadcast_to(np.arange(m), (n, t - 1, m))
    if method == "greedy":
        # compensate the common motion (the mixture mean's step), else a step longer than
        # the spacing of the components pairs every mean with a neighbour's successor
        centre = np.einsum("ntm,ntmi->nti", mx.weights, mx.means)
        shift = np.diff(centre, axis=1)[:, :, None, None, :]
        diff = mx.means[:, 1:, None, :, :] - mx.means[:, :-1, :, None, :] - shift
        cost = (diff**2).sum(-1)
        return _greedy(cost.reshape(-1, m, m)).reshape(n, t - 1, m)
    if method == "hungarian":
        cost = pairwise_w2_squared(mx.means, mx.covs)
        return _hungarian(cost.reshape(-1, m, m)).reshape(n, t - 1, m)
    raise ValueError(f"unknown baseline {method!r}; expected one of {BASELINES}")


def track_baseline(
    mixtures: np.ndarray, method: Baseline, weight_tol: float = 1e-4, min_weight: float = 0.0
) -> TrajectoryBatch:
    """M chained trajectories per agent from mixtures ``(N, T, M, 6)``; with ``min_weight``,
    the components below it are pruned first (``prune_weights``) and the chains that end
    on a pruned component (probability 0) are left out."""
    mx = validate_mixtures(mixtures, weight_tol).pruned(min_weight)
    n, t, m = mx.shape
    succ = _successors(mx, method)
    chain = np.empty((n, t, m), dtype=np.intp)  # component of chain k at step t
    chain[:, 0] = np.arange(m)
    for s in range(t - 1):
        chain[:, s + 1] = np.take_along_axis(succ[:, s], chain[:, s], axis=1)
    rows = np.arange(n)[:, None, None]
    steps = np.arange(t)[None, :, None]
    prob = np.take_along_axis(mx.weights[:, -1], chain[:, -1], axis=1)  # (N, M)
    order = np.argsort(-prob, axis=1, kind="stable")
    chain = np.take_along_axis(chain, order[:, None, :], axis=2)
    prob = np.take_along_axis(prob, order, axis=1)
    pos = mx.means[rows, steps, chain]  # (N, T, M, 2)
    cov = mx.covs[rows, steps, chain]
    comp = chain.transpose(0, 2, 1).reshape(n * m, t)
    keep = prob.reshape(-1) > 0 if min_weight > 0 else slice(None)
    return TrajectoryBatch(
        agent=np.repeat(np.arange(n), m)[keep],
        probability=prob.reshape(-1)[keep],
        positions=pos.transpose(0, 2, 1, 3).reshape(n * m, t, 2)[keep],
        covariances=full2(cov.transpose(0, 2, 1, 3).reshape(n * m, t, 3))[keep],
        components=comp[keep],
        members=(comp[:, :, None] == np.arange(m))[keep],
        n_agents=n,
    )
