"""Compiled kernels of the mode search (numba): the climb of one seed, the merge of one
mixture's end points into modes, and the fields of those modes.

``modes.py`` runs them over batches; ``track_kernel.py`` runs them step by step, agent by
agent. Each is written operation for operation as the numpy formulation it replaced (the
same sums in the same order, no fused multiply-adds), so that the end points are the same to
the last bit; only the masses and moments of ``mode_fields``, which numpy summed with BLAS,
may differ from it in the last bit. ``climb_point``, ``merge_points`` and ``mode_fields``
are inlined into their callers (faster, at some compile time).

A mixture is ``mean`` (M, 2), ``prec`` (M, 3) the precisions (p_xx, p_xy, p_yy) and ``logc``
(M,) = log(w / (2 pi sqrt(det S))); see ``modes.MixtureTerms``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

LOG_2PI = float(np.log(2.0 * np.pi))


@njit(cache=True, nogil=True, error_model="numpy")
def component_terms(
    covs: np.ndarray, weights: np.ndarray, prec: np.ndarray, logc: np.ndarray
) -> None:
    """One mixture's precisions ``prec`` (M, 3) and ``logc`` (M,) = log(w / (2 pi sqrt(det
    S))) from ``covs`` (M, 3) and ``weights`` (M,); a zero weight gives -inf."""
    for k in range(len(weights)):
        det = covs[k, 0] * covs[k, 2] - covs[k, 1] * covs[k, 1]
        prec[k, 0], prec[k, 1], prec[k, 2] = covs[k, 2] / det, -covs[k, 1] / det, covs[k, 0] / det
        logc[k] = np.log(weights[k]) - LOG_2PI - 0.5 * np.log(det)


@njit(cache=True, nogil=True, error_model="numpy")
def terms_batch(covs: np.ndarray, weights: np.ndarray, prec: np.ndarray, logc: np.ndarray) -> None:
    """``component_terms`` of B mixtures: ``covs`` (B, M, 3), ``weights`` (B, M)."""
    for b in range(len(weights)):
        component_terms(covs[b], weights[b], prec[b], logc[b])


@njit(cache=True, nogil=True, error_model="numpy")
def _evaluate(
    x0: float,
    x1: float,
    mean: np.ndarray,
    prec: np.ndarray,
    logc: np.ndarray,
    g0: np.ndarray,
    g1: np.ndarray,
    r: np.ndarray,
) -> float:
    """log p at (x0, x1); writes g = P_m (mu_m - x) into ``g0``, ``g1`` (M,) and the
    responsibilities into ``r`` (M,)."""
    m = logc.shape[0]
    top = -np.inf
    for k in range(m):
        d0 = mean[k, 0] - x0
        d1 = mean[k, 1] - x1
        a = prec[k, 0] * d0 + prec[k, 1] * d1
        b = prec[k, 1] * d0 + prec[k, 2] * d1
        g0[k], g1[k] = a, b
        r[k] = logc[k] - 0.5 * (d0 * a + d1 * b)  # log(w_m N_m(x)), for now
        top = max(top, r[k])
    total = 0.0
    for k in range(m):
        r[k] = 1.0 if r[k] == top else np.exp(r[k] - top)  # exp(0) is 1 exactly
        total += r[k]
    for k in range(m):
        r[k] /= total
    log_p: float = top + np.log(total)
    return log_p


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def climb_point(
    x0: float,
    x1: float,
    mean: np.ndarray,
    prec: np.ndarray,
    logc: np.ndarray,
    tol: float,
    max_iter: int,
    accelerate: bool,
    hessian_rtol: float,
    g0: np.ndarray,
    g1: np.ndarray,
    r: np.ndarray,
    known: np.ndarray,
    n_known: int,
    reach2: float,
) -> tuple[float, float, bool, bool, int]:
    """Climb from (x0, x1): returns the end point, whether the last step was shorter than
    ``tol``, whether the Hessian test found a maximum there, and -1; ``r`` (M,) holds the
    responsibilities of the last evaluation (zeros without any). ``g0``, ``g1`` (M,) are
    scratch. See ``modes.climb`` for the steps.

    Shortcut: where a step lands within ``sqrt(reach2)`` local standard deviations (in the
    metric A of the last evaluation) of one of the first ``n_known`` rows of ``known``
    (K, 2), maxima that earlier climbs in the same mixture converged to, the climb stops
    there and returns that point, True, True and its row: it would end at that maximum, and
    an end point merged into an earlier one changes no mode (``merge_points`` keeps the
    first)."""
    m = logc.shape[0]
    safe0, safe1, logp_prev, tried, eta = x0, x1, -np.inf, False, 1.0
    for k in range(m):
        r[k] = 0.0
    for it in range(max_iter):
        logp = _evaluate(x0, x1, mean, prec, logc, g0, g1, r)
        if tried and logp < logp_prev:  # the accelerated step went downhill: undo it
            x0, x1, eta = safe0, safe1, 1.0
            logp = _evaluate(x0, x1, mean, prec, logc, g0, g1, r)
        a0 = a1 = a2 = gx = gy = sxx = sxy = syy = 0.0
        for k in range(m):
            a0 += r[k] * prec[k, 0]
            a1 += r[k] * prec[k, 1]
            a2 += r[k] * prec[k, 2]
            rg0, rg1 = r[k] * g0[k], r[k] * g1[k]
            gx += rg0  # grad log p
            gy += rg1
            sxx += rg0 * g0[k]
            sxy += rg0 * g1[k]
            syy += rg1 * g1[k]
        det = a0 * a2 - a1 * a1
        f0 = (a2 * gx - a1 * gy) / det  # fixed-point step
        f1 = (a0 * gy - a1 * gx) / det
        # Hessian of the density over the density (minus grad grad^T: of log p)
        sxx, sxy, syy = sxx - a0, sxy - a1, syy - a2
        step0, step1, tried = f0, f1, False
        if accelerate:
            # over-relaxation: the step grows while it keeps climbing, up to one local sd
            reach = a0 * f0 * f0 + 2.0 * a1 * f0 * f1 + a2 * f1 * f1
            gain = max(min(eta, 1.0 / np.sqrt(max(reach, 1e-300))), 1.0)
            step0, step1, tried = gain * f0, gain * f1, gain > 1.0
            hxx, hxy, hyy = sxx - gx * gx, sxy - gx * gy, syy - gy * gy
            hdet = hxx * hyy - hxy * hxy
            if hxx < 0 and hdet > 0:
                n0 = (hxy * gy - hyy * gx) / hdet  # Newton step
                n1 = (hxy * gx - hxx * gy) / hdet
                if a0 * n0 * n0 + 2.0 * a1 * n0 * n1 + a2 * n1 * n1 <= 1.0:
                    step0, step1, tried = n0, n1, True
            eta = 2.0 * eta
        conv = step0 * step0 + step1 * step1 < tol * tol
        if conv or it == max_iter - 1:
            dh, da = sxx - syy, a0 - a2
            top = 0.5 * (sxx + syy) + np.sqrt(0.25 * (dh * dh) + sxy * sxy)
            scale = 0.5 * (a0 + a2) + np.sqrt(0.25 * (da * da) + a1 * a1)
            return x0 + step0, x1 + step1, conv, top < -hessian_rtol * scale, -1
        safe0, safe1, logp_prev = x0 + f0, x1 + f1, logp
        x0, x1 = x0 + step0, x1 + step1
        for q in range(n_known):
            dx, dy = x0 - known[q, 0], x1 - known[q, 1]
            if a0 * dx * dx + 2.0 * a1 * dx * dy + a2 * dy * dy < reach2:
                return known[q, 0], known[q, 1], True, True, q
    return x0, x1, False, False, -1


@njit(cache=True, nogil=True, error_model="numpy")
def climb_points(
    seeds: np.ndarray,
    owner: np.ndarray,
    live: np.ndarray,
    mean: np.ndarray,
    prec: np.ndarray,
    logc: np.ndarray,
    tol: float,
    max_iter: int,
    accelerate: bool,
    hessian_rtol: float,
    points: np.ndarray,
    converged: np.ndarray,
    is_mode: np.ndarray,
    resp: np.ndarray,
) -> None:
    """Climb the seeds (P, 2) of mixtures ``owner`` (P,) where ``live`` (P,) into
    ``points`` (P, 2), ``converged``, ``is_mode`` (P,) and ``resp`` (P, M); the outputs of
    the other seeds are left as they are."""
    m = logc.shape[1]
    g0, g1 = np.empty(m), np.empty(m)
    none = int(0)  # noqa: UP018, RUF046 (a literal 0 argument would compile climb_point again)
    for i in range(len(seeds)):
        if live[i]:
            b = owner[i]
            x0, x1, converged[i], is_mode[i], _ = climb_point(
                seeds[i, 0], seeds[i, 1], mean[b], prec[b], logc[b], tol, max_iter,
                accelerate, hessian_rtol, g0, g1, resp[i], seeds, none, 0.0,
            )  # fmt: skip
            points[i, 0], points[i, 1] = x0, x1


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def merge_points(
    pts: np.ndarray,
    is_mode: np.ndarray,
    mean: np.ndarray,
    prec: np.ndarray,
    logc: np.ndarray,
    merge_tol2: float,
    rep: np.ndarray,
    slot: np.ndarray,
) -> int:
    """Merge one mixture's end points ``pts`` (S, 2): ``rep`` (S,) the point each one merges
    into, ``slot`` (S,) the mode index of the points kept (-1 elsewhere); returns the number
    of modes. ``is_mode`` (S,) is updated where no point passed the test. The first M points
    are the ends of the component means' climbs."""
    s, m = len(is_mode), len(logc)
    if not is_mode.any():
        # a mixture always has a maximum: keep the end point of highest density among those
        # of the component means
        best, at = -np.inf, 0
        lj = np.empty(m)
        for i in range(m):
            top = -np.inf
            for k in range(m):
                dx, dy = pts[i, 0] - mean[k, 0], pts[i, 1] - mean[k, 1]
                quad = prec[k, 0] * dx * dx + 2.0 * prec[k, 1] * dx * dy
                lj[k] = logc[k] - 0.5 * (quad + prec[k, 2] * dy * dy)
                top = max(top, lj[k])
            total = np.exp(lj[0] - top)
            for k in range(1, m):
                total += np.exp(lj[k] - top)
            logp = top + np.log(total)
            if logp > best:
                best, at = logp, i
        is_mode[at] = True
    # each mode point represents itself or the first earlier mode point near it ...
    for i in range(s):
        rep[i] = 0
        if is_mode[i]:
            for j in range(i + 1):
                dx, dy = pts[i, 0] - pts[j, 0], pts[i, 1] - pts[j, 1]
                if is_mode[j] and dx * dx + dy * dy < merge_tol2:
                    rep[i] = j
                    break
    # ... and chains of near points go to their first point
    count = 0
    for i in range(s):
        r = rep[i]
        while rep[r] != r:
            r = rep[r]
        rep[i] = r
        slot[i] = -1
        if is_mode[i] and r == i:
            slot[i] = count
            count += 1
    return count


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def mode_fields(
    pts: np.ndarray,
    is_mode: np.ndarray,
    resp: np.ndarray,
    rep: np.ndarray,
    slot: np.ndarray,
    count: int,
    mean: np.ndarray,
    prec: np.ndarray,
    covs: np.ndarray,
    weights: np.ndarray,
    positions: np.ndarray,
    mass: np.ndarray,
    covariances: np.ndarray,
    dominant: np.ndarray,
    assignment: np.ndarray,
    mode_resp: np.ndarray,
) -> None:
    """The modes of one mixture from its merged end points (``merge_points``): the first
    ``count`` rows of ``positions`` (K, 2), ``mass`` (K,), ``covariances`` (K, 3) and
    ``dominant`` (K,), and ``assignment`` (M,), the mode of every component. ``mode_resp``
    (K, M) is scratch. See ``modes.ModeSet``."""
    m = len(weights)
    for i in range(len(slot)):
        k = slot[i]
        if k >= 0:
            positions[k, 0], positions[k, 1] = pts[i, 0], pts[i, 1]
            for c in range(m):
                mode_resp[k, c] = resp[i, c]
    # components climb to their basin's mode; one that stopped elsewhere (a saddle) goes to
    # the mode where its own Gaussian is highest
    for c in range(m):
        if is_mode[c]:
            assignment[c] = slot[rep[c]]
            continue
        logdet = np.log(covs[c, 0] * covs[c, 2] - covs[c, 1] * covs[c, 1])
        least, assignment[c] = np.inf, 0
        for k in range(count):
            dx, dy = positions[k, 0] - mean[c, 0], positions[k, 1] - mean[c, 1]
            quad = prec[c, 0] * dx * dx + 2 * prec[c, 1] * dx * dy
            quad = quad + prec[c, 2] * dy * dy + logdet
            if quad < least:
                least, assignment[c] = quad, k
    for k in range(count):
        mass[k] = 0.0
    for c in range(m):
        mass[assignment[c]] += weights[c]
    # second moments about the mixture's mean (small numbers, no cancellation)
    centre0 = centre1 = 0.0
    for c in range(m):
        centre0 += weights[c] * mean[c, 0]
        centre1 += weights[c] * mean[c, 1]
    for k in range(count):
        # weights of the moment match: the mode's components' weights, or the
        # responsibilities at the mode where it has none
        empty = mass[k] <= 0.0
        total = 0.0
        for c in range(m):
            total += mode_resp[k, c] if empty else (weights[c] if assignment[c] == k else 0.0)
        total = max(total, 1e-300)
        x = y = sxx = sxy = syy = 0.0
        best = -np.inf
        for c in range(m):
            own = empty or assignment[c] == k
            w = mode_resp[k, c] if empty else (weights[c] if own else 0.0)
            w /= total
            u, v = mean[c, 0] - centre0, mean[c, 1] - centre1
            x += w * u
            y += w * v
            sxx += w * (covs[c, 0] + u * u)
            sxy += w * (covs[c, 1] + u * v)
            syy += w * (covs[c, 2] + v * v)
            # the dominant component: the most responsible at the mode among its own
            if (mode_resp[k, c] if own else -1.0) > best:
                best, dominant[k] = (mode_resp[k, c] if own else -1.0), c
        covariances[k, 0] = sxx - x * x
        covariances[k, 1] = sxy - x * y
        covariances[k, 2] = syy - y * y


@njit(cache=True, nogil=True, error_model="numpy")
def merge_batch(
    pts: np.ndarray,
    is_mode: np.ndarray,
    mean: np.ndarray,
    prec: np.ndarray,
    logc: np.ndarray,
    merge_tol2: float,
    rep: np.ndarray,
    slot: np.ndarray,
) -> np.ndarray:
    """``merge_points`` of B mixtures: ``pts`` (B, S, 2), ``is_mode``, ``rep``, ``slot``
    (B, S), mixtures (B, M, ...); returns the modes per mixture (B,)."""
    counts = np.empty(len(pts), dtype=np.intp)
    for b in range(len(pts)):
        counts[b] = merge_points(
            pts[b], is_mode[b], mean[b], prec[b], logc[b], merge_tol2, rep[b], slot[b]
        )
    return counts


@njit(cache=True, nogil=True, error_model="numpy")
def fields_batch(
    pts: np.ndarray,
    is_mode: np.ndarray,
    resp: np.ndarray,
    rep: np.ndarray,
    slot: np.ndarray,
    counts: np.ndarray,
    mean: np.ndarray,
    prec: np.ndarray,
    covs: np.ndarray,
    weights: np.ndarray,
    positions: np.ndarray,
    mass: np.ndarray,
    covariances: np.ndarray,
    dominant: np.ndarray,
    assignment: np.ndarray,
) -> None:
    """``mode_fields`` of B mixtures (leading axis B everywhere)."""
    mode_resp = np.empty(positions.shape[1:2] + weights.shape[1:2])
    for b in range(len(pts)):
        mode_fields(
            pts[b], is_mode[b], resp[b], rep[b], slot[b], counts[b], mean[b], prec[b], covs[b],
            weights[b], positions[b], mass[b], covariances[b], dominant[b], assignment[b],
            mode_resp,
        )  # fmt: skip
