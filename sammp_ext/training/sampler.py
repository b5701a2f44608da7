"""Deterministic batch orders: the same batches for a seed and epoch, whatever the process count.

Training batches are *global* batches of ``batch_size`` scenes cut from a permutation seeded by
``(seed, epoch)``; with ``world_size`` processes, rank ``r`` takes positions ``r, r + W, ...``
of each global batch. The union over ranks of one step's batches is thus the single-process
batch of that step, and a resumed run can skip the global batches already done.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import torch
from torch.utils.data import DataLoader, Sampler

from sammp_ext.data.batch import SceneBatch, collate_scenes
from sammp_ext.data.dataset import SceneDataset


def derive_seed(*parts: int) -> int:
    """A 63-bit seed mixed from integers (seed, purpose, epoch, rank ...) by a SeedSequence."""
    return int(np.random.SeedSequence(list(parts)).generate_state(1, np.uint64)[0] >> np.uint64(1))


def epoch_permutation(n: int, seed: int, epoch: int) -> torch.Tensor:
    """``(n,)`` int64 permutation of ``range(n)`` that depends only on (seed, epoch)."""
    generator = torch.Generator().manual_seed(derive_seed(seed, 0, epoch))
    return torch.randperm(n, generator=generator)


def global_batch_count(n: int, batch_size: int, world_size: int = 1, limit: int = 0) -> int:
    """Global batches in one training epoch of ``n`` scenes (``limit`` > 0 caps it).

    With several processes, a last batch with fewer scenes than processes is dropped so
    that every rank gets at least one scene per step.
    """
    count = math.ceil(n / batch_size)
    if world_size > 1 and count and n - (count - 1) * batch_size < world_size:
        count -= 1
    return min(count, limit) if limit > 0 else count


class TrainBatches(Sampler[list[int]]):
    """This rank's share of each global training batch of one epoch, from batch ``start`` on."""

    def __init__(
        self,
        n: int,
        batch_size: int,
        *,
        seed: int,
        epoch: int,
        rank: int = 0,
        world_size: int = 1,
        start: int = 0,
        limit: int = 0,
    ) -> None:
        if batch_size < world_size:
            raise ValueError(
                f"train.batch_size = {batch_size} is the global batch: it must be at least the "
                f"number of processes ({world_size})"
            )
        self.batch_size = batch_size
        self.rank, self.world_size = rank, world_size
        self.total = global_batch_count(n, batch_size, world_size, limit)
        self.start = min(start, self.total)
        self.order = epoch_permutation(n, seed, epoch)

    def __len__(self) -> int:
        return self.total - self.start

    def __iter__(self) -> Iterator[list[int]]:
        for i in range(self.start, self.total):
            batch = self.order[i * self.batch_size : (i + 1) * self.batch_size]
            yield batch[self.rank :: self.world_size].tolist()


class ValBatches(Sampler[list[int]]):
    """Validation batches in file order: the first ``limit`` global batches' scenes (all when
    ``limit`` is 0), dealt to ranks round-robin and cut into batches of ``batch_size / W``."""

    def __init__(
        self, n: int, batch_size: int, *, rank: int = 0, world_size: int = 1, limit: int = 0
    ) -> None:
        stop = min(n, limit * batch_size) if limit > 0 else n
        self.indices = range(rank, stop, world_size)
        self.local_batch = math.ceil(batch_size / world_size)

    def __len__(self) -> int:
        return math.ceil(len(self.indices) / self.local_batch)

    def __iter__(self) -> Iterator[list[int]]:
        for i in range(0, len(self.indices), self.local_batch):
            yield list(self.indices[i : i + self.local_batch])


def scene_loader(
    dataset: SceneDataset,
    batches: Sampler[list[int]],
    *,
    num_workers: int,
    device: torch.device,
    seed: int = 0,
) -> DataLoader[SceneBatch]:
    """The DataLoader of training and validation: whole batches from ``batches`` gathered by
    the dataset at once, pinned for a GPU. Its own generator (seeded with ``seed``) seeds the
    workers, so the global RNG is never drawn from and a resumed run matches."""
    return DataLoader(
        dataset,
        batch_sampler=batches,
        collate_fn=collate_scenes,
        num_workers=num_workers,
        pin_memory=device.type == "cuda",
        generator=torch.Generator().manual_seed(seed),
    )
