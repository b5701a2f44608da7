"""Validation MNLL: the mixture NLL averaged over the valid future steps of all real vehicles
of the validation split (the full indicators come from evaluation)."""

from __future__ import annotations

import torch
from torch import nn
from torch.utils.data import DataLoader

from sammp_ext.config import Config
from sammp_ext.data.batch import SceneBatch
from sammp_ext.data.dataset import SceneDataset
from sammp_ext.progress import progress_bar
from sammp_ext.training.distributed import DistContext
from sammp_ext.training.objective import batch_nll, to_device
from sammp_ext.training.sampler import LoaderSettings, ValBatches, scene_loader


def validation_loader(
    dataset: SceneDataset, config: Config, ctx: DistContext, settings: LoaderSettings
) -> DataLoader[SceneBatch]:
    """This rank's share of the first ``train.max_val_batches`` validation batches (all when
    0), in file order; one loader serves every epoch's validation."""
    tc = config.train
    sampler = ValBatches(
        len(dataset),
        tc.batch_size,
        rank=ctx.rank,
        world_size=ctx.world_size,
        limit=tc.max_val_batches,
    )
    return scene_loader(dataset, sampler, settings=settings)


@torch.no_grad()
def validation_mnll(
    model: nn.Module,
    loader: DataLoader[SceneBatch],
    config: Config,
    ctx: DistContext,
    *,
    progress: bool = True,
) -> float | None:
    """MNLL over ``loader``'s batches (``validation_loader``), summed over ranks; None when
    they hold no valid future step."""
    was_training = model.training
    model.eval()
    totals = torch.zeros(2, dtype=torch.float64, device=ctx.device)
    bar = progress_bar(
        loader, desc="validation", leave=False, disable=not (progress and ctx.is_main)
    )
    for batch in bar:
        batch = to_device(batch, ctx.device)
        nll, count = batch_nll(model, batch, sigma_min=config.model.sigma_min)
        totals += torch.stack([nll.double(), count.double()])
    model.train(was_training)
    nll_sum, count = ctx.all_reduce_sum(totals).tolist()
    return nll_sum / count if count > 0 else None
