"""Training checkpoints: written atomically, read with ``weights_only=True`` only.

A checkpoint holds tensors and plain Python values, never code: the config as nested dicts,
random states as lists and tensors. ``last.pt`` is refreshed during training and at every
epoch end, ``best.pt`` when the validation MNLL improves; both are complete (a run can
resume from either). ``load_model`` rebuilds a trained model for evaluation or prediction.
"""

from __future__ import annotations

import pickle
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from sammp_ext.config import Config, ModelConfig, from_dict, to_dict
from sammp_ext.errors import SammpError
from sammp_ext.io import atomic_path
from sammp_ext.models import model_for

FORMAT = "sammp-ext-checkpoint"
VERSION = 3  # 2: no scheduler state; 3: model.means, scenes.frame
LAST, BEST = "last.pt", "best.pt"

# Keys a resumed run may change: they do not alter the weights it reaches.
RESUMABLE_CHANGES = frozenset(
    {
        "train.epochs",
        "train.device",
        "train.out",
        "train.num_workers",
        "train.threads",
        "train.log_every",
        "train.max_val_batches",
        "train.init",  # the weights come from the checkpoint; the run keeps its own init
    }
)
# [model] keys a fine-tuned run (train.init) may set apart from the run it starts from: they
# change neither the parameters' shapes nor what the weights compute. Any other difference
# (the kind, sizes, heads, layers, input scale) is refused.
INIT_FREE_MODEL_KEYS = frozenset({"model.dropout", "model.sigma_min", "model.most_probable"})
# Sections that define the experiment a resumed run continues ([data] holds paths only).
RESUME_SECTIONS = ("model", "train", "scenes", "lanes")


class CheckpointError(SammpError):
    """A checkpoint is missing, unreadable or not one of this library's."""


class CheckpointMismatch(CheckpointError):
    """A checkpoint was written for another model kind or config than the one asked for."""


def model_kind(config: ModelConfig) -> str:
    """The model family a config builds: ``sammp`` or its lane-attention variant."""
    return "sammp-lanes" if config.lanes else "sammp"


@dataclass(frozen=True)
class Checkpoint:
    """One training state. ``epoch`` is the epoch in progress and ``batch_in_epoch`` the global
    batches of it already done (0 at an epoch end, when ``epoch`` epochs are complete)."""

    config: Config
    model_state: dict[str, torch.Tensor]
    optimizer_state: dict[str, Any]
    rng: list[dict[str, Any]]  # per rank, see sammp_ext.training.rng
    epoch: int
    batch_in_epoch: int
    step: int
    val_mnll: float | None  # validation MNLL of the last finished epoch
    best_val_mnll: float | None
    elapsed_s: float  # training wall time so far, over all sessions of the run
    agent_samples: int  # real vehicles seen in training batches so far
    epoch_totals: dict[str, float]  # sums over the epoch in progress (for its metrics line)
    # the training cache's fingerprint and protocol (sammp_ext.agreement.data_identity);
    # None in checkpoints written before it was recorded
    data: dict[str, Any] | None = None
    path: Path | None = None  # where it was read from

    @property
    def model_kind(self) -> str:
        return model_kind(self.config.model)

    def payload(self) -> dict[str, Any]:
        """The plain dict that ``torch.save`` writes."""
        return {
            "format": FORMAT,
            "version": VERSION,
            "model_kind": self.model_kind,
            "config": to_dict(self.config),
            "model": self.model_state,
            "optimizer": self.optimizer_state,
            "rng": self.rng,
            "epoch": self.epoch,
            "batch_in_epoch": self.batch_in_epoch,
            "step": self.step,
            "val_mnll": self.val_mnll,
            "best_val_mnll": self.best_val_mnll,
            "elapsed_s": self.elapsed_s,
            "agent_samples": self.agent_samples,
            "epoch_totals": self.epoch_totals,
            "data": self.data,
        }


def save_checkpoint(checkpoint: Checkpoint, path: str | Path) -> Path:
    """Write ``checkpoint`` to ``path`` through a synced temporary file and a rename, so that
    a kill at any moment leaves the previous file or the new one, never a torn one."""
    path = Path(path)
    with atomic_path(path, sync=True) as tmp:
        torch.save(checkpoint.payload(), tmp)
    return path


_REQUIRED = (
    "model_kind", "config", "model", "optimizer", "rng", "epoch", "batch_in_epoch",
    "step", "val_mnll", "best_val_mnll", "elapsed_s", "agent_samples", "epoch_totals",
)  # fmt: skip


def load_checkpoint(path: str | Path, *, map_location: str | torch.device = "cpu") -> Checkpoint:
    """Read a checkpoint written by ``save_checkpoint`` (tensors and plain values only)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no checkpoint file there")
    try:
        raw = torch.load(path, map_location=map_location, weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError) as exc:
        raise CheckpointError(
            f"{path}: cannot read it as a weights-only checkpoint (torch.load with "
            f"weights_only=True refused it or the file is damaged): {exc}"
        ) from exc
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a sammp-ext training checkpoint (no format {FORMAT!r})")
    if raw.get("version") != VERSION:
        raise CheckpointError(
            f"{path}: checkpoint version {raw.get('version')!r}, this library reads {VERSION}"
        )
    missing = [k for k in _REQUIRED if k not in raw]
    if missing:
        raise CheckpointError(f"{path}: checkpoint lacks key {missing[0]!r}")
    config = from_dict(raw["config"], f"{path} (stored config)")
    if raw["model_kind"] != model_kind(config.model):
        raise CheckpointError(
            f"{path}: model_kind {raw['model_kind']!r} disagrees with its stored config "
            f"(model.lanes = {config.model.lanes})"
        )
    return Checkpoint(
        config=config,
        model_state=raw["model"],
        optimizer_state=raw["optimizer"],
        rng=list(raw["rng"]),
        epoch=int(raw["epoch"]),
        batch_in_epoch=int(raw["batch_in_epoch"]),
        step=int(raw["step"]),
        val_mnll=raw["val_mnll"],
        best_val_mnll=raw["best_val_mnll"],
        elapsed_s=float(raw["elapsed_s"]),
        agent_samples=int(raw["agent_samples"]),
        epoch_totals=dict(raw["epoch_totals"]),
        data=raw.get("data"),
        path=path,
    )


def _section_differences(section: str, old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    return [
        f"{section}.{key}: checkpoint {old.get(key)!r}, config {new.get(key)!r}"
        for key in sorted(set(old) | set(new))
        if old.get(key) != new.get(key)
    ]


def config_differences(saved: Config, current: Config, sections: tuple[str, ...]) -> list[str]:
    """``"section.key: checkpoint A, config B"`` for every key of ``sections`` that differs."""
    a, b = to_dict(saved), to_dict(current)
    return [d for s in sections for d in _section_differences(s, a[s], b[s])]


def _mismatch(checkpoint: Checkpoint, what: str, diffs: list[str]) -> CheckpointMismatch:
    return CheckpointMismatch(
        f"{checkpoint.path}: checkpoint does not match {what}: " + "; ".join(diffs)
    )


def check_model_config(checkpoint: Checkpoint, config: ModelConfig) -> None:
    """Refuse a checkpoint of another model kind or architecture than ``config``."""
    expected = model_kind(config)
    if checkpoint.model_kind != expected:
        raise _mismatch(
            checkpoint,
            "the model asked for",
            [f"model kind: checkpoint {checkpoint.model_kind!r}, config {expected!r}"],
        )
    diffs = _section_differences("model", asdict(checkpoint.config.model), asdict(config))
    if diffs:
        raise _mismatch(checkpoint, "the model asked for", diffs)


def check_resumable(checkpoint: Checkpoint, config: Config) -> None:
    """Refuse to resume from a checkpoint of another experiment: model kind, architecture,
    training hyperparameters, scene protocol or lane windows (all but RESUMABLE_CHANGES)."""
    check_model_config(checkpoint, config.model)
    diffs = [
        d
        for d in config_differences(checkpoint.config, config, RESUME_SECTIONS)
        if d.split(":", 1)[0] not in RESUMABLE_CHANGES
    ]
    if diffs:
        raise _mismatch(checkpoint, "the config of the run to resume", diffs)


def check_init(checkpoint: Checkpoint, config: ModelConfig, run_dir: str | Path) -> None:
    """Refuse to start the run ``run_dir`` of model ``config`` from ``checkpoint``'s weights
    (``train.init``) unless kind and architecture agree (all but INIT_FREE_MODEL_KEYS)."""
    init, this = asdict(checkpoint.config.model), asdict(config)
    diffs = [
        f"model.{key}: init {init.get(key)!r}, this run {this.get(key)!r}"
        for key in sorted(set(init) | set(this))
        if init.get(key) != this.get(key) and f"model.{key}" not in INIT_FREE_MODEL_KEYS
    ]
    if checkpoint.model_kind != model_kind(config):
        diffs.insert(
            0, f"model kind: init {checkpoint.model_kind!r}, this run {model_kind(config)!r}"
        )
    if diffs:
        raise CheckpointMismatch(
            f"train.init: the model of {checkpoint.path} does not match the model of the run "
            f"{run_dir}: " + "; ".join(diffs)
        )


def load_state(model: nn.Module, checkpoint: Checkpoint) -> None:
    """Load the checkpoint's weights into ``model``; a shape or name mismatch is a
    CheckpointMismatch naming the offending parameters."""
    try:
        model.load_state_dict(checkpoint.model_state)
    except RuntimeError as exc:
        raise CheckpointMismatch(
            f"{checkpoint.path}: its weights do not fit a {checkpoint.model_kind} model "
            f"built from its own config: {exc}"
        ) from exc


def checkpoint_of_run(run_dir_or_checkpoint: str | Path) -> Path:
    """A checkpoint file itself, or a run folder's ``best.pt`` (else its ``last.pt``)."""
    path = Path(run_dir_or_checkpoint)
    if not path.is_dir():
        return path
    for name in (BEST, LAST):
        if (path / name).is_file():
            return path / name
    raise CheckpointError(f"{path}: run folder holds neither {BEST} nor {LAST}")


def load_model(
    run_dir_or_checkpoint: str | Path, *, map_location: str | torch.device = "cpu"
) -> tuple[nn.Module, Config]:
    """The trained model (in eval mode, on ``map_location``) and the config it was trained with,
    from a checkpoint file or a run folder (its ``best.pt``, else ``last.pt``)."""
    checkpoint = load_checkpoint(checkpoint_of_run(run_dir_or_checkpoint), map_location="cpu")
    config = checkpoint.config
    model = model_for(config)
    load_state(model, checkpoint)
    return model.to(map_location).eval(), config
