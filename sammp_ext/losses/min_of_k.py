"""The minimum-of-K loss: a warm start that gives every component futures of its own.

Under the mixture NLL a component that starts far from every future gets almost no
responsibility, hence almost no gradient, and stays unused; which components die that way
depends on the seed. The minimum-of-K (winner-takes-all) loss trains, for each vehicle, the
component whose mean trajectory is closest to its future (squared distance summed over the
valid steps) as if it were alone, and the weights to pick it::

    k*   = argmin_m sum_t |x_t - mu_{t,m}|^2
    loss = sum_t [NLL_{k*}(x_t) - ln p_{t,k*}]

It bounds the mixture NLL from above at every step (``-ln sum_m p_m N_m <= -ln p_k N_k``),
with equality when component ``k*`` holds all the weight and density.
"""

from __future__ import annotations

import torch
from torch import Tensor

from sammp_ext.losses.mixture_nll import (
    Reduction,
    at_least_fp32,
    check_options,
    component_nll,
    log_weight,
    reduce_steps,
)
from sammp_ext.models.mixture import check_shapes, unpack


def closest_component(mean: Tensor, target: Tensor, mask: Tensor | None) -> Tensor:
    """``(...)`` int64: per entry, the component whose mean trajectory ``(..., T, M, 2)`` is
    closest to ``target`` ``(..., T, 2)`` in squared distance summed over the steps of
    ``mask`` ``(..., T)`` (masked targets must already be replaced); ties go to the lowest
    index."""
    sq = (target.unsqueeze(-2) - mean).square().sum(-1)  # (..., T, M)
    if mask is not None:
        sq = torch.where(mask[..., None], sq, torch.zeros_like(sq))
    return sq.sum(-2).argmin(-1)


def min_of_k_nll(
    mixture: Tensor,
    target: Tensor,
    mask: Tensor | None = None,
    *,
    sigma_min: float = 0.1,
    rho_eps: float = 1e-6,
    reduction: Reduction = "mean",
    log_weights: bool = False,
) -> Tensor:
    """The minimum-of-K loss per (entry, step); arguments and reductions as in
    ``mixture_nll``. The choice of the closest component carries no gradient."""
    check_shapes(mixture, target, mask)
    check_options(sigma_min, rho_eps, reduction)
    with torch.autocast(mixture.device.type, enabled=False):
        mixture, target = at_least_fp32(mixture), at_least_fp32(target)
        if mask is not None:
            target = torch.where(mask[..., None], target, torch.zeros_like(target))
        parts = unpack(mixture)
        best = closest_component(parts.mean.detach(), target, mask)  # (...)
        per_component = component_nll(parts, target, sigma_min=sigma_min, rho_eps=rho_eps)
        per_component = per_component - log_weight(parts, log_weights)  # (..., T, M)
        index = best[..., None, None].expand(*per_component.shape[:-1], 1)
        nll = per_component.gather(-1, index).squeeze(-1)  # (..., T)
        return reduce_steps(nll, mask, reduction)
