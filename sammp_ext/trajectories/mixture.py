"""The canonical mixture array, its validation, and its split into means, covariances, weights.

A forecast is an array ``(..., T, M, 6)`` whose last axis is
``[mu_x, mu_y, sigma_x, sigma_y, rho, weight]`` (metres; the weights of one step sum to 1
over the M components). Covariances are stored as their three distinct entries
``(s_xx, s_xy, s_yy)`` on a last axis of size 3, which keeps every 2x2 formula a few
elementwise operations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sammp_ext.errors import DataError

FIELDS = ("mu_x", "mu_y", "sigma_x", "sigma_y", "rho", "weight")


@dataclass(frozen=True)
class Mixtures:
    """A validated batch of mixture sequences.

    ``means`` (N, T, M, 2) [m], ``covs`` (N, T, M, 3) as (s_xx, s_xy, s_yy) [m^2],
    ``weights`` (N, T, M), renormalised to sum exactly to 1 over M.
    """

    means: np.ndarray
    covs: np.ndarray
    weights: np.ndarray

    @property
    def shape(self) -> tuple[int, int, int]:
        """(N, T, M)."""
        n, t, m = self.weights.shape
        return n, t, m

    def pruned(self, min_weight: float) -> Mixtures:
        """The same with light components dropped (``prune_weights``)."""
        if min_weight <= 0:
            return self
        return Mixtures(self.means, self.covs, prune_weights(self.weights, min_weight))


def _where(index: tuple[int, ...], agent_offset: int) -> str:
    agent, step, comp = index[:3]
    return f"agent {agent + agent_offset}, step {step}, component {comp}"


def validate_mixtures(
    mixtures: np.ndarray, weight_tol: float = 1e-4, agent_offset: int = 0
) -> Mixtures:
    """Check and split a ``(N, T, M, 6)`` array (a ``(T, M, 6)`` one is agent 0).

    Raises ``DataError`` naming the agent, step, component and field of the first fault:
    a non-finite value, ``sigma <= 0``, ``|rho| >= 1``, a negative weight, or weights whose
    sum differs from 1 by more than ``weight_tol``. ``agent_offset`` is added to agent
    numbers in messages (for callers that validate in chunks).
    """
    arr = np.asarray(mixtures, dtype=np.float64)
    if arr.ndim == 3:
        arr = arr[None]
    if arr.ndim != 4 or arr.shape[-1] != 6 or arr.shape[1] < 1 or arr.shape[2] < 1:
        raise DataError(
            f"mixtures: expected an array (N, T, M, 6) or (T, M, 6) with T, M >= 1 and last "
            f"axis {list(FIELDS)}, got shape {np.shape(mixtures)}"
        )
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise DataError(f"mixtures: {_where(idx, agent_offset)}: {FIELDS[idx[3]]} is {arr[idx]}")
    checks = (
        (arr[..., 2:4] <= 0, 2, "must be > 0"),
        (np.abs(arr[..., 4:5]) >= 1, 4, "must satisfy |rho| < 1"),
        (arr[..., 5:6] < 0, 5, "must be >= 0"),
    )
    for mask, first_field, expected in checks:
        if mask.any():
            i = np.argwhere(mask)[0]
            idx = (int(i[0]), int(i[1]), int(i[2]), first_field + int(i[3]))
            raise DataError(
                f"mixtures: {_where(idx, agent_offset)}: {FIELDS[idx[3]]} = {arr[idx]} {expected}"
            )
    total = arr[..., 5].sum(axis=-1)
    off = np.abs(total - 1.0) > weight_tol
    if off.any():
        agent, step = (int(i) for i in np.argwhere(off)[0])
        raise DataError(
            f"mixtures: agent {agent + agent_offset}, step {step}: weights sum to "
            f"{total[agent, step]:.9g}, expected 1 (tolerance {weight_tol:g})"
        )
    sx, sy, rho = arr[..., 2], arr[..., 3], arr[..., 4]
    covs = np.stack([sx * sx, rho * sx * sy, sy * sy], axis=-1)
    return Mixtures(
        means=np.ascontiguousarray(arr[..., :2]),
        covs=covs,
        weights=arr[..., 5] / total[..., None],
    )


def to_mixture_array(means: np.ndarray, covs: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Inverse of the split: ``(..., M, 2)``, ``(..., M, 3)``, ``(..., M)`` -> ``(..., M, 6)``."""
    sx = np.sqrt(covs[..., 0])
    sy = np.sqrt(covs[..., 2])
    rho = covs[..., 1] / (sx * sy)
    return np.concatenate(
        [means, sx[..., None], sy[..., None], rho[..., None], weights[..., None]], axis=-1
    )


def prune_weights(weights: np.ndarray, min_weight: float) -> np.ndarray:
    """``(..., M)`` weights with those below ``min_weight`` set to 0 and the rest renormalised
    (the heaviest of each row is always kept).

    A decoder keeps spending some of its M components on futures it gives almost no weight;
    nothing in the loss holds their means near the road, so they drift (docs/trajectories.md).
    """
    heaviest = weights == weights.max(axis=-1, keepdims=True)
    kept = np.where((weights >= min_weight) | heaviest, weights, 0.0)
    return kept / kept.sum(axis=-1, keepdims=True)


def prune_components(mixtures: np.ndarray, min_weight: float) -> np.ndarray:
    """``(..., T, M, 6)`` mixtures with ``prune_weights`` applied to their weights (a copy;
    ``min_weight <= 0`` returns the input unchanged)."""
    arr = np.asarray(mixtures)
    if min_weight <= 0:
        return arr
    out = arr.astype(np.float64, copy=True)
    out[..., 5] = prune_weights(out[..., 5], min_weight)
    return out
