"""Closed forms for 2-D Gaussians: 2-Wasserstein distance, 2x2 square roots, McCann paths.

Covariances are ``(..., 3)`` arrays ``(s_xx, s_xy, s_yy)`` (see ``mixture.py``); every
function broadcasts over leading axes. For 2x2 symmetric positive definite A,
``sqrt(A) = (A + sqrt(det A) I) / sqrt(tr A + 2 sqrt(det A))``, so no eigen-decomposition
or ``scipy.linalg.sqrtm`` is needed anywhere.
"""

from __future__ import annotations

from typing import cast

import numpy as np
from numba import njit


def det2(s: np.ndarray) -> np.ndarray:
    """Determinant of ``(..., 3)`` symmetric 2x2 matrices -> ``(...)``."""
    return cast(np.ndarray, s[..., 0] * s[..., 2] - s[..., 1] * s[..., 1])


def inv2(s: np.ndarray) -> np.ndarray:
    """Inverse of ``(..., 3)`` symmetric 2x2 matrices -> ``(..., 3)``."""
    d = det2(s)[..., None]
    return cast(np.ndarray, np.stack([s[..., 2], -s[..., 1], s[..., 0]], axis=-1) / d)


def sqrtm2(s: np.ndarray) -> np.ndarray:
    """Principal square root of ``(..., 3)`` symmetric positive semi-definite 2x2 matrices."""
    root_det = np.sqrt(np.maximum(det2(s), 0.0))
    t = np.sqrt(np.maximum(s[..., 0] + s[..., 2] + 2.0 * root_det, 1e-300))[..., None]
    return cast(
        np.ndarray,
        np.stack([s[..., 0] + root_det, s[..., 1], s[..., 2] + root_det], axis=-1) / t,
    )


def full2(s: np.ndarray) -> np.ndarray:
    """``(..., 3)`` -> ``(..., 2, 2)``."""
    return np.stack([s[..., 0], s[..., 1], s[..., 1], s[..., 2]], axis=-1).reshape(
        (*s.shape[:-1], 2, 2)
    )


def packed2(c: np.ndarray) -> np.ndarray:
    """``(..., 2, 2)`` symmetric -> ``(..., 3)`` (the off-diagonal entries are averaged)."""
    return np.stack([c[..., 0, 0], 0.5 * (c[..., 0, 1] + c[..., 1, 0]), c[..., 1, 1]], axis=-1)


@njit(cache=True, nogil=True)
def _w2(
    m0x: float, m0y: float, a0: float, b0: float, c0: float,
    m1x: float, m1y: float, a1: float, b1: float, c1: float,
) -> float:  # fmt: skip
    """W2^2 between two Gaussians given by their means and covariance entries."""
    tr_prod = a0 * a1 + 2.0 * b0 * b1 + c0 * c1
    root = np.sqrt(max((a0 * c0 - b0 * b0) * (a1 * c1 - b1 * b1), 0.0))
    cross = np.sqrt(max(tr_prod + 2.0 * root, 0.0))
    dx, dy = m0x - m1x, m0y - m1y
    w2: float = max(dx * dx + dy * dy + (a0 + c0) + (a1 + c1) - 2.0 * cross, 0.0)
    return w2


@njit(cache=True, nogil=True)
def _w2_rows(
    mean0: np.ndarray, cov0: np.ndarray, mean1: np.ndarray, cov1: np.ndarray, out: np.ndarray
) -> None:
    """``out[p]`` = W2^2 between row p of (``mean0``, ``cov0``) and of (``mean1``, ``cov1``)."""
    for p in range(len(out)):
        out[p] = _w2(
            mean0[p, 0], mean0[p, 1], cov0[p, 0], cov0[p, 1], cov0[p, 2],
            mean1[p, 0], mean1[p, 1], cov1[p, 0], cov1[p, 1], cov1[p, 2],
        )  # fmt: skip


@njit(cache=True, nogil=True)
def _w2_pairs(means: np.ndarray, covs: np.ndarray, out: np.ndarray) -> None:
    """``out`` (N, T-1, M, M) of ``pairwise_w2_squared``."""
    n, t_len, m = means.shape[:3]
    for a in range(n):
        for t in range(t_len - 1):
            for i in range(m):
                for j in range(m):
                    out[a, t, i, j] = _w2(
                        means[a, t, i, 0], means[a, t, i, 1],
                        covs[a, t, i, 0], covs[a, t, i, 1], covs[a, t, i, 2],
                        means[a, t + 1, j, 0], means[a, t + 1, j, 1],
                        covs[a, t + 1, j, 0], covs[a, t + 1, j, 1], covs[a, t + 1, j, 2],
                    )  # fmt: skip


def w2_squared(
    mean0: np.ndarray, cov0: np.ndarray, mean1: np.ndarray, cov1: np.ndarray
) -> np.ndarray:
    """Squared 2-Wasserstein distance between Gaussians, broadcast over leading axes [m^2].

    ``W2^2 = |m0 - m1|^2 + tr S0 + tr S1 - 2 sqrt(tr(S0 S1) + 2 sqrt(det S0 det S1))``,
    exact for 2x2 covariances. ``mean*`` (..., 2), ``cov*`` (..., 3).
    """
    args = [np.asarray(x, dtype=np.float64) for x in (mean0, cov0, mean1, cov1)]
    shape = np.broadcast_shapes(*(x.shape[:-1] for x in args))
    m0, c0, m1, c1 = (
        np.ascontiguousarray(np.broadcast_to(x, (*shape, x.shape[-1])).reshape(-1, x.shape[-1]))
        for x in args
    )
    out = np.empty(len(m0))
    _w2_rows(m0, c0, m1, c1, out)
    return out.reshape(shape)[()]  # a scalar for scalar inputs, as numpy gives


def pairwise_w2_squared(means: np.ndarray, covs: np.ndarray) -> np.ndarray:
    """W2^2 from every component of step t to every component of step t+1.

    ``means`` (N, T, M, 2), ``covs`` (N, T, M, 3) -> ``(N, T-1, M, M)``, entry
    ``[n, t, i, j]`` between component i at step t and component j at step t+1.
    """
    n, t_len, m = means.shape[:3]
    out = np.empty((n, max(t_len - 1, 0), m, m))
    _w2_pairs(np.ascontiguousarray(means, np.float64), np.ascontiguousarray(covs, np.float64), out)
    return out


def monge_map(cov0: np.ndarray, cov1: np.ndarray) -> np.ndarray:
    """Linear part of the optimal map from N(., S0) to N(., S1): ``(..., 3)``.

    ``T = S0^-1/2 (S0^1/2 S1 S0^1/2)^1/2 S0^-1/2`` (symmetric positive definite).
    """
    r0 = full2(sqrtm2(cov0))
    r0_inv = full2(inv2(sqrtm2(cov0)))
    middle = full2(sqrtm2(packed2(r0 @ full2(cov1) @ r0)))
    return packed2(r0_inv @ middle @ r0_inv)


def mccann(
    mean0: np.ndarray, cov0: np.ndarray, mean1: np.ndarray, cov1: np.ndarray, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """McCann displacement interpolation between two Gaussians at fraction(s) ``t`` in [0, 1].

    Mean ``(1-t) m0 + t m1``; covariance ``((1-t) I + t T) S0 ((1-t) I + t T)`` with T the
    Monge map: the W2 geodesic, so ``W2(G0, Gt) = t W2(G0, G1)``. All arguments broadcast;
    ``t`` has the leading shape. Returns means (..., 2) and covariances (..., 3).
    """
    t = np.asarray(t, dtype=np.float64)
    tmap = monge_map(cov0, cov1)
    eye = np.array([1.0, 0.0, 1.0])
    a = full2((1.0 - t)[..., None] * eye + t[..., None] * tmap)
    cov = packed2(a @ full2(cov0) @ a)
    mean = (1.0 - t)[..., None] * mean0 + t[..., None] * mean1
    return mean, cov
