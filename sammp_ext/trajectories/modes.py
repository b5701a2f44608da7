"""Modes (local maxima) of 2-D Gaussian mixture densities, of many mixtures at once.

Fixed-point iteration of Carreira-Perpinan (2000), "Mode-finding for mixtures of Gaussian
distributions": with r_m(x) the posterior responsibilities and P_m the precisions,

    x <- (sum_m r_m(x) P_m)^-1 sum_m r_m(x) P_m mu_m,

which climbs the density monotonically from any seed and stops at a stationary point. Seeds
are the component means (the mode a mean climbs to is the basin the component belongs to)
plus any extra seeds (the previous step's modes; precision-weighted pair midpoints, which
lie on the pair's ridgeline and catch modes that no mean climbs to). Converged points within
``merge_tol`` of each other are merged; a point is a mode only if the density Hessian there
is negative definite. With g_m = P_m (mu_m - x), the Hessian of the density divided by the
density is ``sum_m r_m (g_m g_m^T - P_m)``, which has the Hessian's signs without underflow.
The loops are compiled (``mode_kernels.py``); this module is their numpy interface.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np

from sammp_ext.trajectories.gaussians import inv2
from sammp_ext.trajectories.mode_kernels import (
    climb_points,
    fields_batch,
    merge_batch,
    terms_batch,
)


@dataclass(frozen=True)
class ModeParams:
    """Tolerances of the mode search (distances in metres)."""

    tol: float = 1e-5  # a seed has converged when its step is shorter than this [m]
    max_iter: int = 100  # iterations at most per seed
    merge_tol: float = 0.05  # converged points closer than this are one mode [m]
    hessian_rtol: float = 1e-9  # a mode needs max eig(H/p) < -hessian_rtol * max eig(sum r P)
    pair_seeds: bool = False  # also seed from precision-weighted midpoints of component pairs
    accelerate: bool = True  # Newton / over-relaxed steps, undone where they descend


@dataclass(frozen=True)
class ModeSet:
    """The modes of B mixtures of M components, padded to K per mixture.

    ``positions`` (B, K, 2) [m]; ``valid`` (B, K); ``mass`` (B, K), the summed weight of the
    components that climb to the mode; ``covariances`` (B, K, 3), the moment-matched
    covariance of those components (of the responsibilities at the mode where none does);
    ``dominant`` (B, K) the component with the largest responsibility at the mode among
    them; ``assignment`` (B, M) the mode of each component.
    """

    positions: np.ndarray
    valid: np.ndarray
    mass: np.ndarray
    covariances: np.ndarray
    dominant: np.ndarray
    assignment: np.ndarray


@dataclass(frozen=True)
class MixtureTerms:
    """Per-component constants of B mixtures for the mode search: ``mean`` (B, M, 2),
    ``prec`` (B, M, 3) the precisions, ``logc`` (B, M) = log(w / (2 pi sqrt(det S)))."""

    mean: np.ndarray
    prec: np.ndarray
    logc: np.ndarray


def mixture_terms(means: np.ndarray, covs: np.ndarray, weights: np.ndarray) -> MixtureTerms:
    """``means`` (B, M, 2), ``covs`` (B, M, 3), ``weights`` (B, M) -> ``MixtureTerms`` (a zero
    weight gives log c = -inf: never responsible)."""
    m = weights.shape[-1]
    prec, logc = np.empty(np.shape(covs)), np.empty(np.shape(weights))
    terms_batch(
        np.ascontiguousarray(covs, dtype=np.float64).reshape(-1, m, 3),
        np.ascontiguousarray(weights, dtype=np.float64).reshape(-1, m),
        prec.reshape(-1, m, 3),
        logc.reshape(-1, m),
    )
    return MixtureTerms(np.ascontiguousarray(means, dtype=np.float64), prec, logc)


def _log_joint(x: np.ndarray, mean: np.ndarray, prec: np.ndarray, logc: np.ndarray) -> np.ndarray:
    """log(w_m N_m(x)) for points x (P, 2) against their mixture's components -> (P, M)."""
    dx = x[:, None, 0] - mean[..., 0]
    dy = x[:, None, 1] - mean[..., 1]
    quad = prec[..., 0] * dx * dx + 2.0 * prec[..., 1] * dx * dy + prec[..., 2] * dy * dy
    return cast(np.ndarray, logc - 0.5 * quad)


def log_density(
    x: np.ndarray, means: np.ndarray, covs: np.ndarray, weights: np.ndarray
) -> np.ndarray:
    """log p(x) of one mixture at points x (P, 2) -> (P,); ``means`` (M, 2), ``covs`` (M, 3),
    ``weights`` (M,)."""
    t = mixture_terms(means[None], covs[None], weights[None])
    lj = _log_joint(np.asarray(x, dtype=np.float64), t.mean, t.prec, t.logc)
    top = lj.max(axis=1)
    return cast(np.ndarray, top + np.log(np.exp(lj - top[:, None]).sum(axis=1)))


@dataclass(frozen=True)
class Climb:
    """End points of climbs: ``points`` (P, 2), ``converged`` (P,), ``is_mode`` (P,) (the
    Hessian test), ``resp`` (P, M) the responsibilities there."""

    points: np.ndarray
    converged: np.ndarray
    is_mode: np.ndarray
    resp: np.ndarray


def climb(
    seeds: np.ndarray,
    owner: np.ndarray,
    terms: MixtureTerms,
    tol: float,
    max_iter: int,
    accelerate: bool = True,
    hessian_rtol: float = 1e-9,
) -> Climb:
    """Run the fixed point from seeds (P, 2) of mixtures ``owner`` (P,).

    The fixed-point step is ``A^-1 grad log p`` with A = sum_m r_m P_m. With ``accelerate``,
    two faster steps replace it, each only within one local standard deviation (its length
    in the metric A is at most 1, so that it does not jump basins): Newton's step where
    log p is locally concave, else the fixed-point step times a gain that doubles at every
    step (over-relaxation). An accelerated step that lowers the density is undone for the
    fixed-point step (which never does) and the gain restarts at 1; so every seed still
    climbs, but the slow linear tails of the fixed point (overlapping components, flat
    ridges) become short. The Hessian test and the responsibilities come from the last
    evaluation, within ``tol`` of the end point. Compiled: ``mode_kernels.climb_point``.
    """
    seeds = np.ascontiguousarray(seeds, dtype=np.float64).reshape(-1, 2)
    owner = np.ascontiguousarray(owner, dtype=np.intp)
    live = np.ones(len(seeds), dtype=bool)
    return _climb(seeds, owner, live, terms, tol, max_iter, accelerate, hessian_rtol)


def _climb(
    seeds: np.ndarray,
    owner: np.ndarray,
    live: np.ndarray,
    terms: MixtureTerms,
    tol: float,
    max_iter: int,
    accelerate: bool,
    hessian_rtol: float,
) -> Climb:
    """``climb`` of the seeds where ``live`` (P,); the others stay where they are, no modes."""
    n_pts, m = len(seeds), terms.logc.shape[1]
    out = Climb(
        points=seeds.copy(),
        converged=np.zeros(n_pts, dtype=bool),
        is_mode=np.zeros(n_pts, dtype=bool),
        resp=np.zeros((n_pts, m)),
    )
    climb_points(
        seeds, owner, live, terms.mean, terms.prec, terms.logc, tol, max_iter, accelerate,
        hessian_rtol, out.points, out.converged, out.is_mode, out.resp,
    )  # fmt: skip
    return out


def pair_midpoints(means: np.ndarray, covs: np.ndarray) -> np.ndarray:
    """Precision-weighted midpoints ``(P_i + P_j)^-1 (P_i mu_i + P_j mu_j)`` of every pair
    i < j: ``(B, M(M-1)/2, 2)``. They lie on the pair's ridgeline, where a mixture of two
    Gaussians has all its critical points (Ray & Lindsay 2005)."""
    m = means.shape[-2]
    i, j = np.triu_indices(m, k=1)
    prec = inv2(covs)
    pm = np.stack(
        [
            prec[..., 0] * means[..., 0] + prec[..., 1] * means[..., 1],
            prec[..., 1] * means[..., 0] + prec[..., 2] * means[..., 1],
        ],
        axis=-1,
    )
    s = prec[..., i, :] + prec[..., j, :]
    h = pm[..., i, :] + pm[..., j, :]
    si = inv2(s)
    return np.stack(
        [
            si[..., 0] * h[..., 0] + si[..., 1] * h[..., 1],
            si[..., 1] * h[..., 0] + si[..., 2] * h[..., 1],
        ],
        axis=-1,
    )


@dataclass(frozen=True)
class SeedEnds:
    """Where the seeds of B mixtures ended: ``points`` (B, S, 2), ``is_mode`` (B, S) (False
    for padding, which stays where it is), ``resp`` (B, S, M) the responsibilities there. The
    first M seeds of every mixture are its component means."""

    points: np.ndarray
    is_mode: np.ndarray
    resp: np.ndarray


def climb_seeds(
    terms: MixtureTerms, seeds: np.ndarray, valid: np.ndarray, params: ModeParams
) -> SeedEnds:
    """Climb seeds (B, S, 2) where ``valid`` (B, S) of the mixtures of ``terms``."""
    bsz, s = valid.shape
    cl = _climb(
        np.ascontiguousarray(seeds, dtype=np.float64).reshape(bsz * s, 2),
        np.repeat(np.arange(bsz), s),
        np.ascontiguousarray(valid).reshape(bsz * s),
        terms,
        params.tol,
        params.max_iter,
        params.accelerate,
        params.hessian_rtol,
    )
    return SeedEnds(
        cl.points.reshape(bsz, s, 2), cl.is_mode.reshape(bsz, s), cl.resp.reshape(bsz, s, -1)
    )


def find_modes(
    means: np.ndarray,
    covs: np.ndarray,
    weights: np.ndarray,
    params: ModeParams = ModeParams(),
    extra_seeds: np.ndarray | None = None,
    extra_valid: np.ndarray | None = None,
) -> ModeSet:
    """Modes of B mixtures: ``means`` (B, M, 2), ``covs`` (B, M, 3), ``weights`` (B, M).

    ``extra_seeds`` (B, S, 2) with mask ``extra_valid`` (B, S) are climbed besides the means
    (and the pair midpoints when ``params.pair_seeds``).
    """
    bsz, m = weights.shape
    terms = mixture_terms(means, covs, weights)
    seeds = [means]
    valid = [np.ones((bsz, m), dtype=bool)]
    if params.pair_seeds and m > 1:
        mid = pair_midpoints(means, covs)
        seeds.append(mid)
        valid.append(np.ones(mid.shape[:2], dtype=bool))
    if extra_seeds is not None:
        seeds.append(extra_seeds)
        valid.append(np.ones(extra_seeds.shape[:2], bool) if extra_valid is None else extra_valid)
    ends = climb_seeds(terms, np.concatenate(seeds, axis=1), np.concatenate(valid, axis=1), params)
    return assemble_modes(terms, covs, weights, ends, params)


def assemble_modes(
    terms: MixtureTerms, covs: np.ndarray, weights: np.ndarray, ends: SeedEnds, params: ModeParams
) -> ModeSet:
    """Merge the end points of the seeds into modes, and give every mode its components
    (compiled: ``mode_kernels.merge_points`` and ``mode_fields``)."""
    covs = np.ascontiguousarray(covs, dtype=np.float64)
    weights = np.ascontiguousarray(weights, dtype=np.float64)
    bsz, m = weights.shape
    s = ends.points.shape[1]
    is_mode = ends.is_mode.copy()
    rep = np.empty((bsz, s), dtype=np.intp)
    slot = np.empty((bsz, s), dtype=np.intp)
    counts = merge_batch(
        ends.points, is_mode, terms.mean, terms.prec, terms.logc, params.merge_tol**2, rep, slot
    )
    k_max = max(int(counts.max(initial=0)), 1)
    out = ModeSet(
        positions=np.zeros((bsz, k_max, 2)),
        valid=np.arange(k_max) < counts[:, None],
        mass=np.zeros((bsz, k_max)),
        covariances=np.zeros((bsz, k_max, 3)),
        dominant=np.zeros((bsz, k_max), dtype=np.intp),
        assignment=np.zeros((bsz, m), dtype=np.intp),
    )
    fields_batch(
        ends.points, is_mode, ends.resp, rep, slot, counts, terms.mean, terms.prec, covs,
        weights, out.positions, out.mass, out.covariances, out.dominant, out.assignment,
    )  # fmt: skip
    return out
