"""The paper's performance indicators per forecast horizon: RMSE, FDE, MR and MNLL.

All take a canonical mixture ``(..., T, M, 6)``, the true future ``(..., T, 2)`` [m] and a
bool mask ``(..., T)`` of the entries that count, and return one value per requested step,
``(K,)`` float64: the mean over the N valid entries at that step (N is per step; NaN when
N = 0). Entries where the mask is False may hold anything, NaN included.

- RMSE(k) = sqrt(1/N sum_i ||pos_k^i - mp_k^i||^2) [m], mp the most probable trajectory
- FDE(k)  = 1/N sum_i ||pos_k^i - mp_k^i|| [m] (the displacement at step k)
- MR(k)   = 1/N sum_i 1[min_m ||pos_k^i - mu_{m,k}^i|| > threshold] (threshold 2 m)
- MNLL(k) = 1/N sum_i NLL_k^i, the mixture NLL of ``sammp_ext.losses.mixture_nll`` [nats,
  density per m^2]
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import cast

import torch
from torch import Tensor

from sammp_ext.losses.mixture_nll import mixture_nll
from sammp_ext.metrics.most_probable import Rule, most_probable
from sammp_ext.models.mixture import check_shapes


def most_probable_error(
    mixture: Tensor, fut: Tensor, mask: Tensor | None = None, rule: Rule = "last"
) -> Tensor:
    """``(..., T)`` displacement [m] of the most probable trajectory (picked with ``mask``
    as the valid steps, see ``most_probable``) from the true future."""
    return cast(Tensor, torch.linalg.vector_norm(fut - most_probable(mixture, rule, mask), dim=-1))


def min_component_error(mixture: Tensor, fut: Tensor) -> Tensor:
    """``(..., T)`` displacement [m] at each step of the component closest to the truth at
    that step (the per-step minimum over components, the paper's "best" forecast)."""
    d = torch.linalg.vector_norm(fut.unsqueeze(-2) - mixture[..., :2], dim=-1)  # (..., T, M)
    return cast(Tensor, d.amin(dim=-1))


def masked_step_sums(values: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
    """Sum over all leading axes of ``values (..., T)`` where ``mask (..., T)`` is True.

    Returns ``(sum (T,) float64, count (T,) int64)``, on the input's device. Masked
    entries are replaced (not multiplied) so NaN there does not leak.
    """
    v = values.to(torch.float64).reshape(-1, values.shape[-1])
    m = mask.reshape(-1, mask.shape[-1])
    return torch.where(m, v, 0.0).sum(dim=0), m.sum(dim=0)


def _step_mean(values: Tensor, mask: Tensor, steps: Sequence[int]) -> Tensor:
    total, count = masked_step_sums(values, mask)
    index = torch.as_tensor(list(steps), device=total.device)
    return total[index] / count[index]


def _check(mixture: Tensor, fut: Tensor, mask: Tensor, steps: Sequence[int]) -> None:
    check_shapes(mixture, fut, mask)
    T = mixture.shape[-3]
    bad = [k for k in steps if not 0 <= k < T]
    if bad:
        raise ValueError(f"steps {bad}: expected indices in [0, {T}) for a forecast of T = {T}")


def rmse(
    mixture: Tensor, fut: Tensor, mask: Tensor, *, steps: Sequence[int], rule: Rule = "last"
) -> Tensor:
    """RMSE [m] of the most probable trajectory at ``steps``: ``(K,)``."""
    _check(mixture, fut, mask, steps)
    return _step_mean(most_probable_error(mixture, fut, mask, rule).square(), mask, steps).sqrt()


def fde(
    mixture: Tensor, fut: Tensor, mask: Tensor, *, steps: Sequence[int], rule: Rule = "last"
) -> Tensor:
    """Mean displacement [m] of the most probable trajectory at ``steps``: ``(K,)``."""
    _check(mixture, fut, mask, steps)
    return _step_mean(most_probable_error(mixture, fut, mask, rule), mask, steps)


def miss_rate(
    mixture: Tensor,
    fut: Tensor,
    mask: Tensor,
    *,
    steps: Sequence[int],
    threshold_m: float = 2.0,
) -> Tensor:
    """Share of entries whose closest component at the step is farther than
    ``threshold_m`` from the truth, at ``steps``: ``(K,)`` in [0, 1]."""
    _check(mixture, fut, mask, steps)
    return _step_mean(min_component_error(mixture, fut) > threshold_m, mask, steps)


def mnll(
    mixture: Tensor,
    fut: Tensor,
    mask: Tensor,
    *,
    steps: Sequence[int],
    sigma_min: float = 0.1,
) -> Tensor:
    """Mean mixture NLL at ``steps`` (sigmas clipped at ``sigma_min`` [m]): ``(K,)``."""
    _check(mixture, fut, mask, steps)
    nll = mixture_nll(mixture, fut, mask, sigma_min=sigma_min, reduction="none")
    return _step_mean(nll, mask, steps)


def ego_mask(agent_mask: Tensor, ego_index: Tensor) -> Tensor:
    """``(B, V)`` bool, True at each scene's ego only.

    ``agent_mask (B, V)`` bool marks real agents, ``ego_index (B,)`` int the ego's slot; an
    ego index out of range or on a padded slot is a ValueError naming the batch row.
    """
    B, V = agent_mask.shape
    if tuple(ego_index.shape) != (B,):
        raise ValueError(f"ego_index: expected shape ({B},), got {tuple(ego_index.shape)}")
    index = ego_index.to(torch.int64)
    out_of_range = (index < 0) | (index >= V)
    if out_of_range.any():
        b = int(torch.nonzero(out_of_range)[0, 0])
        raise ValueError(f"ego_index[{b}] = {int(index[b])}: expected an index in [0, {V})")
    mask = torch.zeros_like(agent_mask, dtype=torch.bool)
    mask[torch.arange(B, device=mask.device), index] = True
    padded = ~agent_mask[torch.arange(B, device=mask.device), index]
    if padded.any():
        b = int(torch.nonzero(padded)[0, 0])
        raise ValueError(
            f"ego_index[{b}] = {int(index[b])} points at a padded agent (agent_mask is False)"
        )
    return mask
