"""``train``: SAMMP on the mixture NLL with Adam, resumable, on one or many processes.

A run folder ``RUN/`` holds ``config.toml`` (the resolved config), ``metrics.jsonl``,
``last.pt`` (every ``train.log_every`` steps and every epoch end) and ``best.pt`` (the epoch
of lowest validation MNLL). ``train.batch_size`` is the global batch: under ``torchrun``
each of the N processes takes 1/N of every batch and the gradients are averaged (DDP).
The loss of a step is the NLL summed over the valid future steps of all real vehicles of the
global batch divided by their global count, so N processes take the same steps as one.
A resumed run (``resume=True``) reaches the same weights as an uninterrupted one. A new run
with ``train.init`` (fine-tuning) starts from another run's weights, with a fresh optimiser
and learning-rate schedule.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import torch
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader

from sammp_ext.config import Config, write_config
from sammp_ext.data.batch import SceneBatch
from sammp_ext.data.dataset import SceneDataset
from sammp_ext.errors import ConfigError, DataError, SammpError
from sammp_ext.io import check_folder_path, folder_lock
from sammp_ext.models import model_for
from sammp_ext.progress import progress_bar
from sammp_ext.runs.agreement import (
    check_protocol,
    check_same_data,
    check_training_data,
    data_identity,
)
from sammp_ext.runs.checkpoint import (
    BEST,
    LAST,
    Checkpoint,
    CheckpointError,
    CheckpointMismatch,
    checkpoint_of_run,
    load_checkpoint,
    load_state,
    save_checkpoint,
)
from sammp_ext.runs.metrics_log import MetricsLog
from sammp_ext.training.distributed import DistContext, distributed
from sammp_ext.training.objective import batch_nll, to_device
from sammp_ext.training.resume import check_init, check_resumable
from sammp_ext.training.rng import capture_rng, restore_rng, seed_all
from sammp_ext.training.sampler import (
    TrainBatches,
    derive_seed,
    global_batch_count,
    loader_settings,
    scene_loader,
)
from sammp_ext.training.schedule import learning_rate
from sammp_ext.training.validation import validation_loader, validation_mnll

# Purposes mixed into derived seeds, so that no two random streams coincide.
_SEED_DROPOUT, _SEED_LOADER, _SEED_RESUMED_RANK = 1, 2, 3


def autocast_dtype(precision: str) -> torch.dtype | None:
    """The autocast dtype of ``train.precision`` (None: plain float32)."""
    return {"fp32": None, "bf16": torch.bfloat16, "fp16": torch.float16}[precision]


def precision_autocast(precision: str, device_type: str) -> torch.autocast:
    """The autocast context of a training forward in ``train.precision`` (off for fp32)."""
    dtype = autocast_dtype(precision)
    return torch.autocast(device_type, dtype=dtype or torch.float32, enabled=dtype is not None)


def compiled(model: nn.Module, backend: str, device: torch.device) -> nn.Module:
    """``torch.compile(model, backend=backend)`` (``train.compile``). An unknown backend is a
    ConfigError; inductor on a CPU without a C++ compiler falls back to the uncompiled model
    with a warning that says so (it would fail at the first step otherwise)."""
    import torch._dynamo

    known = torch._dynamo.list_backends(exclude_tags=())
    if backend not in known:
        raise ConfigError(
            f"train.compile_backend: {backend!r} is not a torch.compile backend here; "
            f"expected one of {', '.join(sorted(known))}"
        )
    if (
        backend == "inductor"
        and device.type == "cpu"
        and not any(shutil.which(cc) for cc in ("g++", "c++", "clang++"))
    ):
        warnings.warn(
            "train.compile: inductor needs a C++ compiler on a CPU and none is on PATH; "
            "training the uncompiled model (install g++, or set train.compile_backend = "
            '"aot_eager")',
            stacklevel=2,
        )
        return model
    return cast(nn.Module, torch.compile(model, backend=backend))


class TrainingDiverged(SammpError):
    """The loss or the gradient norm became NaN or infinite; the last good checkpoint stays."""


@dataclass
class TrainResult:
    """What ``train`` did. ``samples_per_s``: real vehicles per second of this session's
    training loops (data loading, steps, logging and mid-epoch checkpoints included,
    validation excluded)."""

    run_dir: Path
    epochs: int  # epochs complete
    steps: int  # optimiser steps so far
    val_mnll: float | None  # validation MNLL of the last epoch
    best_val_mnll: float | None
    elapsed_s: float  # training wall time of the run, over all its sessions
    agent_samples: int  # real vehicles seen in training batches, over all sessions
    samples_per_s: float
    model: nn.Module = field(repr=False)  # the trained model (last weights), in eval mode

    @property
    def last_checkpoint(self) -> Path:
        return self.run_dir / LAST

    @property
    def best_checkpoint(self) -> Path | None:
        path = self.run_dir / BEST
        return path if path.is_file() else None

    def summary(self) -> str:
        def fmt(v: float | None) -> str:
            return "n/a" if v is None else f"{v:.4f}"

        # A run found finished trains nothing in this session: no rate to give.
        rate = f" ({self.samples_per_s:.0f} agent-samples/s)" if self.samples_per_s > 0 else ""
        return (
            f"{self.run_dir}: {self.epochs} epochs, {self.steps} steps in {self.elapsed_s:.1f} s"
            f"{rate}; validation MNLL last {fmt(self.val_mnll)}, best {fmt(self.best_val_mnll)}"
        )


@dataclass(frozen=True)
class _StepStats:
    """One step over all ranks: NLL sum, valid future steps, real vehicles, gradient norm."""

    nll: float
    count: float
    agents: float
    grad_norm: float


@dataclass
class _Totals:
    """Sums over a span of steps: NLL, valid future steps, real vehicles, gradient norms
    (before clipping), steps and loop seconds."""

    nll: float = 0.0
    count: float = 0.0
    agents: float = 0.0
    grad_norm: float = 0.0
    steps: int = 0
    seconds: float = 0.0

    def add(self, step: _StepStats) -> None:
        self.nll += step.nll
        self.count += step.count
        self.agents += step.agents
        self.grad_norm += step.grad_norm
        self.steps += 1

    @property
    def loss(self) -> float | None:
        return self.nll / self.count if self.count > 0 else None

    @property
    def mean_grad_norm(self) -> float | None:
        return self.grad_norm / self.steps if self.steps else None

    @property
    def rate(self) -> float:
        return self.agents / self.seconds if self.seconds > 0 else 0.0


def _open_datasets(cache: Path, config: Config) -> tuple[SceneDataset, SceneDataset]:
    train_set, val_set = (
        SceneDataset.for_model(cache, split, config) for split in ("train", "val")
    )
    if len(train_set) == 0:
        raise DataError(f"{cache}: the train split holds no scenes; nothing to train on")
    return train_set, val_set


def _find_resume_point(run_dir: Path, config: Config, resume: bool) -> Checkpoint | None:
    last = run_dir / LAST
    if not last.is_file():
        if resume:
            print(f"sammp-ext train: no {last} to resume; starting a new run", file=sys.stderr)
        return None
    if not resume:
        raise ConfigError(
            f"{run_dir}: already holds a training run ({LAST}); pass --resume to continue it, "
            "or choose another --out"
        )
    checkpoint = load_checkpoint(last)
    check_resumable(checkpoint, config)
    return checkpoint


@dataclass(frozen=True)
class _Start:
    """Where a run starts: the checkpoint to resume; else the weights of ``train.init`` and the
    checkpoint file they come from; else nothing (fresh weights)."""

    checkpoint: Checkpoint | None = None
    init_state: dict[str, torch.Tensor] | None = None
    init_path: str = ""
    init_data: dict[str, Any] | None = None  # the init checkpoint's training cache


def _init_checkpoint_path(init: str) -> Path:
    """The checkpoint file ``train.init`` names: a file, or a run folder's best.pt / last.pt."""
    path = Path(init)
    if not path.exists():
        raise CheckpointError(f"train.init: {path}: no run folder or checkpoint file there")
    try:
        return checkpoint_of_run(path)
    except CheckpointError as exc:
        raise CheckpointError(f"train.init: {exc}") from exc


def _init_weights(config: Config, run_dir: Path) -> _Start:
    """The weights a fine-tuned run starts from, checked against its model, their file and
    the data they were trained on."""
    path = _init_checkpoint_path(config.train.init)
    try:
        checkpoint = load_checkpoint(path)
    except CheckpointError as exc:
        raise CheckpointError(f"train.init: {exc}") from exc
    check_init(checkpoint, config.model, run_dir)
    return _Start(init_state=checkpoint.model_state, init_path=str(path), init_data=checkpoint.data)


def _find_start(run_dir: Path, config: Config, resume: bool) -> _Start:
    """Resuming wins over ``train.init``: a run folder holding ``last.pt`` continues from it
    (with ``resume``), whatever ``train.init`` says; the run keeps the init it started from."""
    checkpoint = _find_resume_point(run_dir, config, resume)
    init = config.train.init
    if checkpoint is not None:
        started_from = checkpoint.config.train.init
        try:
            same = bool(init) and str(_init_checkpoint_path(init)) == started_from
        except CheckpointError:
            same = False
        if init and not same:
            print(
                f"sammp-ext train: resuming {run_dir / LAST}; train.init {init!r} is not used "
                f"(the run started from {started_from or 'fresh weights'})",
                file=sys.stderr,
            )
        return _Start(checkpoint=checkpoint)
    if init:
        return _init_weights(config, run_dir)
    return _Start()


class _Run:
    """The state of one training run in this process."""

    def __init__(
        self,
        config: Config,
        ctx: DistContext,
        run_dir: Path,
        progress: bool,
        n_train: int,
        init_state: dict[str, torch.Tensor] | None = None,
    ) -> None:
        self.config, self.ctx, self.run_dir, self.progress = config, ctx, run_dir, progress
        self.data: dict[str, Any] | None = None  # the training cache, recorded in checkpoints
        tc = config.train
        seed_all(tc.seed)
        self.model = model_for(config).to(ctx.device)
        if init_state is not None:  # fine-tuning: every rank loads, before the DDP wrapper
            try:
                self.model.load_state_dict(init_state)
            except RuntimeError as exc:
                raise CheckpointMismatch(
                    f"train.init: the weights of {tc.init} do not fit the model of the run "
                    f"{run_dir}: {exc}"
                ) from exc
        seed_all(derive_seed(tc.seed, _SEED_DROPOUT, ctx.rank))
        self.net: nn.Module = self.model
        if ctx.distributed:
            self.net = DistributedDataParallel(
                self.model,
                device_ids=[ctx.device.index] if ctx.device.type == "cuda" else None,
                find_unused_parameters=config.model.lanes,  # scenes without lanes skip a part
            )
        if tc.compile:
            self.net = compiled(self.net, tc.compile_backend, ctx.device)
        self.optimizer = torch.optim.Adam(
            self.model.parameters(), lr=tc.lr, weight_decay=tc.weight_decay
        )
        # fp16 gradients underflow without loss scaling; bf16 has fp32's range and needs none.
        # The scale restarts on resume (it settles within a few steps).
        self.scaler = torch.amp.GradScaler(ctx.device.type, enabled=tc.precision == "fp16")
        self.steps_per_epoch = global_batch_count(
            n_train, tc.batch_size, ctx.world_size, tc.max_batches_per_epoch
        )
        self.epoch = self.batch_in_epoch = self.step = self.agent_samples = 0
        self.val: float | None = None
        self.best: float | None = None
        self.epoch_totals = _Totals()
        self.elapsed_before = 0.0
        self.started = time.monotonic()
        self.saved_step: int | None = None  # step of the last checkpoint in last.pt
        processes = int(os.environ.get("LOCAL_WORLD_SIZE", "1"))  # torchrun's, on this machine
        self.loader_settings = loader_settings(tc, ctx.device, processes=processes)
        # one sampler and loader for all epochs, so that loader workers persist
        self.train_batches: TrainBatches | None = None
        self.train_loader: DataLoader[SceneBatch] | None = None

    # -- checkpoints -------------------------------------------------------------------------

    def restore(self, checkpoint: Checkpoint) -> None:
        load_state(self.model, checkpoint)
        self.optimizer.load_state_dict(checkpoint.optimizer_state)
        rank = self.ctx.rank
        if rank < len(checkpoint.rng):
            restore_rng(checkpoint.rng[rank], self.ctx.device)
        else:  # resumed on more processes than the checkpoint was written by
            seed_all(derive_seed(self.config.train.seed, _SEED_RESUMED_RANK, checkpoint.step, rank))
        self.epoch, self.batch_in_epoch = checkpoint.epoch, checkpoint.batch_in_epoch
        self.step, self.agent_samples = checkpoint.step, checkpoint.agent_samples
        self.val, self.best = checkpoint.val_mnll, checkpoint.best_val_mnll
        self.elapsed_before = checkpoint.elapsed_s
        self.epoch_totals = _Totals(**checkpoint.epoch_totals)  # type: ignore[arg-type]
        self.saved_step = checkpoint.step

    @property
    def elapsed(self) -> float:
        return self.elapsed_before + time.monotonic() - self.started

    def save(self, *names: str) -> None:
        """Write the current state to ``names`` in the run folder (a collective call: every
        rank contributes its random state, rank 0 writes)."""
        rng = self.ctx.all_gather_object(capture_rng(self.ctx.device))
        self.saved_step = self.step
        if not self.ctx.is_main:
            return
        checkpoint = Checkpoint(
            config=self.config,
            model_state=self.model.state_dict(),
            optimizer_state=self.optimizer.state_dict(),
            rng=rng,
            epoch=self.epoch,
            batch_in_epoch=self.batch_in_epoch,
            step=self.step,
            val_mnll=self.val,
            best_val_mnll=self.best,
            elapsed_s=self.elapsed,
            agent_samples=self.agent_samples,
            epoch_totals=vars(self.epoch_totals).copy(),
            data=self.data,
        )
        for name in names:
            save_checkpoint(checkpoint, self.run_dir / name)

    # -- one step ----------------------------------------------------------------------------

    def train_step(self, batch: SceneBatch) -> _StepStats:
        """One optimiser step on this rank's share of a global batch. Raises TrainingDiverged
        before stepping if the loss or the gradient norm is not finite."""
        tc, ctx = self.config.train, self.ctx
        batch = to_device(batch, ctx.device)
        with precision_autocast(tc.precision, ctx.device.type):
            nll, count = batch_nll(
                self.net,
                batch,
                sigma_min=self.config.model.sigma_min,
                min_of_k=self.step < tc.min_of_k_steps,
                min_of_k_weight=tc.min_of_k_weight,
            )
        agents = batch.agent_mask.sum()
        totals = ctx.all_reduce_sum(torch.stack([nll.detach(), count, agents]).double())
        # DDP averages gradients over ranks: scaling by W makes that the union batch's mean.
        scale = (ctx.world_size / totals[1].clamp_min(1.0)).to(nll.dtype)
        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(nll * scale).backward()  # type: ignore[no-untyped-call]
        self.scaler.unscale_(self.optimizer)  # clip the true gradients
        max_norm = tc.grad_clip if tc.grad_clip > 0 else math.inf
        norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), max_norm)
        nll_sum, n_valid, n_agents, grad_norm = torch.cat([totals, norm.double()[None]]).tolist()
        loss = nll_sum / max(n_valid, 1.0)
        # fp16: an overflowing gradient is the scaler's to handle (it skips the step and
        # lowers the scale); only a non-finite loss is divergence there.
        overflow_is_handled = self.scaler.is_enabled()
        if not (math.isfinite(loss) and (math.isfinite(grad_norm) or overflow_is_handled)):
            kept = (
                "no checkpoint was written yet"
                if self.saved_step is None
                else f"the last good checkpoint is {self.run_dir / LAST} (step {self.saved_step})"
            )
            raise TrainingDiverged(
                f"training diverged at epoch {self.epoch + 1}, step {self.step + 1}: loss {loss}, "
                f"gradient norm {grad_norm}; {kept}. Try a lower train.lr or train.grad_clip, "
                "or check the data for bad positions."
            )
        lr = learning_rate(tc, self.step, self.epoch, self.steps_per_epoch)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        self.scaler.step(self.optimizer)  # a plain optimizer.step() unless fp16
        self.scaler.update()
        return _StepStats(nll_sum, n_valid, n_agents, grad_norm)

    # -- epochs ------------------------------------------------------------------------------

    def train_epoch(self, train_set: SceneDataset, log: MetricsLog) -> None:
        tc, ctx = self.config.train, self.ctx
        if self.train_batches is None or self.train_loader is None:
            self.train_batches = TrainBatches(
                len(train_set),
                tc.batch_size,
                seed=tc.seed,
                epoch=self.epoch,
                rank=ctx.rank,
                world_size=ctx.world_size,
                start=self.batch_in_epoch,
                limit=tc.max_batches_per_epoch,
            )
            self.train_loader = scene_loader(
                train_set,
                self.train_batches,
                settings=self.loader_settings,
                seed=derive_seed(tc.seed, _SEED_LOADER),
            )
        else:
            self.train_batches.set_epoch(self.epoch, start=self.batch_in_epoch)
        sampler, loader = self.train_batches, self.train_loader
        bar = progress_bar(
            total=sampler.total,
            initial=sampler.start,
            desc=f"epoch {self.epoch + 1}/{tc.epochs}",
            unit="batch",
            disable=not (self.progress and ctx.is_main),
        )
        window = _Totals()
        tick = time.monotonic()
        for batch in loader:
            stats = self.train_step(batch)
            self.step += 1
            self.batch_in_epoch += 1
            self.agent_samples += int(stats.agents)
            window.add(stats)
            self.epoch_totals.add(stats)
            bar.update()
            if tc.log_every > 0 and self.step % tc.log_every == 0:
                now = time.monotonic()
                window.seconds, tick = now - tick, now
                self.epoch_totals.seconds += window.seconds
                self.log_line(log, "step", window, None)
                bar.set_postfix(loss=f"{window.loss:.3f}", refresh=False)
                if self.batch_in_epoch < sampler.total:  # the epoch end checkpoints itself
                    self.save(LAST)
                window = _Totals()
        self.epoch_totals.seconds += time.monotonic() - tick
        bar.close()

    def log_line(self, log: MetricsLog, kind: str, totals: _Totals, val: float | None) -> None:
        log.write(
            kind=kind,
            epoch=self.epoch + 1,
            step=self.step,
            train_loss=totals.loss,
            val_mnll=val,
            lr=self.optimizer.param_groups[0]["lr"],
            grad_norm=totals.mean_grad_norm,
            elapsed_s=round(self.elapsed, 3),
            samples_per_s=round(totals.rate, 1),
        )

    def end_epoch(self, val: float | None, log: MetricsLog) -> None:
        """Log the epoch, checkpoint (``best.pt`` if it improved)."""
        self.log_line(log, "epoch", self.epoch_totals, val)
        improved = val is not None and (self.best is None or val < self.best)
        self.val = val
        self.best = val if improved else self.best
        self.epoch, self.batch_in_epoch = self.epoch + 1, 0
        self.epoch_totals = _Totals()
        self.save(*((BEST, LAST) if improved else (LAST,)))


def train(
    config: Config,
    *,
    data: Path | None = None,
    out: Path | None = None,
    resume: bool = False,
    init: str | Path | None = None,
    allow_missing_lanes: bool = False,
    progress: bool = True,
) -> TrainResult:
    """Train the model of ``config`` on the scene cache ``data`` (default ``data.cache``) into
    the run folder ``out`` (default ``train.out / name``).

    Under ``torchrun`` every process calls this; rank 0 alone writes files. ``resume``
    continues from ``out/last.pt`` (a new run when there is none); without it an existing
    run folder is refused. ``init`` (default ``train.init``) fine-tunes: a new run starts from
    the weights of that run folder (its best.pt, else last.pt) or checkpoint file, with a
    fresh optimiser and schedule; a run that is resumed ignores it. Raises TrainingDiverged on
    a non-finite loss, CheckpointMismatch when the checkpoint to resume or to start from
    belongs to another model (or, to resume, another config), CheckpointError when it is
    missing or unreadable, DataMismatch (``sammp_ext.runs.agreement``) when a resumed run's cache
    is not the one it started on, when ``init``'s model was trained on scenes of another
    rate, history or horizon, when the config's own scene rate, history or horizon (or a lane
    model's lane tokens) are not the cache's, or when a lane model gets a cache without lanes
    (unless ``allow_missing_lanes``); CacheError when the cache is damaged or its manifest
    edited. The checks of the config against the cache come before anything is written.
    """
    cache = Path(data) if data is not None else Path(config.data.cache)
    run_dir = check_folder_path(
        Path(out) if out is not None else Path(config.train.out) / config.name, "a run folder"
    )
    overrides: dict[str, str] = {"data.cache": str(cache)}
    if init is not None:
        overrides["train.init"] = str(init)
    config = config.replace(**overrides)
    if config.train.threads > 0:
        # Small models on a loaded CPU: spinning thread pools can cost 10x (see docs/training.md)
        torch.set_num_threads(config.train.threads)
    with distributed(config.train.device) as ctx, contextlib.ExitStack() as held:
        # Rank 0 locks the run folder for the whole run (one writer at a time), checks the
        # cache against the config (before anything is written: a refusal leaves no run
        # folder, and the lock file goes with the lock), reads the run folder and the init
        # checkpoint; the others get what it found (or its error), so that only node 0 needs
        # them.
        found: tuple[_Start, SammpError | None] = (_Start(), None)
        if ctx.is_main:
            try:
                held.enter_context(folder_lock(run_dir, "training run"))
                check_training_data(
                    config, cache, f"{run_dir}: train", allow_missing_lanes=allow_missing_lanes
                )
                found = (_find_start(run_dir, config, resume), None)
            except SammpError as exc:
                found = (_Start(), exc)
        start, error = ctx.broadcast_object(found)
        if error is not None:
            raise error
        checkpoint = start.checkpoint
        if checkpoint is not None:  # a resumed run records the init it started from
            config = config.replace(**{"train.init": checkpoint.config.train.init})
        elif start.init_path:  # the checkpoint file actually used
            config = config.replace(**{"train.init": start.init_path})
        train_set, val_set = _open_datasets(cache, config)
        manifest = train_set.manifest
        if checkpoint is not None:
            check_same_data(checkpoint.data, manifest, cache, f"{run_dir}: --resume")
        check_protocol(start.init_data, manifest, cache, f"train.init {start.init_path}")
        run = _Run(config, ctx, run_dir, progress, len(train_set), start.init_state)
        run.data = data_identity(manifest)
        if checkpoint is not None:
            run.restore(checkpoint)
        log = MetricsLog(
            run_dir, enabled=ctx.is_main, resume_step=checkpoint.step if checkpoint else None
        )
        if ctx.is_main:
            write_config(config, run_dir)
        session_agents, session_seconds = 0, 0.0
        val_loader = validation_loader(val_set, config, ctx, run.loader_settings)
        while run.epoch < config.train.epochs:
            agents_before, tick = run.agent_samples, time.monotonic()
            run.train_epoch(train_set, log)
            session_agents += run.agent_samples - agents_before
            session_seconds += time.monotonic() - tick
            val = validation_mnll(run.model, val_loader, config, ctx, progress=progress)
            run.end_epoch(val, log)
        run.model.eval()
        return TrainResult(
            run_dir=run_dir,
            epochs=run.epoch,
            steps=run.step,
            val_mnll=run.val,
            best_val_mnll=run.best,
            elapsed_s=run.elapsed,
            agent_samples=run.agent_samples,
            samples_per_s=session_agents / session_seconds if session_seconds > 0 else 0.0,
            model=run.model,
        )
