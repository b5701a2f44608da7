"""The mixture negative log-likelihood of the paper, the training loss.

For one component with error ``d = (x - mu_x, y - mu_y)``::

    NLL_m = 1/2 * 1/(1 - rho^2) * (dx^2/sx^2 + dy^2/sy^2 - 2 rho dx dy/(sx sy))
            + ln(2 pi sx sy sqrt(1 - rho^2))
    NLL   = -logsumexp_m(ln p_m - NLL_m)

Units are metres, so the NLL is that of a density per m^2.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Literal

import torch
from torch import Tensor

from sammp_ext.errors import ConfigError
from sammp_ext.models.mixture import Mixture, check_shapes, unpack

LOG_2PI = math.log(2.0 * math.pi)

Reduction = Literal["mean", "sum", "none"]


def mixture_nll(
    mixture: Tensor,
    target: Tensor,
    mask: Tensor | None = None,
    *,
    sigma_min: float = 0.1,
    rho_eps: float = 1e-6,
    reduction: Reduction = "mean",
    log_weights: bool = False,
) -> Tensor:
    """Negative log-likelihood of ``target`` under a Gaussian mixture, per (entry, step).

    Args:
        mixture: ``(..., T, M, 6)``, last axis ``[mu_x, mu_y, sigma_x, sigma_y, rho, weight]``
            [m, m, m, m, -, -]; weights are used as given (they should sum to 1 over M).
        target: ``(..., T, 2)`` positions [m]. Entries where ``mask`` is False may hold
            anything, NaN included: they are replaced before any arithmetic, so they
            leak into neither the value nor the gradients.
        mask: ``(..., T)`` bool, True where the target exists; None means all exist.
        sigma_min: standard deviations below this act as this [m] (the paper's clip,
            0.10 m); their gradient is then zero.
        rho_eps: rho is clamped to ``[-1 + rho_eps, 1 - rho_eps]``.
        reduction: ``"none"`` gives ``(..., T)`` with 0 at masked entries; ``"sum"`` the
            sum over valid entries; ``"mean"`` that sum over the number of valid entries
            (the training loss: every valid (agent, step) counts once; 0 when none).
        log_weights: the last field holds log-weights (``log_softmax`` of the decoder's
            logits: what training passes, exact for tiny weights); else weights, whose log
            is taken with a clamp at the dtype's smallest normal number.
    """
    return mixture_loss(
        mixture,
        target,
        mask,
        sigma_min=sigma_min,
        rho_eps=rho_eps,
        reduction=reduction,
        log_weights=log_weights,
        combine=_all_components,
    )


def _all_components(
    parts: Mixture, target: Tensor, mask: Tensor | None, log_joint: Tensor
) -> Tensor:
    return -torch.logsumexp(log_joint, dim=-1)


# (parts, target with masked entries replaced, mask, ln p_m + ln N_m (..., T, M)) -> (..., T)
Combine = Callable[[Mixture, Tensor, Tensor | None, Tensor], Tensor]


def mixture_loss(
    mixture: Tensor,
    target: Tensor,
    mask: Tensor | None,
    *,
    sigma_min: float,
    rho_eps: float,
    reduction: Reduction,
    log_weights: bool,
    combine: Combine,
) -> Tensor:
    """The frame of this package's losses (arguments as in ``mixture_nll``): shapes and options
    checked, at least float32 whatever the autocast precision (float64 stays float64), masked
    targets replaced, each component's joint log-density ``ln p_m + ln N_m`` ``(..., T, M)``,
    then ``combine`` makes it a per-step loss ``(..., T)``, which is reduced."""
    check_shapes(mixture, target, mask)
    _check_options(sigma_min, rho_eps, reduction)
    with torch.autocast(mixture.device.type, enabled=False):
        mixture, target = _at_least_fp32(mixture), _at_least_fp32(target)
        if mask is not None:
            target = torch.where(mask[..., None], target, torch.zeros_like(target))
        parts = unpack(mixture)
        nll_m = _component_nll(parts, target, sigma_min=sigma_min, rho_eps=rho_eps)
        log_joint = _log_weight(parts, log_weights) - nll_m
        return _reduce_steps(combine(parts, target, mask, log_joint), mask, reduction)


def _at_least_fp32(x: Tensor) -> Tensor:
    return x.to(torch.promote_types(x.dtype, torch.float32))


def _check_options(sigma_min: float, rho_eps: float, reduction: Reduction) -> None:
    """Raise ``ConfigError`` for a loss option out of its range."""
    if not sigma_min > 0:
        raise ConfigError(f"sigma_min: expected > 0, got {sigma_min}")
    if not 0 < rho_eps < 1:
        raise ConfigError(f"rho_eps: expected in (0, 1), got {rho_eps}")
    if reduction not in ("mean", "sum", "none"):
        raise ConfigError(f"reduction: expected 'mean', 'sum' or 'none', got {reduction!r}")


def _component_nll(parts: Mixture, target: Tensor, *, sigma_min: float, rho_eps: float) -> Tensor:
    """``(..., T, M)``: each component's Gaussian NLL of ``target`` ``(..., T, 2)`` (finite
    everywhere: masked targets must already be replaced)."""
    d = target.unsqueeze(-2) - parts.mean  # (..., T, M, 2)
    sx = parts.sigma[..., 0].clamp_min(sigma_min)
    sy = parts.sigma[..., 1].clamp_min(sigma_min)
    rho = parts.rho.clamp(-1.0 + rho_eps, 1.0 - rho_eps)
    zx, zy = d[..., 0] / sx, d[..., 1] / sy
    one_minus_rho2 = (1.0 - rho) * (1.0 + rho)
    # The paper's quadratic form as a sum of squares, so rounding cannot make it negative.
    quad = (zx - rho * zy).square() / one_minus_rho2 + zy.square()
    return 0.5 * quad + LOG_2PI + torch.log(sx) + torch.log(sy) + 0.5 * torch.log(one_minus_rho2)


def _log_weight(parts: Mixture, log_weights: bool) -> Tensor:
    """``(..., T, M)`` log-weights: the field itself when it holds them, else its clamped log."""
    weight = parts.weight
    if log_weights:
        return weight
    return torch.log(weight.clamp_min(torch.finfo(weight.dtype).tiny))


def _reduce_steps(nll: Tensor, mask: Tensor | None, reduction: Reduction) -> Tensor:
    """``nll`` ``(..., T)`` zeroed where ``mask`` is False, then reduced (see ``mixture_nll``)."""
    if mask is not None:
        nll = torch.where(mask, nll, torch.zeros_like(nll))
    if reduction == "none":
        return nll
    if reduction == "sum":
        return nll.sum()
    count = nll.numel() if mask is None else mask.sum().clamp_min(1)
    return nll.sum() / count
