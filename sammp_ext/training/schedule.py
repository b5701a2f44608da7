"""The learning rate at every optimiser step, a pure function of the step (so resume is exact)."""

from __future__ import annotations

import math

from sammp_ext.config import TrainConfig


def learning_rate(train: TrainConfig, step: int, epoch: int, steps_per_epoch: int) -> float:
    """Adam's learning rate for optimiser step ``step`` (0-based), taken in epoch ``epoch``.

    ``cosine``: ``lr * (1 + cos(pi * step / total)) / 2`` over the run's ``epochs *
    steps_per_epoch`` steps, from ``lr`` down towards 0 at the last step. ``exponential``:
    ``lr * lr_decay ** epoch``, constant within an epoch. Either is multiplied by ``(step + 1)
    / warmup_steps`` during the first ``train.warmup_steps`` steps (a linear warm-up).
    """
    warm = min(1.0, (step + 1) / train.warmup_steps) if train.warmup_steps > 0 else 1.0
    if train.lr_schedule == "cosine":
        total = max(train.epochs * steps_per_epoch, 1)
        return warm * train.lr * 0.5 * (1.0 + math.cos(math.pi * min(step, total) / total))
    return warm * train.lr * train.lr_decay**epoch
