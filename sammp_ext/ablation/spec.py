"""Ablation files: a base config, variants (a grid or a list) and seeds, read with tomllib.

An ablation expands to runs (variant x seed), each a ``Config`` checked by ``load_config``
and by building its model, so that a bad file fails before anything trains. See
docs/ablations.md for the format.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
import re
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from sammp_ext.config import SECTIONS, Config, load_config, parse_override, read_toml
from sammp_ext.errors import ConfigError
from sammp_ext.models import model_for

REPO = Path(__file__).resolve().parents[2]
DEFAULT_OUT = Path("runs") / "ablations"
TOP_KEYS = (
    "base", "name", "description", "seeds", "set", "grid", "variants", "evaluate", "scenarios",
)  # fmt: skip
EVALUATE_KEYS = ("batch_size", "max_batches")
# Keys the ablation sets itself: no [set], variant or --set may.
RESERVED = {
    "name": "the variant's name names its runs",
    "train.seed": "seeds come from the top-level `seeds` list",
}
_FOLDER_SAFE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._=,+-]*")  # no "..", no hidden folders

Overrides = tuple[tuple[str, Any], ...]


@dataclass(frozen=True)
class Variant:
    """One variant: its name (a folder name) and its ``section.key`` overrides."""

    name: str
    overrides: Overrides


class Run(NamedTuple):
    """One training run of an ablation: a variant with a seed, and its resolved config."""

    variant: str
    seed: int
    config: Config


@dataclass(frozen=True)
class EvaluateOptions:
    """How every run is scored: the test split, ``max_batches`` batches of ``batch_size``
    scenes (0 = the whole split); the same scenes for every run."""

    batch_size: int = 256
    max_batches: int = 0


@dataclass(frozen=True)
class Ablation:
    """An ablation file, read and checked. ``common``: the overrides of every variant
    (the file's ``[set]``, then the caller's), applied before the variant's own."""

    path: Path
    name: str
    base: Path
    seeds: tuple[int, ...]
    common: Overrides
    variants: tuple[Variant, ...]
    evaluate: EvaluateOptions = EvaluateOptions()
    description: str = ""
    # With [[scenarios]]: one ablation per scenario (its own base config and data), each run
    # into OUT/SCENARIO; this one then only groups them.
    scenarios: tuple[Ablation, ...] = ()

    @property
    def default_out(self) -> Path:
        """``runs/ablations/NAME`` (relative to the working directory)."""
        return DEFAULT_OUT / self.name

    def config(self, variant: Variant, seed: int) -> Config:
        """The resolved config of ``variant`` with ``train.seed = seed``."""
        overrides = [
            *self.common,
            *variant.overrides,
            ("train.seed", seed),
            ("name", f"{self.name}/{variant.name}/seed-{seed}"),
        ]
        try:
            return load_config(self.base, overrides)
        except ConfigError as exc:
            raise ConfigError(f"{self.path}: variant {variant.name!r}: {exc}") from exc

    def runs(self) -> list[Run]:
        """Every run, variant by variant in file order, each over ``seeds``."""
        return [Run(v.name, s, self.config(v, s)) for v in self.variants for s in self.seeds]


def _flatten(table: Mapping[str, Any], where: str) -> Overrides:
    """``{"model": {"heads": 4}}`` or ``{"model.heads": 4}`` -> ``(("model.heads", 4),)``."""
    pairs: list[tuple[str, Any]] = []
    for key, value in table.items():
        if isinstance(value, Mapping):
            for inner, v in value.items():
                if isinstance(v, Mapping):
                    raise ConfigError(f"{where}.{key}.{inner}: expected section.key = value")
                pairs.append((f"{key}.{inner}", v))
        else:
            pairs.append((key, value))
    for key, _ in pairs:
        section, dot, name = key.partition(".")
        if key in RESERVED:
            raise ConfigError(f"{where}.{key}: not allowed here: {RESERVED[key]}")
        if not dot or not name or section not in SECTIONS:
            raise ConfigError(
                f"{where}.{key}: expected section.key with section one of {', '.join(SECTIONS)}"
            )
    return tuple(pairs)


def value_text(value: Any) -> str:
    """A value as the ablation's names and tables show it (booleans as in TOML)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def _auto_name(overrides: Overrides) -> str:
    """``heads=4,lanes=true`` from ``model.heads = 4, model.lanes = true``; other characters
    than ``_FOLDER_SAFE`` ones become ``_``."""
    text = ",".join(f"{k.partition('.')[2]}={value_text(v)}" for k, v in overrides)
    return re.sub(r"[^A-Za-z0-9._=,+-]", "_", text) or "base"


def _grid(table: Any, path: Path) -> list[Variant]:
    if not isinstance(table, Mapping) or not table:
        raise ConfigError(f"{path}: grid: expected a table of section.key = [values, ...]")
    axes = _flatten(table, f"{path}: grid")
    for key, values in axes:
        if not isinstance(values, list) or not values:
            raise ConfigError(
                f"{path}: grid.{key}: expected a non-empty list of values, got {values!r}"
            )
    keys = [k for k, _ in axes]
    combos = itertools.product(*(values for _, values in axes))
    return [Variant(_auto_name(o), o) for o in (tuple(zip(keys, c, strict=True)) for c in combos)]


def _tables(entries: Any, path: Path, key: str) -> Iterator[tuple[str, dict[str, Any]]]:
    """The tables of an array ``[[key]]``, each with its place for messages."""
    if not isinstance(entries, list) or not entries:
        raise ConfigError(f"{path}: {key}: expected a non-empty array of tables [[{key}]]")
    for i, entry in enumerate(entries):
        where = f"{path}: {key}[{i}]"
        if not isinstance(entry, Mapping):
            raise ConfigError(f"{where}: expected a table of name and section.key = value")
        yield where, dict(entry)


def _listed(entries: Any, path: Path) -> list[Variant]:
    variants = []
    for where, entry in _tables(entries, path, "variants"):
        name = entry.pop("name", None)
        overrides = _flatten(entry, where)
        if name is None:
            name = _auto_name(overrides)
        elif not isinstance(name, str) or not _FOLDER_SAFE.fullmatch(name):
            raise ConfigError(
                f"{where}.name: expected a folder name: a letter or digit, then letters, "
                f"digits and ._=,+- only; got {name!r}"
            )
        variants.append(Variant(name, overrides))
    return variants


def _seeds(value: Any, path: Path) -> tuple[int, ...]:
    ok = isinstance(value, list) and value and all(type(s) is int and s >= 0 for s in value)
    if not ok:
        raise ConfigError(
            f"{path}: seeds: expected a non-empty list of integers >= 0, got {value!r}"
        )
    if len(set(value)) != len(value):
        raise ConfigError(f"{path}: seeds: repeated seed in {value!r}")
    return tuple(value)


def _evaluate_options(table: Any, path: Path) -> EvaluateOptions:
    if not isinstance(table, Mapping):
        raise ConfigError(f"{path}: evaluate: expected a table [evaluate]")
    unknown = sorted(set(table) - set(EVALUATE_KEYS))
    if unknown:
        raise ConfigError(
            f"{path}: evaluate: unknown key {unknown[0]!r}; expected one of "
            f"{', '.join(EVALUATE_KEYS)}"
        )
    for key, value in table.items():
        low = 1 if key == "batch_size" else 0
        if type(value) is not int or value < low:
            raise ConfigError(
                f"{path}: evaluate.{key}: expected an integer >= {low}, got {value!r}"
            )
    return EvaluateOptions(**table)


def _resolve_base(value: Any, path: Path) -> Path:
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{path}: base: expected the path of a config file, got {value!r}")
    candidates = [path.parent / value, REPO / value]
    for candidate in candidates:
        if candidate.is_file():
            return Path(os.path.normpath(candidate))
    tried = ", ".join(str(c) for c in candidates)
    raise ConfigError(f"{path}: base: config file {value!r} not found (tried {tried})")


def _check_models(ablation: Ablation, runs: list[Run]) -> None:
    """Build each distinct model once: a bad architecture (heads not dividing feature_size)
    fails here, not after other variants trained."""
    seen = set()
    for run in runs:
        key = (run.config.model, run.config.scenes.future)
        if key in seen:
            continue
        seen.add(key)
        try:
            model_for(run.config)
        except ConfigError as exc:
            raise ConfigError(f"{ablation.path}: variant {run.variant!r}: {exc}") from exc


def _check_one_cache(ablation: Ablation, runs: list[Run]) -> None:
    caches = {run.config.data.cache for run in runs}
    if len(caches) > 1:
        raise ConfigError(
            f"{ablation.path}: data.cache differs between variants ({', '.join(sorted(caches))}); "
            "every variant must be scored on the same cache: set data.cache in [set]"
        )


def _scenarios(entries: Any, path: Path, parent: Ablation, base: Any) -> tuple[Ablation, ...]:
    """``[[scenarios]]``: each a ``name``, an optional ``base`` config (else the file's),
    ``seeds`` (else the file's) and ``description``, and overrides (the file's ``[set]`` and
    ``--set`` apply after them)."""
    out = []
    for where, entry in _tables(entries, path, "scenarios"):
        name = entry.pop("name", None)
        if not isinstance(name, str) or not _FOLDER_SAFE.fullmatch(name):
            raise ConfigError(f"{where}.name: expected a folder name, got {name!r}")
        scenario_base = entry.pop("base", base)
        if scenario_base is None:
            raise ConfigError(f"{where}.base: missing, and the file has no top-level base")
        description = entry.pop("description", "")
        if not isinstance(description, str):
            raise ConfigError(f"{where}.description: expected a string, got {description!r}")
        seeds = _seeds(entry.pop("seeds"), path) if "seeds" in entry else parent.seeds
        out.append(
            dataclasses.replace(
                parent,
                name=f"{parent.name}/{name}",
                base=_resolve_base(scenario_base, path),
                seeds=seeds,
                common=tuple(dict((*_flatten(entry, where), *parent.common)).items()),
                description=description,
            )
        )
    names = [a.name.rsplit("/", 1)[-1] for a in out]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ConfigError(f"{path}: scenarios: name {repeated[0]!r} used twice")
    return tuple(out)


def _check(ablation: Ablation) -> None:
    try:
        load_config(ablation.base, ablation.common)
    except ConfigError as exc:
        raise ConfigError(f"{ablation.path}: {ablation.name}: [set] (or --set): {exc}") from exc
    runs = ablation.runs()
    _check_one_cache(ablation, runs)
    _check_models(ablation, runs)


def load_ablation(path: str | Path, overrides: Iterable[str | tuple[str, Any]] = ()) -> Ablation:
    """Read and check an ablation file. ``overrides`` (``"section.key=value"`` strings or
    pairs, e.g. from ``--set``) apply to every variant, after the file's ``[set]``.

    Every run's config is resolved and its model built here; any fault is a ConfigError
    naming the file and the key.
    """
    path = Path(path)
    raw = read_toml(path, "ablation file")
    unknown = sorted(set(raw) - set(TOP_KEYS))
    if unknown:
        raise ConfigError(
            f"{path}: unknown key {unknown[0]!r}; expected one of {', '.join(TOP_KEYS)}"
        )
    if "base" not in raw and "scenarios" not in raw:
        raise ConfigError(f"{path}: base: missing (the config file the variants start from)")
    if ("grid" in raw) == ("variants" in raw):
        raise ConfigError(f"{path}: expected exactly one of [grid] or [[variants]]")
    name = raw.get("name", path.stem)
    description = raw.get("description", "")
    for key, value in (("name", name), ("description", description)):
        if not isinstance(value, str):
            raise ConfigError(f"{path}: {key}: expected a string, got {value!r}")
    if not _FOLDER_SAFE.fullmatch(name):
        raise ConfigError(f"{path}: name: expected a folder name, got {name!r}")
    common_table = raw.get("set", {})
    if not isinstance(common_table, Mapping):
        raise ConfigError(f"{path}: set: expected a table [set] of section.key = value")
    extra = _flatten(
        dict(parse_override(o) if isinstance(o, str) else o for o in overrides),
        f"{path}: --set",
    )
    variants = _grid(raw["grid"], path) if "grid" in raw else _listed(raw["variants"], path)
    names = [v.name for v in variants]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ConfigError(f"{path}: variants: name {repeated[0]!r} used twice")
    ablation = Ablation(
        path=path,
        name=name,
        base=_resolve_base(raw["base"], path) if "base" in raw else path,
        seeds=_seeds(raw.get("seeds", [0]), path),
        # later keys win: the caller's overrides over the file's [set]
        common=tuple(dict((*_flatten(common_table, f"{path}: set"), *extra)).items()),
        variants=tuple(variants),
        evaluate=_evaluate_options(raw.get("evaluate", {}), path),
        description=description,
    )
    if "scenarios" in raw:
        parts = _scenarios(raw["scenarios"], path, ablation, raw.get("base"))
        for part in parts:
            _check(part)
        return dataclasses.replace(ablation, scenarios=parts)
    _check(ablation)
    return ablation
