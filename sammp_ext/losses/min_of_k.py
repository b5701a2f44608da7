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

from sammp_ext.losses.mixture_nll import Reduction, mixture_loss
from sammp_ext.models.mixture import Mixture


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
    return mixture_loss(
        mixture,
        target,
        mask,
        sigma_min=sigma_min,
        rho_eps=rho_eps,
        reduction=reduction,
        log_weights=log_weights,
        combine=_closest_component_only,
    )


def _closest_component_only(
    parts: Mixture, target: Tensor, mask: Tensor | None, log_joint: Tensor
) -> Tensor:
    best = closest_component(parts.mean.detach(), target, mask)  # (...)
    index = best[..., None, None].expand(*log_joint.shape[:-1], 1)
    return -log_joint.gather(-1, index).squeeze(-1)  # (..., T)
