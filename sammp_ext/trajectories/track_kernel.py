"""The compiled per-agent part of ``track_modes``: the modes of every step and the linking of
the final modes back through them (numba; see ``tracking.py`` for the method).

Per step, the seeds (component means, pair midpoints) climb and are merged into first modes;
with ``seed_previous`` the previous step's first modes, moved by the typical step, climb
too, and all end points are merged again into the step's modes. The seeds of a step climb
in that order, and a climb that reaches a maximum found before in the step stops there
(``mode_kernels.climb_point``). Working one agent at a time keeps everything in cache and
needs no batch-wide padding.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from sammp_ext.trajectories.mode_kernels import climb_point, merge_points, mode_fields


@njit(cache=True, nogil=True, error_model="numpy")
def track_agents(
    mean: np.ndarray,
    prec: np.ndarray,
    logc: np.ndarray,
    covs: np.ndarray,
    weights: np.ndarray,
    extra: np.ndarray,
    plan: np.ndarray,
    allowed: np.ndarray,
    step: np.ndarray,
    seed_previous: bool,
    tol: float,
    max_iter: int,
    accelerate: bool,
    hessian_rtol: float,
    merge_tol2: float,
    reach2: float,
    agent: np.ndarray,
    probability: np.ndarray,
    positions: np.ndarray,
    covariances: np.ndarray,
    components: np.ndarray,
    members: np.ndarray,
) -> int:
    """Trajectories of N agents; returns how many, written to the first rows of the outputs.

    Mixtures ``mean`` (N, T, M, 2), ``prec`` (N, T, M, 3), ``logc`` (N, T, M) (see
    ``modes.MixtureTerms``), ``covs`` (N, T, M, 3), ``weights`` (N, T, M); ``extra``
    (N, T, P, 2) more seeds of every step; ``plan``, ``allowed`` (N, T-1, M, M) and ``step``
    (N, T-1, 2) from ``plan.step_plans``; the mode search's parameters (``reach2`` is the
    shortcut of ``mode_kernels.climb_point``, squared). Outputs, at least N * M rows (a
    mode of positive mass holds a component): ``agent`` (R,), ``probability`` (R,),
    ``positions`` (R, T, 2), ``covariances`` (R, T, 2, 2), ``components`` (R, T),
    ``members`` (R, T, M).
    """
    n, t_len, m = weights.shape
    n_first = m + extra.shape[2]
    cap = 2 * n_first if seed_previous else n_first  # seeds (and so modes) of a step
    pts, resp = np.empty((cap, 2)), np.empty((cap, m))
    known = np.empty((cap, 2))
    climbed, is_mode = np.empty(cap, dtype=np.bool_), np.empty(cap, dtype=np.bool_)
    rep, slot = np.empty(cap, dtype=np.intp), np.empty(cap, dtype=np.intp)
    g0, g1, mode_resp = np.empty(m), np.empty(m), np.empty((cap, m))
    first, n_prev = np.empty((n_first, 2)), int(0)  # noqa: UP018, RUF046
    pos, mass = np.empty((t_len, cap, 2)), np.empty((t_len, cap))
    cov, dominant = np.empty((t_len, cap, 3)), np.empty((t_len, cap), dtype=np.intp)
    assign, count = np.empty((t_len, m), dtype=np.intp), np.empty(t_len, dtype=np.intp)
    between = np.empty((cap, cap))
    order, cur = np.empty(cap, dtype=np.intp), np.empty(cap, dtype=np.intp)
    path = np.empty((cap, t_len), dtype=np.intp)
    # int(0), not 0: numba would compile a callee once more for a literal 0 argument
    rows = int(0)  # noqa: UP018, RUF046
    for a in range(n):
        for t in range(t_len):
            mu, pr, lc = mean[a, t], prec[a, t], logc[a, t]
            # the component means, the extra seeds, the previous step's first modes moved by
            # the typical step; a climb may stop at a maximum found by one before it
            n_seeds = n_first + (n_prev if seed_previous and t > 0 else 0)
            n_known = int(0)  # noqa: UP018, RUF046
            for i in range(n_seeds):
                if i < m:
                    x0, x1 = mu[i, 0], mu[i, 1]
                elif i < n_first:
                    x0, x1 = extra[a, t, i - m, 0], extra[a, t, i - m, 1]
                else:
                    j = i - n_first
                    x0, x1 = first[j, 0] + step[a, t - 1, 0], first[j, 1] + step[a, t - 1, 1]
                n_known = _climb(
                    i, x0, x1, mu, pr, lc, tol, max_iter, accelerate, hessian_rtol, reach2,
                    pts, climbed, resp, known, n_known, g0, g1,
                )  # fmt: skip
            if seed_previous:  # the first modes, of the first seeds only
                for i in range(n_first):
                    is_mode[i] = climbed[i]
                n_prev = merge_points(
                    pts[:n_first], is_mode[:n_first], mu, pr, lc, merge_tol2,
                    rep[:n_first], slot[:n_first],
                )  # fmt: skip
                for i in range(n_first):
                    if slot[i] >= 0:
                        first[slot[i], 0], first[slot[i], 1] = pts[i, 0], pts[i, 1]
            for i in range(n_seeds):
                is_mode[i] = climbed[i]
            count[t] = merge_points(
                pts[:n_seeds], is_mode[:n_seeds], mu, pr, lc, merge_tol2, rep[:n_seeds],
                slot[:n_seeds],
            )  # fmt: skip
            mode_fields(
                pts[:n_seeds], is_mode[:n_seeds], resp[:n_seeds], rep[:n_seeds],
                slot[:n_seeds], count[t], mu, pr, covs[a, t], weights[a, t], pos[t], mass[t],
                cov[t], dominant[t], assign[t], mode_resp,
            )  # fmt: skip
        rows = _link(
            a, plan[a], allowed[a], step[a], pos, mass, cov, dominant, assign, count, between,
            order, cur, path, rows, agent, probability, positions, covariances, components,
            members,
        )  # fmt: skip
    return rows


@njit(cache=True, nogil=True, error_model="numpy")
def _climb(
    i: int,
    x0: float,
    x1: float,
    mean: np.ndarray,
    prec: np.ndarray,
    logc: np.ndarray,
    tol: float,
    max_iter: int,
    accelerate: bool,
    hessian_rtol: float,
    reach2: float,
    pts: np.ndarray,
    climbed: np.ndarray,
    resp: np.ndarray,
    known: np.ndarray,
    n_known: int,
    g0: np.ndarray,
    g1: np.ndarray,
) -> int:
    """Seed i of a step climbs from (x0, x1) into row i of ``pts``, ``climbed``, ``resp``;
    a maximum it converges to joins the first ``n_known`` rows of ``known``; returns their
    number."""
    pts[i, 0], pts[i, 1], converged, climbed[i], hit = climb_point(
        x0, x1, mean, prec, logc, tol, max_iter, accelerate, hessian_rtol, g0, g1, resp[i],
        known, n_known, reach2,
    )  # fmt: skip
    if climbed[i] and converged and hit < 0:
        known[n_known, 0], known[n_known, 1] = pts[i, 0], pts[i, 1]
        n_known += 1
    return n_known


@njit(cache=True, nogil=True, error_model="numpy")
def _link(
    a: int,
    plan: np.ndarray,
    allowed: np.ndarray,
    step: np.ndarray,
    pos: np.ndarray,
    mass: np.ndarray,
    cov: np.ndarray,
    dominant: np.ndarray,
    assign: np.ndarray,
    count: np.ndarray,
    between: np.ndarray,
    order: np.ndarray,
    cur: np.ndarray,
    path: np.ndarray,
    rows: int,
    agent: np.ndarray,
    probability: np.ndarray,
    positions: np.ndarray,
    covariances: np.ndarray,
    components: np.ndarray,
    members: np.ndarray,
) -> int:
    """Agent ``a``'s trajectories from its modes (per step: ``pos`` (T, K, 2) ... , the first
    ``count`` (T,) valid): one per final mode of positive mass, most probable first (ties in
    mode order), traced back through the predecessor that sends it the most allowed mass, or
    the mode nearest to it after the typical step where none arrives. Written from row
    ``rows`` on; returns the next free row."""
    t_len, m = assign.shape
    last = t_len - 1
    alive = 0
    for k in range(count[last]):
        if mass[last, k] > 0.0:
            at = alive  # insertion sort by decreasing mass, stable
            while at > 0 and mass[last, order[at - 1]] < mass[last, k]:
                order[at] = order[at - 1]
                at -= 1
            order[at] = k
            alive += 1
    for j in range(alive):
        cur[j] = path[j, last] = order[j]
    for t in range(t_len - 2, -1, -1):
        # the component plan summed into a plan between the modes of steps t and t+1
        for k in range(count[t]):
            for j in range(count[t + 1]):
                between[k, j] = 0.0
        for i in range(m):
            for j in range(m):
                if allowed[t, i, j]:
                    between[assign[t, i], assign[t + 1, j]] += plan[t, i, j]
        for j in range(alive):
            c, best = cur[j], 0
            for k in range(1, count[t]):
                if between[k, c] > between[best, c]:
                    best = k
            if between[best, c] <= 0.0:
                least = np.inf
                for k in range(count[t]):
                    dx = pos[t, k, 0] + step[t, 0] - pos[t + 1, c, 0]
                    dy = pos[t, k, 1] + step[t, 1] - pos[t + 1, c, 1]
                    if dx * dx + dy * dy < least:
                        best, least = k, dx * dx + dy * dy
            cur[j] = path[j, t] = best
    for j in range(alive):
        agent[rows] = a
        probability[rows] = mass[last, order[j]]
        for t in range(t_len):
            k = path[j, t]
            positions[rows, t, 0], positions[rows, t, 1] = pos[t, k, 0], pos[t, k, 1]
            covariances[rows, t, 0, 0] = cov[t, k, 0]
            covariances[rows, t, 0, 1] = covariances[rows, t, 1, 0] = cov[t, k, 1]
            covariances[rows, t, 1, 1] = cov[t, k, 2]
            components[rows, t] = dominant[t, k]
            for c in range(m):
                members[rows, t, c] = assign[t, c] == k
        rows += 1
    return rows
