"""Mixed precision (``train.precision``): the loss stays in float32 whatever the autocast
dtype, a bf16 forward gives the fp32 loss and gradients within a stated tolerance, nothing
becomes NaN at sigma's clip or with rho at +-1, and bf16 / fp16 runs train (on CPU)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from test_models import LANES, _batch, _model
from test_training import _config, cache  # noqa: F401  (the tiny cache fixture)

from sammp_ext.losses import mixture_nll
from sammp_ext.training import train
from sammp_ext.training.trainer import autocast_dtype


def _nll(model: torch.nn.Module, batch: dict[str, torch.Tensor], dtype: torch.dtype | None):
    mixture_target = torch.Generator().manual_seed(1)
    with torch.autocast("cpu", dtype=dtype or torch.float32, enabled=dtype is not None):
        mixture = model.forecast(**batch)
        target = torch.randn(*mixture.shape[:3], 2, generator=mixture_target) * 5
        mask = batch["agent_mask"][..., None].expand(target.shape[:3])
        return mixture_nll(mixture, target, mask)


def test_the_loss_is_float32_under_bf16_autocast() -> None:
    mixture = torch.zeros(2, 3, 4, 6)
    mixture[..., 2:4] = 1.0
    mixture[..., 5] = 0.25
    with torch.autocast("cpu", dtype=torch.bfloat16):
        loss = mixture_nll(mixture.bfloat16(), torch.zeros(2, 3, 2).bfloat16())
    assert loss.dtype == torch.float32
    # standard normal at its mean, four equal components: -log(1 / (2 pi))
    assert loss.item() == pytest.approx(math.log(2 * math.pi), rel=1e-6)
    double = mixture_nll(mixture.double(), torch.zeros(2, 3, 2, dtype=torch.float64))
    assert double.dtype == torch.float64  # evaluation's float64 stays float64


def test_a_bf16_forward_gives_the_fp32_loss_and_gradients_within_tolerance() -> None:
    model = _model(LANES, seed=4).train()
    batch = _batch(5, b=3, v=6)
    grads = {}
    losses = {}
    for name, dtype in (("fp32", None), ("bf16", torch.bfloat16)):
        model.zero_grad()
        loss = _nll(model, batch, dtype)
        loss.backward()
        losses[name] = loss.item()
        grads[name] = torch.cat(
            [p.grad.flatten() for p in model.parameters() if p.grad is not None]
        )
    # bf16 keeps 8 bits of mantissa: a relative error of a few 1e-3 per operation
    assert losses["bf16"] == pytest.approx(losses["fp32"], rel=2e-2)
    cosine = torch.nn.functional.cosine_similarity(grads["bf16"], grads["fp32"], dim=0)
    assert cosine > 0.99
    assert torch.isfinite(grads["bf16"]).all()


def test_nothing_is_nan_at_sigmas_clip_or_rho_at_one_in_bf16() -> None:
    mixture = torch.zeros(1, 2, 2, 6)
    mixture[..., 2:4] = 1e-3  # far below sigma_min = 0.1
    mixture[..., 0, 4], mixture[..., 1, 4] = 1.0, -1.0  # bf16 rounds 1 - 1e-6 to 1
    mixture[..., 5] = 0.5
    mixture = mixture.bfloat16().requires_grad_()
    target = torch.full((1, 2, 2), 0.05).bfloat16()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        loss = mixture_nll(mixture, target)
    loss.backward()
    assert torch.isfinite(loss) and mixture.grad is not None
    assert torch.isfinite(mixture.grad).all()


@pytest.mark.slow
@pytest.mark.parametrize("precision", ["bf16", "fp16"])
def test_runs_train_in_each_precision(cache: Path, tmp_path: Path, precision: str) -> None:  # noqa: F811
    assert autocast_dtype(precision) in (torch.bfloat16, torch.float16)
    config = _config(
        f"train.precision={precision}", "train.epochs=1", "train.max_batches_per_epoch=4"
    )
    result = train(config, data=cache, out=tmp_path / precision, progress=False)
    assert result.steps == 4 and result.val_mnll is not None and math.isfinite(result.val_mnll)
