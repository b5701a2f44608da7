"""Exact discrete optimal transport for many small problems at once.

``emd_batch`` solves B transportation problems ``min <P, C>  s.t. P 1 = a, P^T 1 = b,
P >= 0`` with the network simplex, compiled (numba), one problem after the other. It is
meant for the tiny problems of mixture tracking (6 x 6), where a call of ``ot.emd`` costs
far more in Python overhead than in solving.

The basis of a transportation problem is a spanning tree of the bipartite graph rows +
columns (m + n - 1 edges, held in fixed "slots"). Each node keeps the set of slots on its
path to the root as a bit mask, so every tree query of a pivot is a few integer
operations over the m + n nodes, with no walk along the tree:

- the cycle closed by the entering edge (p, q) is ``path[p] ^ path[q]``;
- an edge of that cycle loses flow iff its row end is nearer to p than its column end,
  i.e. iff it is not on the path from p to its row end: ``path[p] ^ path[row]``;
- the subtree cut off by the leaving slot s is the nodes whose path holds s; their
  potentials shift by the entering reduced cost, and their paths are re-rooted through the
  entering edge as ``path[f1] | bit(s) | (path[f2] ^ path[node])``.

The start is the least-cost (matrix minimum) basis of the double-centred cost (row and
column offsets do not change the plan but mislead a greedy start). Entering edges follow
Dantzig's rule (most negative reduced cost) and, after ``bland_after`` pivots, Bland's
rule, which cannot cycle. A problem stops once every reduced cost is >= -rtol * max|C| (an
optimality certificate); any problem still running after ``max_iter`` pivots is handed to
``ot.emd``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import ot
from numba import njit


@dataclass(frozen=True)
class EmdStats:
    """What a batch solve did: the most pivots any problem took, all pivots together, and
    the problems handed to ``ot.emd``."""

    max_pivots: int
    pivots: int
    fallbacks: int


def emd_batch(
    a: np.ndarray,
    b: np.ndarray,
    cost: np.ndarray,
    max_iter: int | None = None,
    bland_after: int | None = None,
    rtol: float = 1e-12,
    chunk: int = 4096,
) -> tuple[np.ndarray, np.ndarray, EmdStats]:
    """Exact optimal transport plans of a batch of small problems.

    ``a`` (B, m) and ``b`` (B, n) non-negative with equal sums per problem, ``cost``
    (B, m, n) finite; m + n <= 64. Returns plans (B, m, n), costs (B,) and ``EmdStats``.
    ``max_iter`` defaults to ``20 (m + n)`` pivots, ``bland_after`` to ``4 (m + n)``;
    problems are solved ``chunk`` to a compiled call (the result does not depend on it).
    """
    a = np.ascontiguousarray(a, dtype=np.float64)
    b = np.ascontiguousarray(b, dtype=np.float64)
    cost = np.ascontiguousarray(cost, dtype=np.float64)
    bsz, m, n = cost.shape
    if a.shape != (bsz, m) or b.shape != (bsz, n):
        raise ValueError(f"emd_batch: a {a.shape}, b {b.shape} do not match cost {cost.shape}")
    if m + n > 64:
        raise ValueError(f"emd_batch: m + n = {m + n} > 64 (bit masks are int64)")
    max_iter = 20 * (m + n) if max_iter is None else max_iter
    bland_after = 4 * (m + n) if bland_after is None else bland_after
    plans, values = np.zeros((bsz, m, n)), np.empty(bsz)
    stats = EmdStats(0, 0, 0)
    for start in range(0, bsz, chunk):
        part = slice(start, start + chunk)
        done = _emd_chunk(
            a[part], b[part], cost[part], plans[part], values[part], max_iter, bland_after, rtol
        )
        stats = EmdStats(
            max(stats.max_pivots, done.max_pivots),
            stats.pivots + done.pivots,
            stats.fallbacks + done.fallbacks,
        )
    return plans, values, stats


def _emd_chunk(
    a: np.ndarray,
    b: np.ndarray,
    cost: np.ndarray,
    plans: np.ndarray,
    values: np.ndarray,
    max_iter: int,
    bland_after: int,
    rtol: float,
) -> EmdStats:
    """Solve one chunk into ``plans`` and ``values`` (views, written in place)."""
    pivots = np.zeros(len(cost), dtype=np.int64)
    optimal = np.zeros(len(cost), dtype=bool)
    _network_simplex(a, b, cost, plans, values, max_iter, bland_after, rtol, pivots, optimal)
    fallback = np.nonzero(~optimal)[0]
    for k in fallback:
        plans[k] = ot.emd(a[k], b[k], cost[k])
        values[k] = np.sum(plans[k] * cost[k])
    return EmdStats(int(pivots.max(initial=0)), int(pivots.sum()), int(fallback.size))


@njit(cache=True, nogil=True, error_model="numpy")
def _least_cost_basis(
    a: np.ndarray,
    b: np.ndarray,
    order: np.ndarray,
    supply: np.ndarray,
    demand: np.ndarray,
    open_lines: np.ndarray,
    basis: np.ndarray,
    flow: np.ndarray,
) -> None:
    """Matrix-minimum start on ``order`` (m, n), the order cost: fills ``basis``
    (m + n - 1, 3) with each allocation's row, column and the line it closed, and ``flow``
    (m + n - 1). ``supply`` (m), ``demand`` (n) and ``open_lines`` (m + n) are scratch.

    Each allocation takes the first (row-major) smallest cell of the open lines and closes
    exactly one line (the row, unless it is the last open row or the column's demand is
    smaller), so the cells form a spanning tree even when both lines empty at once
    (degenerate zero allocations).
    """
    m, n = order.shape
    rows, cols = open_lines[:m], open_lines[m:]  # the open rows and columns, ascending
    for i in range(m):
        supply[i], rows[i] = a[i], i
    for j in range(n):
        demand[j], cols[j] = b[j], j
    n_rows, n_cols = m, n
    for k in range(m + n - 1):
        i, j, least = rows[0], cols[0], np.inf
        for u in range(n_rows):
            r = rows[u]
            for v in range(n_cols):
                c = cols[v]
                if order[r, c] < least:
                    i, j, least = r, c, order[r, c]
        s, d = supply[i], demand[j]
        q = min(s, d)
        basis[k, 0], basis[k, 1], flow[k] = i, j, q
        supply[i] = s - q
        demand[j] = d - q
        if (s <= d and n_rows > 1) or n_cols == 1:
            basis[k, 2] = i
            n_rows = _drop(rows, n_rows, i)
        else:
            basis[k, 2] = m + j
            n_cols = _drop(cols, n_cols, j)


@njit(cache=True, nogil=True)
def _drop(lines: np.ndarray, count: int, line: int) -> int:
    """Remove ``line`` from the first ``count`` entries of ``lines`` (keeping their order)."""
    at = 0
    for k in range(count):
        if lines[k] != line:
            lines[at] = lines[k]
            at += 1
    return count - 1


@njit(cache=True, nogil=True, error_model="numpy")
def _network_simplex(
    a: np.ndarray,
    b: np.ndarray,
    cost: np.ndarray,
    plans: np.ndarray,
    values: np.ndarray,
    max_iter: int,
    bland_after: int,
    rtol: float,
    pivots: np.ndarray,
    optimal: np.ndarray,
) -> None:
    """Solve every problem of ``cost`` (B, m, n) into ``plans`` and their costs ``values``
    (B,); ``pivots`` (B,) and ``optimal`` (B,) say what each did (not optimal: it ran out of
    pivots, and neither plan nor cost is written)."""
    bsz, m, n = cost.shape
    e, nodes = m + n - 1, m + n
    work, reduced = np.empty((m, n)), np.empty(m * n)
    supply, demand, open_lines = np.empty(m), np.empty(n), np.empty(nodes, np.intp)
    basis, flow = np.empty((e, 3), np.intp), np.empty(e)
    on_cycle, losing = np.empty(e, np.bool_), np.empty(e, np.bool_)
    path, phi = np.empty(nodes, np.int64), np.empty(nodes)
    row_mean, col_mean = np.empty(m), np.empty(n)
    for p in range(bsz):
        c = cost[p]
        # adding a constant to a row or a column does not change the plan; double centring
        # removes such offsets (a common translation of all means, say) before the greedy
        # start
        for i in range(m):
            acc = c[i, 0]
            for j in range(1, n):
                acc += c[i, j]
            row_mean[i] = acc / n
        for j in range(n):
            acc = c[0, j]
            for i in range(1, m):
                acc += c[i, j]
            col_mean[j] = acc / m
        top = 0.0
        for i in range(m):
            for j in range(n):
                work[i, j] = c[i, j] - row_mean[i] - col_mean[j]
                top = max(top, abs(c[i, j]))
        tol = rtol * top
        _least_cost_basis(a[p], b[p], work, supply, demand, open_lines, basis, flow)
        # read backwards, every allocation hangs the line it closed as a leaf on a line
        # already in the tree: root paths (bit masks of slots) and potentials in one sweep,
        # rooted at the last allocation's row
        for node in range(nodes):
            path[node], phi[node] = 0, 0.0
        last = m + basis[e - 1, 1]
        path[last] = np.int64(1) << (e - 1)
        phi[last] = c[basis[e - 1, 0], basis[e - 1, 1]]
        for k in range(e - 2, -1, -1):
            new = basis[k, 2]
            old = m + basis[k, 1] if new < m else basis[k, 0]
            path[new] = path[old] | (np.int64(1) << k)
            phi[new] = c[basis[k, 0], basis[k, 1]] - phi[old]  # u_i + v_j = c_ij on the tree
        piv = 0
        while True:
            enter, r = 0, np.inf
            for i in range(m):
                for j in range(n):
                    v = c[i, j] - phi[i] - phi[m + j]
                    reduced[i * n + j] = v
                    if v < r:  # Dantzig: the (first) most negative reduced cost
                        enter, r = i * n + j, v
            if piv >= bland_after:  # Bland: the first negative one
                for cell in range(m * n):
                    if reduced[cell] < -tol:
                        enter, r = cell, reduced[cell]
                        break
                else:
                    enter, r = 0, reduced[0]
            if r >= -tol or piv >= max_iter:
                optimal[p] = r >= -tol
                break
            piv += 1
            pe, qe = enter // n, enter % n
            path_p = path[pe]
            cycle = path_p ^ path[m + qe]
            leave, least = 0, np.inf
            for s in range(e):
                bit = np.int64(1) << s
                on_cycle[s] = (cycle & bit) != 0
                # a cycle edge loses flow iff its row end is nearer to p than its column end
                losing[s] = on_cycle[s] and ((path_p ^ path[basis[s, 0]]) & bit) == 0
                if losing[s] and flow[s] < least:
                    leave, least = s, flow[s]
            if piv > bland_after:  # ties go to the lowest cell index: no cycling
                for s in range(e):
                    cell = basis[s, 0] * n + basis[s, 1]
                    if (
                        losing[s]
                        and flow[s] == least
                        and cell < basis[leave, 0] * n + basis[leave, 1]
                    ):
                        leave = s
            theta = flow[leave]
            for s in range(e):
                if losing[s]:
                    flow[s] -= theta
                elif on_cycle[s]:
                    flow[s] += theta
            # the subtree cut off by the leaving slot: its potentials shift by the entering
            # reduced cost, its paths are re-rooted through the entering edge
            bit = np.int64(1) << leave
            p_in_cut = (path_p & bit) != 0
            shift = r if p_in_cut else -r
            f1, f2 = (m + qe, pe) if p_in_cut else (pe, m + qe)
            head, tail = path[f1] | bit, path[f2]
            for node in range(nodes):
                if path[node] & bit:
                    phi[node] += shift if node < m else -shift
                    path[node] = head | (tail ^ path[node])
            basis[leave, 0], basis[leave, 1], flow[leave] = pe, qe, theta
        pivots[p] = piv
        if optimal[p]:
            values[p] = 0.0
            for s in range(e):
                plans[p, basis[s, 0], basis[s, 1]] = flow[s]
                values[p] += flow[s] * c[basis[s, 0], basis[s, 1]]


def emd_loop(a: np.ndarray, b: np.ndarray, cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reference: one ``ot.emd`` call per problem. Same arguments and plans/costs as
    ``emd_batch``."""
    plans = np.zeros(np.shape(cost))
    for k in range(len(cost)):
        plans[k] = ot.emd(a[k], b[k], cost[k])
    return plans, np.einsum("bij,bij->b", plans, cost)
