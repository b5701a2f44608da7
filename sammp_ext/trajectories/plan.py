"""Transport plans between consecutive steps of mixture sequences, with an optional gate.

The plan between steps t and t+1 of one agent is the discrete optimal transport between the
component weights with the W2^2 cost between components: the mixture Wasserstein distance
of Delon & Desolneux (2020), ``MW2^2 = min_P sum_ij P_ij W2^2(G_i, G'_j)``.

The gate keeps mass from jumping across lanes when weights swap: a transport i -> j is
gated when it moves more than ``lateral`` metres sideways (across the agent's heading,
taken from the mixture mean's path), or departs by more than ``longitudinal`` metres from
the typical displacement along the heading. Gated transport costs a penalty larger than any
cost difference a basis change can make (``min(m, n)`` times the cost range), so the gated
plan is the plan that moves the least gated mass, and among those the cheapest.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numba import njit

from sammp_ext.trajectories.emd import emd_batch, emd_loop
from sammp_ext.trajectories.gaussians import pairwise_w2_squared, w2_squared

Solver = Literal["batch", "pot"]


@dataclass(frozen=True)
class StepPlans:
    """Plans of N agents over T-1 transitions of M -> M components.

    ``plan`` (N, T-1, M, M) optimal for the gated cost; ``cost`` (N, T-1, M, M) the W2^2
    cost [m^2]; ``allowed`` (N, T-1, M, M) the gate (all True without one); ``heading``
    (N, T-1, 2) unit vectors (zero without a direction) and ``step`` (N, T-1, 2) the typical
    displacement [m] (see ``typical_step``).
    """

    plan: np.ndarray
    cost: np.ndarray
    allowed: np.ndarray
    heading: np.ndarray
    step: np.ndarray


def solve(a: np.ndarray, b: np.ndarray, cost: np.ndarray, solver: Solver = "batch") -> np.ndarray:
    """Exact plans (B, m, n) of B problems with ``emd_batch`` or one ``ot.emd`` per problem."""
    if solver == "batch":
        return emd_batch(a, b, cost)[0]
    if solver == "pot":
        return emd_loop(a, b, cost)[0]
    raise ValueError(f"unknown solver {solver!r}; expected 'batch' or 'pot'")


def typical_step(
    means: np.ndarray, weights: np.ndarray, window: int = 2, min_step: float = 0.05
) -> tuple[np.ndarray, np.ndarray]:
    """Heading and typical displacement of every transition, from the mixture means.

    The heading of transition t -> t+1 is the direction of the mixture mean's chord from
    step t - window to t + 1 + window: at road speeds it is dominated by the motion along
    the road, so weights swapping between lanes barely tilt it. The typical displacement is
    the mixture mean's displacement projected on the heading. Where the chord is shorter
    than ``min_step`` per step the heading is zero (no direction). Returns (N, T-1, 2) unit
    headings (or zeros) and (N, T-1, 2) displacements [m].
    """
    n, t_len = weights.shape[:2]
    head, step = np.zeros((n, max(t_len - 1, 0), 2)), np.zeros((n, max(t_len - 1, 0), 2))
    _typical_step(
        np.ascontiguousarray(means, np.float64),
        np.ascontiguousarray(weights, np.float64),
        window,
        min_step,
        head,
        step,
    )
    return head, step


@njit(cache=True, nogil=True, error_model="numpy")
def _typical_step(
    means: np.ndarray,
    weights: np.ndarray,
    window: int,
    min_step: float,
    head: np.ndarray,
    step: np.ndarray,
) -> None:
    """``head`` and ``step`` (N, T-1, 2) of ``typical_step`` (zeros on entry)."""
    n, t_len, m = weights.shape
    centre = np.empty((t_len, 2))
    for a in range(n):
        for t in range(t_len):
            cx = cy = 0.0
            for k in range(m):
                cx += weights[a, t, k] * means[a, t, k, 0]
                cy += weights[a, t, k] * means[a, t, k, 1]
            centre[t, 0], centre[t, 1] = cx, cy
        for t in range(t_len - 1):
            lo, hi = max(t - window, 0), min(t + 1 + window, t_len - 1)
            dx, dy = centre[hi, 0] - centre[lo, 0], centre[hi, 1] - centre[lo, 1]
            length = np.sqrt(dx * dx + dy * dy)
            if length >= min_step * (hi - lo):
                hx, hy = dx / max(length, 1e-300), dy / max(length, 1e-300)
                sx, sy = centre[t + 1, 0] - centre[t, 0], centre[t + 1, 1] - centre[t, 1]
                along = sx * hx + sy * hy
                head[a, t, 0], head[a, t, 1] = hx, hy
                step[a, t, 0], step[a, t, 1] = hx * along, hy * along


def gate(
    means: np.ndarray,
    heading: np.ndarray,
    step: np.ndarray,
    lateral: float | None,
    longitudinal: float | None,
) -> np.ndarray:
    """Allowed transports (N, T-1, M, M): sideways displacement (across the heading) at most
    ``lateral``, departure from the typical displacement along the heading at most
    ``longitudinal``. Without a heading (a stopped agent) the lateral gate is a disc of
    radius ``lateral`` around the typical displacement."""
    n, t, m = means.shape[:3]
    ok = np.ones((n, t - 1, m, m), dtype=bool)
    if lateral is None and longitudinal is None:
        return ok
    _gate(
        np.ascontiguousarray(means, np.float64),
        np.ascontiguousarray(heading, np.float64),
        np.ascontiguousarray(step, np.float64),
        np.inf if lateral is None else lateral,
        np.inf if longitudinal is None else longitudinal,
        ok,
    )
    return ok


@njit(cache=True, nogil=True)
def _gate(
    means: np.ndarray,
    heading: np.ndarray,
    step: np.ndarray,
    lateral: float,
    longitudinal: float,
    ok: np.ndarray,
) -> None:
    """``ok`` (N, T-1, M, M) of ``gate``; an infinite bound is no bound."""
    n, t_len, m = means.shape[:3]
    for a in range(n):
        for t in range(t_len - 1):
            hx, hy = heading[a, t, 0], heading[a, t, 1]
            moving = hx != 0 or hy != 0
            for i in range(m):
                for j in range(m):
                    dx = means[a, t + 1, j, 0] - means[a, t, i, 0]
                    dy = means[a, t + 1, j, 1] - means[a, t, i, 1]
                    ex, ey = dx - step[a, t, 0], dy - step[a, t, 1]
                    if lateral < np.inf:
                        across = abs(dx * hy - dy * hx)
                        off = across * across if moving else ex * ex + ey * ey
                        ok[a, t, i, j] = off <= lateral * lateral
                    if longitudinal < np.inf:
                        ok[a, t, i, j] &= abs(ex * hx + ey * hy) <= longitudinal


def gated_cost(cost: np.ndarray, allowed: np.ndarray) -> np.ndarray:
    """The cost plus a lexicographic penalty on gated cells (same shape, (..., m, n))."""
    m, n = cost.shape[-2:]
    out = np.empty(np.shape(cost))
    _gated_cost(
        np.ascontiguousarray(cost, np.float64).reshape(-1, m, n),
        np.ascontiguousarray(np.broadcast_to(allowed, out.shape), dtype=bool).reshape(-1, m, n),
        out.reshape(-1, m, n),
    )
    return out


@njit(cache=True, nogil=True)
def _gated_cost(cost: np.ndarray, allowed: np.ndarray, out: np.ndarray) -> None:
    """``out`` (B, m, n) of ``gated_cost``: gated cells cost ``2 (min(m, n) spread + 1)``
    more, with ``spread`` the problem's cost range."""
    bsz, m, n = cost.shape
    for b in range(bsz):
        lo, hi = np.inf, -np.inf
        for i in range(m):
            for j in range(n):
                lo, hi = min(lo, cost[b, i, j]), max(hi, cost[b, i, j])
        penalty = 2.0 * (min(m, n) * (hi - lo) + 1.0)
        for i in range(m):
            for j in range(n):
                out[b, i, j] = cost[b, i, j] if allowed[b, i, j] else cost[b, i, j] + penalty


def step_plans(
    means: np.ndarray,
    covs: np.ndarray,
    weights: np.ndarray,
    lateral: float | None = None,
    longitudinal: float | None = None,
    window: int = 2,
    min_step: float = 0.05,
    solver: Solver = "batch",
) -> StepPlans:
    """Gated optimal plans between consecutive steps. ``means`` (N, T, M, 2), ``covs``
    (N, T, M, 3), ``weights`` (N, T, M); gate parameters as in ``gate`` and
    ``typical_step``."""
    n, t, m = weights.shape
    cost = pairwise_w2_squared(means, covs)
    heading, step = typical_step(means, weights, window, min_step)
    allowed = gate(means, heading, step, lateral, longitudinal)
    c = gated_cost(cost, allowed) if not allowed.all() else cost
    plan = solve(
        weights[:, :-1].reshape(-1, m), weights[:, 1:].reshape(-1, m), c.reshape(-1, m, m), solver
    ).reshape(n, t - 1, m, m)
    return StepPlans(plan=plan, cost=cost, allowed=allowed, heading=heading, step=step)


def mixture_w2_squared(
    means0: np.ndarray,
    covs0: np.ndarray,
    weights0: np.ndarray,
    means1: np.ndarray,
    covs1: np.ndarray,
    weights1: np.ndarray,
    solver: Solver = "batch",
) -> tuple[np.ndarray, np.ndarray]:
    """MW2^2 between B pairs of mixtures and its plans: ``means*`` (B, M*, 2), ``covs*``
    (B, M*, 3), ``weights*`` (B, M*) -> (B,), (B, M0, M1)."""
    cost = w2_squared(means0[:, :, None], covs0[:, :, None], means1[:, None], covs1[:, None])
    plan = solve(weights0, weights1, cost, solver)
    return np.einsum("bij,bij->b", plan, cost), plan
