"""Models that ship with the library: a forecast without training.

Each shipped model is a slim checkpoint (the weights and the config it was trained with; no
optimizer state) in ``shipped/``, listed in ``shipped/models.toml`` with its size, sha256,
what it was trained on and its card (docs/models.md). ``pretrained_path(NAME)`` checks the
file against the list before anything reads it (a damaged or replaced file is an error
naming it), and the checkpoint is then read weights-only like any run's (``sammp_ext.runs``):
no pickled code runs. ``Forecaster.from_pretrained(NAME)`` and every command's ``--model
NAME`` go through it; ``slim_checkpoint`` writes the file a run would ship as.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

from sammp_ext.config import read_toml
from sammp_ext.data.cache import file_digest
from sammp_ext.errors import SammpError
from sammp_ext.io import atomic_write_text
from sammp_ext.runs.checkpoint import (
    CheckpointError,
    checkpoint_of_run,
    load_checkpoint,
    save_checkpoint,
)

HERE = Path(__file__).parent / "shipped"
INDEX = HERE / "models.toml"
CARDS = "docs/models.md"


@dataclass(frozen=True)
class PretrainedModel:
    """One shipped model: ``name``, its checkpoint ``file`` (in ``shipped/``), ``bytes`` and
    ``sha256`` of that file, a one-line ``description``, the ``trained_on`` data and the
    ``card`` (an anchor of docs/models.md)."""

    name: str
    file: str
    bytes: int
    sha256: str
    description: str
    trained_on: str
    card: str


_FIELDS = ("file", "bytes", "sha256", "description", "trained_on", "card")


def available(index: Path | None = None) -> dict[str, PretrainedModel]:
    """The shipped models by name (``models.toml``: one ``[models.NAME]`` table each;
    ``index`` another such list, for tests and maintainers)."""
    index = index or INDEX
    raw = read_toml(index, "the list of shipped models")
    models = raw.get("models", {})
    if set(raw) - {"models"} or not isinstance(models, dict):
        raise SammpError(f"{index}: expected only [models.NAME] tables")
    out = {}
    for name, entry in models.items():
        missing = [k for k in _FIELDS if k not in entry]
        unknown = sorted(set(entry) - set(_FIELDS))
        if missing or unknown:
            raise SammpError(
                f"{index}: models.{name}: "
                + (f"missing key {missing[0]!r}" if missing else f"unknown key {unknown[0]!r}")
                + f"; expected {', '.join(_FIELDS)}"
            )
        out[name] = PretrainedModel(name=name, **{k: entry[k] for k in _FIELDS})
    return out


def pretrained_path(name: str, index: Path | None = None) -> Path:
    """The checked checkpoint file of shipped model ``name``: an error names an unknown name
    (and the known ones), or a file whose size or sha256 is not the list's."""
    index = index or INDEX
    models = available(index)
    if name not in models:
        known = ", ".join(sorted(models)) or "none"
        raise SammpError(
            f"no shipped model {name!r}; the shipped models: {known} (sammp-ext models)"
        )
    model = models[name]
    path = index.parent / model.file
    if not path.is_file():
        raise CheckpointError(
            f"{path}: the weights of shipped model {name!r} are missing; reinstall"
        )
    size = path.stat().st_size
    if size != model.bytes or file_digest(path) != model.sha256:
        raise CheckpointError(
            f"{path}: the weights of shipped model {name!r} are damaged ({size} bytes, sha256 "
            f"not the {index.name} one, which lists {model.bytes} bytes); reinstall"
        )
    return path


def slim_checkpoint(run: str | Path, out: str | Path) -> Path:
    """Write a run's checkpoint (its ``best.pt``, else ``last.pt``) as a shipped model is:
    weights, config and data protocol, without the optimizer and generator states."""
    checkpoint = load_checkpoint(checkpoint_of_run(run))
    slim = replace(checkpoint, optimizer_state={}, rng=[], epoch_totals={})
    return save_checkpoint(slim, out)


def models_table(index: Path | None = None) -> str:
    """The shipped models as a markdown table (``sammp-ext models``)."""
    rows = ["| name | trained on | what it is | card |", "|---|---|---|---|"]
    for m in available(index).values():
        rows.append(f"| {m.name} | {m.trained_on} | {m.description} | {CARDS}#{m.card} |")
    return "\n".join(rows)


def write_index(models: dict[str, PretrainedModel], index: Path | None = None) -> Path:
    """``models.toml`` for ``models`` (the maintainers' step after ``slim_checkpoint``)."""
    lines = ["# The shipped models (sammp_ext.runs.pretrained); written by write_index, checked."]
    for m in models.values():
        lines += ["", f"[models.{m.name}]"]
        for key in _FIELDS:
            value = getattr(m, key)
            # a JSON string is a TOML basic string
            lines.append(f"{key} = {value if isinstance(value, int) else json.dumps(value)}")
    index = index or INDEX
    atomic_write_text(index, "\n".join(lines) + "\n")
    return index
