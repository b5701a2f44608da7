"""Validation MNLL: the mixture NLL averaged over the valid future steps of all real vehicles
of the validation split (the full indicators come from evaluation)."""

from __future__ import annotations

import torch
from torch import nn
from tqdm import tqdm

from sammp_ext.config import Config
from sammp_ext.data.dataset import SceneDataset
from sammp_ext.training.distributed import DistContext
from sammp_ext.training.objective import batch_nll, to_device
from sammp_ext.training.sampler import ValBatches, scene_loader


@torch.no_grad()
def validation_mnll(
    model: nn.Module,
    dataset: SceneDataset,
    config: Config,
    ctx: DistContext,
    *,
    progress: bool = True,
) -> float | None:
    """MNLL over the first ``train.max_val_batches`` batches (all when 0), summed over ranks;
    None when they hold no valid future step."""
    tc = config.train
    sampler = ValBatches(
        len(dataset),
        tc.batch_size,
        rank=ctx.rank,
        world_size=ctx.world_size,
        limit=tc.max_val_batches,
    )
    loader = scene_loader(dataset, sampler, num_workers=tc.num_workers, device=ctx.device)
    was_training = model.training
    model.eval()
    totals = torch.zeros(2, dtype=torch.float64, device=ctx.device)
    bar = tqdm(loader, desc="validation", leave=False, disable=not (progress and ctx.is_main))
    for batch in bar:
        batch = to_device(batch, ctx.device)
        nll, count = batch_nll(model, batch, sigma_min=config.model.sigma_min)
        totals += torch.stack([nll.double(), count.double()])
    model.train(was_training)
    nll_sum, count = ctx.all_reduce_sum(totals).tolist()
    return nll_sum / count if count > 0 else None
