"""The held-out locations experiment: SAMMP and its lane variant trained on some locations and
scored on others, on INTERACTION's real roundabouts and intersections or on generated roads.

An experiment file (``configs/interaction/experiment.toml``, ``configs/roads/*.toml``) names
the training config (its ``data.locations`` are the training locations: INTERACTION's
caches split by file, the official validation files being the validation split; generated
roads split by vehicle id, i.e. by time, into train, validation and test), the held-out
locations (alone, or in named groups), the variants and the seeds. ``run_interaction`` then:

1. builds the training cache (simulating generated roads first) and one cache per held-out
   target (every file of its locations);
2. trains every variant x seed (``train_runs``, best checkpoint by the validation MNLL: the
   one selection made, on the training locations' validation files);
3. scores each trained model once on the training locations' validation files (and test
   split, when split by id) and once on each held-out target (``scores/<run>.json``,
   reused when present: nothing is chosen by the held-out scores), and the CV Kalman
   baseline fitted on the training split;
4. writes ``results.json``, ``results.md`` (means over seeds with 95 % t intervals, the
   ``compare`` pairs, lane - base by default, by Welch's interval over seeds) and
   ``results.png``.

Scores (``score_dataset``), at 1, 2 and 3 s, per location and pooled, as the INTERACTION
challenge defines them (``sammp_ext.metrics.interaction``): marginal minADE6, minFDE6 and MR
of each scene's ego (every vehicle is the ego of its own scenes, so every vehicle-second
counts once), K = 6 from the mixture's components and from the OT trajectories (the six
most probable); joint minJointADE6 / FDE6 / MR over every vehicle of the scene with one
component index for all (SAMMP's components are joint modes; OT trajectories are tracked per
agent and have no joint index); the most probable component's FDE; the ego's MNLL; and the
share of the ego's forecast mass off the lanelet polygons (Monte Carlo, ``OFF_ROAD_SAMPLES``
draws per component), beside the ground truth's own share.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import shapely
import torch
from scipy import stats
from torch import Tensor

from lanes.lanelet2 import read_lanelet2
from lanes.sumo_net import read_sumo_net, sumo_drivable_area
from sammp_ext.canvas import new_figure, save_png
from sammp_ext.config import Config, load_config, read_toml
from sammp_ext.data.batch import SceneBatch
from sammp_ext.data.dataset import SceneDataset
from sammp_ext.data.sources.interaction import find_interaction_files, map_file
from sammp_ext.data.sources.sumo import run_locations
from sammp_ext.errors import ConfigError
from sammp_ext.evaluation import fit_baseline
from sammp_ext.inference.track import track_batch
from sammp_ext.io import atomic_write_text
from sammp_ext.losses import mixture_nll
from sammp_ext.metrics.interaction import joint_metrics, marginal_metrics
from sammp_ext.metrics.intervals import seed_interval
from sammp_ext.progress import progress_bar
from sammp_ext.runs import load_trained
from sammp_ext.simulation import build_cache
from sammp_ext.simulation.network import NET_FILE
from sammp_ext.training import train_runs

HORIZONS_S = (1.0, 2.0, 3.0)
K = 6  # modes scored, as the challenge
OFF_ROAD_SAMPLES = 8  # draws per mixture component for the mass off the lanelet polygons
POOLED = "all"  # the key of the scores pooled over locations
VALIDATION = "validation"  # the training locations' official validation files
SEEN_TEST = "seen-test"  # the training locations' test split (split by vehicle id)
MARGINAL = ("min_ade", "min_fde", "mr")
JOINT = ("min_joint_ade", "min_joint_fde", "min_joint_mr")
# every score of a location, each (H,): name -> what it is
SCORES = {
    "min_ade": "minADE6 of the ego, components [m]",
    "min_fde": "minFDE6 of the ego, components [m]",
    "mr": "MR6 of the ego (the challenge's miss), components",
    "ot_min_ade": "minADE6 of the ego, OT trajectories [m]",
    "ot_min_fde": "minFDE6 of the ego, OT trajectories [m]",
    "ot_mr": "MR6 of the ego, OT trajectories",
    "min_joint_ade": "minJointADE6 of the scene [m]",
    "min_joint_fde": "minJointFDE6 of the scene [m]",
    "min_joint_mr": "minJointMR6 of the scene",
    "fde_most_probable": "FDE of the ego's most probable component [m]",
    "mnll": "MNLL of the ego [nats]",
    "off_road": "share of the ego's forecast mass off the lanelet polygons",
    "truth_off_road": "share of the ego's true positions off the lanelet polygons",
}


@dataclass(frozen=True)
class InteractionExperiment:
    """An experiment file, resolved. ``variants``: name -> config overrides."""

    path: Path
    description: str
    config: Path
    held_out: dict[str, tuple[str, ...]]  # target name -> its locations (one, or a group)
    seeds: tuple[int, ...]
    variants: dict[str, tuple[tuple[str, Any], ...]]
    out: Path
    trajectories: bool
    max_scenes: int
    compare: tuple[tuple[str, str], ...] = ()  # (a, b): a - b over seeds (Welch)
    # models trained elsewhere, scored as they are: name -> run folder ("{seed}" the seed)
    as_trained: dict[str, str] = dataclasses.field(default_factory=dict)

    @property
    def held_out_locations(self) -> tuple[str, ...]:
        return tuple(loc for group in self.held_out.values() for loc in group)

    @property
    def models(self) -> tuple[str, ...]:
        """The variants trained here, then the models scored as they were trained."""
        return (*self.variants, *self.as_trained)

    def run_dir(self, model: str, seed: int) -> Path:
        """The run folder of ``model`` at ``seed``: under ``out/runs``, or as_trained's."""
        if model in self.as_trained:
            return self.path.resolve().parents[2] / self.as_trained[model].format(seed=seed)
        return self.out / "runs" / f"{model}-s{seed}"


def load_interaction(path: str | Path) -> InteractionExperiment:
    """Read an experiment file (TOML: ``description``, ``config`` and ``out`` relative to the
    repository root (the file's folder's parent's parent) or absolute, ``held_out``,
    ``seeds``, ``[variants.NAME]`` tables of ``section.key = value`` overrides (``{seed}``
    in a string value is the run's seed: ``train.init = "results/x/runs/lane-s{seed}"``),
    ``trajectories``, ``compare``: pairs ``[a, b]`` of variants compared as a - b over seeds,
    by default lane - base where both exist); a ConfigError names the file and the key.
    ``held_out`` lists locations, each scored alone, or groups ``{name = "unseen",
    locations = [...]}`` scored as one target (one cache) with a row per location.
    ``[as_trained]``: models trained elsewhere (``NAME = "results/x/runs/lane-s{seed}"``,
    run folders relative to the repository root), scored as they are beside the variants
    (a model trained on other data, zero-shot)."""
    path = Path(path)
    raw = read_toml(path, "the experiment file")
    known = {
        "description", "config", "held_out", "seeds", "variants", "out", "trajectories",
        "max_scenes", "compare", "as_trained",
    }  # fmt: skip
    unknown = sorted(set(raw) - known)
    if unknown:
        raise ConfigError(f"{path}: unknown key {unknown[0]!r}; expected one of {sorted(known)}")

    def need(key: str, kind: type, what: str) -> Any:
        if key not in raw or not isinstance(raw[key], kind):
            raise ConfigError(f"{path}: {key}: expected {what}, got {raw.get(key)!r}")
        return raw[key]

    root = path.resolve().parents[2]
    seeds = need("seeds", list, "a list of at least 3 seeds (integers >= 0)")
    if len(seeds) < 3 or not all(isinstance(s, int) and s >= 0 for s in seeds):
        raise ConfigError(f"{path}: seeds: expected at least 3 integers >= 0, got {seeds!r}")
    held_out = need("held_out", list, "a list of location names")
    variants = need("variants", dict, "tables [variants.NAME] of overrides")
    resolved: dict[str, tuple[tuple[str, Any], ...]] = {}
    for name, table in variants.items():
        if not isinstance(table, dict):
            raise ConfigError(f"{path}: variants.{name}: expected a table of overrides")
        resolved[name] = tuple(
            (f"{section}.{key}", value)
            for section, keys in table.items()
            for key, value in (keys.items() if isinstance(keys, dict) else [(None, keys)])
        )
        if any(k.endswith(".None") for k, _ in resolved[name]):
            raise ConfigError(f"{path}: variants.{name}: expected [variants.{name}.SECTION] keys")
    config = root / need("config", str, "the training config's path")
    out = root / need("out", str, "the output folder")
    groups: dict[str, tuple[str, ...]] = {}
    for item in held_out:
        if isinstance(item, str):
            groups[item] = (item,)
        elif (
            isinstance(item, dict)
            and set(item) == {"name", "locations"}
            and isinstance(item["name"], str)
            and isinstance(item["locations"], list)
            and all(isinstance(loc, str) for loc in item["locations"])
        ):
            groups[item["name"]] = tuple(item["locations"])
        else:
            raise ConfigError(
                f'{path}: held_out: expected location names or tables {{name = "...", '
                f"locations = [...]}}, got {item!r}"
            )
    as_trained = raw.get("as_trained", {})
    if not (
        isinstance(as_trained, dict)
        and all(isinstance(v, str) and "{seed}" in v for v in as_trained.values())
        and not set(as_trained) & set(resolved)
    ):
        raise ConfigError(
            f'{path}: as_trained: expected a table NAME = "run folder with {{seed}}", no '
            f"name a variant's, got {as_trained!r}"
        )
    models = {*resolved, *as_trained}
    compare = raw.get("compare")
    if compare is None:
        compare = [["lane", "base"]] if {"lane", "base"} <= set(resolved) else []
    if not isinstance(compare, list) or not all(
        isinstance(pair, list) and len(pair) == 2 and set(pair) <= models for pair in compare
    ):
        raise ConfigError(
            f"{path}: compare: expected pairs [a, b] of models ({', '.join(sorted(models))}), "
            f"got {compare!r}"
        )
    return InteractionExperiment(
        path=path,
        description=str(raw.get("description", "")),
        config=config,
        held_out=groups,
        compare=tuple((str(a), str(b)) for a, b in compare),
        as_trained={str(k): str(v) for k, v in as_trained.items()},
        seeds=tuple(seeds),
        variants=resolved,
        out=out,
        trajectories=bool(raw.get("trajectories", True)),
        max_scenes=_count(raw.get("max_scenes", 0), path),
    )


def _count(value: object, path: Path) -> int:
    if not (isinstance(value, int) and not isinstance(value, bool) and value >= 0):
        raise ConfigError(f"{path}: max_scenes: expected an integer >= 0, got {value!r}")
    return value


def training_config(experiment: InteractionExperiment) -> Config:
    """The training config; a held-out location among its locations is a ConfigError."""
    config = load_config(experiment.config)
    shared = sorted(set(config.data.locations) & set(experiment.held_out_locations))
    if shared or not config.data.locations:
        raise ConfigError(
            f"{experiment.path}: the training config {experiment.config} must name its "
            f"locations (data.locations), none of them held out; got {shared or 'none'}"
        )
    return config


def held_out_config(config: Config, name: str, locations: Sequence[str] = ()) -> Config:
    """The cache config of a held-out target: every file (every split) of its locations
    (``name`` alone by default), the same protocol."""
    return config.replace(
        **{
            "data.locations": list(locations or [name]),
            "data.cache": f"{config.data.cache}-{name}",
        }
    )


def run_config(experiment: InteractionExperiment, variant: str, seed: int) -> Config:
    overrides = {
        key: value.format(seed=seed) if isinstance(value, str) else value
        for key, value in experiment.variants[variant]
    }
    return training_config(experiment).replace(
        **overrides, **{"train.seed": seed, "name": f"{variant}-s{seed}"}
    )


def seen_targets(config: Config) -> dict[str, tuple[Config, tuple[str, ...]]]:
    """The targets on the training locations: their validation files (INTERACTION's split by
    file), or with a split by vehicle id (generated roads: by time) their validation and test
    parts, the test part never used for a choice."""
    if config.scenes.split == "ids":
        return {VALIDATION: (config, ("val",)), SEEN_TEST: (config, ("test",))}
    return {VALIDATION: (config, ("val",))}


# --- scoring ----------------------------------------------------------------------------


class _Sums:
    """Running sums of each score per location and horizon (means = sum / count)."""

    def __init__(self) -> None:
        self.sum: dict[tuple[str, str], np.ndarray] = {}
        self.count: dict[tuple[str, str], np.ndarray] = {}

    def add(self, location: str, name: str, means: np.ndarray, counts: np.ndarray) -> None:
        for where in (location, POOLED):
            key = (where, name)
            ok = counts > 0
            value = np.where(ok, np.nan_to_num(means) * counts, 0.0)
            self.sum[key] = self.sum.get(key, 0.0) + value
            self.count[key] = self.count.get(key, 0.0) + counts

    def means(self) -> dict[str, dict[str, list[float | None]]]:
        out: dict[str, dict[str, list[float | None]]] = {}
        for (where, name), total in self.sum.items():
            count = self.count[(where, name)]
            values = [float(s / c) if c > 0 else None for s, c in zip(total, count, strict=True)]
            out.setdefault(where, {})[name] = values
            out[where].setdefault("count", [float(c) for c in self.count[(where, "min_fde")]])
        return out


def _off_road_share(
    mixture: np.ndarray, origin: np.ndarray, area: shapely.Geometry, rng: np.random.Generator
) -> np.ndarray:
    """``mixture`` (N, M, 6) of N positions, ``origin`` (N, 2) -> (N,) the share of each
    mixture's mass outside ``area``, by ``OFF_ROAD_SAMPLES`` Gaussian draws per component."""
    mu, sx, sy, rho, w = (
        mixture[..., :2], mixture[..., 2], mixture[..., 3], mixture[..., 4], mixture[..., 5]
    )  # fmt: skip
    z = rng.standard_normal((*mu.shape[:2], OFF_ROAD_SAMPLES, 2))
    x = mu[..., None, 0] + sx[..., None] * z[..., 0]
    y = mu[..., None, 1] + sy[..., None] * (
        rho[..., None] * z[..., 0] + np.sqrt(1 - rho[..., None] ** 2) * z[..., 1]
    )
    x, y = x + origin[:, None, None, 0], y + origin[:, None, None, 1]
    off = ~shapely.contains_xy(area, x, y)
    return np.asarray((w * off.mean(-1)).sum(-1) / np.maximum(w.sum(-1), 1e-12))


def score_dataset(
    predict: Callable[[SceneBatch, np.ndarray], Tensor],
    dataset: SceneDataset,
    areas: Mapping[str, shapely.Geometry],
    *,
    trajectories: bool,
    batch_size: int = 256,
    max_scenes: int = 0,
    progress: bool = True,
    desc: str = "scoring",
) -> dict[str, dict[str, list[float | None]]]:
    """The scores of a forecaster over a whole split, per location and pooled (``POOLED``).

    ``predict(batch, indices)`` gives the mixture ``(B, V, T, M, 6)`` of the scenes
    ``indices`` of ``dataset`` (their ``batch``); ``areas``: each location's drivable area
    (for the off-road share; a location without one gets none). Returns location -> score
    name (``SCORES``, plus ``count``, the egos scored) -> its value at each of ``HORIZONS_S``
    (None where nothing was scored). ``max_scenes`` > 0 scores that many scenes at most,
    evenly spaced over the split (every file and location in proportion).
    """
    rate = dataset.scenes_config.rate_hz
    dt = 1.0 / rate
    steps = [round(h * rate) - 1 for h in HORIZONS_S]
    if steps[-1] >= dataset.scenes_config.future:
        raise ConfigError(
            f"{dataset.cache_dir}: horizons {HORIZONS_S} s need {steps[-1] + 1} future steps, "
            f"the scenes have {dataset.scenes_config.future}"
        )
    locations = np.array([name.split("/")[0] for name in dataset.recording_names], dtype=object)
    scene_location = locations[dataset.recording]
    sums = _Sums()
    rng = np.random.default_rng(0)
    order = np.arange(len(dataset))
    if 0 < max_scenes < len(dataset):
        order = np.unique(np.linspace(0, len(dataset) - 1, max_scenes).round().astype(np.int64))
    chunks = [order[i : i + batch_size] for i in range(0, len(order), batch_size)]
    for chunk in progress_bar(chunks, desc=desc, unit="batch", disable=not progress):
        batch = dataset.__getitems__(chunk)
        mixture = predict(batch, chunk).detach().cpu().double()
        _score_batch(sums, mixture, batch, scene_location[chunk], steps, dt, areas, rng)
        if trajectories:
            _score_trajectories(sums, mixture, batch, scene_location[chunk], steps, dt)
    return sums.means()


def _score_batch(
    sums: _Sums,
    mixture: Tensor,
    batch: SceneBatch,
    location: np.ndarray,
    steps: list[int],
    dt: float,
    areas: Mapping[str, shapely.Geometry],
    rng: np.random.Generator,
) -> None:
    mix = mixture.numpy()
    fut, fut_mask, agents = batch.fut.double().numpy(), batch.fut_mask.numpy(), batch.agent_mask
    means = np.moveaxis(mix[..., :2], -2, 2)  # (B, V, M, T, 2)
    nll = mixture_nll(
        mixture[:, 0], batch.fut[:, 0].double(), batch.fut_mask[:, 0], reduction="none"
    )
    best = mix[:, 0, -1, :, 5].argmax(-1)  # the most probable component at the last step
    probable = means[np.arange(len(mix)), 0, best]  # (B, T, 2)
    for where in np.unique(location):
        sel = location == where
        ego, truth, valid = means[sel, 0], fut[sel, 0], fut_mask[sel, 0]
        _add_marginal(sums, where, "", ego, truth, valid, steps, dt)
        joint = joint_metrics(
            means[sel], fut[sel], agents.numpy()[sel], fut_mask[sel], steps=steps, dt=dt
        )
        for name in JOINT:
            sums.add(where, name, joint[name], joint["count"])
        ok = valid[:, steps]  # (b, H)
        counts = ok.sum(0).astype(np.float64)
        error = np.linalg.norm(probable[sel][:, steps] - truth[:, steps], axis=-1)
        sums.add(where, "fde_most_probable", _mean(error, ok), counts)
        sums.add(where, "mnll", _mean(nll.numpy()[sel][:, steps], ok), counts)
        if where in areas:
            origin = batch.origin.numpy()[sel]
            share = np.stack(
                [_off_road_share(mix[sel, 0, s], origin, areas[where], rng) for s in steps], 1
            )
            sums.add(where, "off_road", _mean(share, ok), counts)
            truth_xy = truth[:, steps] + origin[:, None]
            off = ~shapely.contains_xy(areas[where], truth_xy[..., 0], truth_xy[..., 1])
            sums.add(where, "truth_off_road", _mean(off.astype(np.float64), ok), counts)


def _score_trajectories(
    sums: _Sums,
    mixture: Tensor,
    batch: SceneBatch,
    location: np.ndarray,
    steps: list[int],
    dt: float,
) -> None:
    """The egos' K most probable OT trajectories, scored as the components are."""
    ego_only = torch.zeros_like(batch.agent_mask)
    ego_only[:, 0] = True
    tracked = track_batch(mixture, ego_only).trajectories
    offsets = tracked.offsets
    n, t = len(batch), tracked.positions.shape[1]
    pred = np.empty((n, K, t, 2))
    for i in range(n):  # each ego's trajectories, most probable first; fewer than K repeat
        rows = np.arange(offsets[i], offsets[i + 1])[:K]
        pred[i] = tracked.positions[np.resize(rows, K)]
    truth, valid = batch.fut[:, 0].double().numpy(), batch.fut_mask[:, 0].numpy()
    for where in np.unique(location):
        sel = location == where
        _add_marginal(sums, where, "ot_", pred[sel], truth[sel], valid[sel], steps, dt)


def _add_marginal(
    sums: _Sums,
    where: str,
    prefix: str,
    pred: np.ndarray,
    truth: np.ndarray,
    valid: np.ndarray,
    steps: list[int],
    dt: float,
) -> None:
    """The egos' marginal minADE, minFDE and MR of K modes ``pred`` (b, K, T, 2), added as
    ``prefix + name``."""
    marginal = marginal_metrics(pred, truth, valid, steps=steps, dt=dt)
    for name in MARGINAL:
        sums.add(where, prefix + name, marginal[name], marginal["count"])


def _mean(values: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """(b, H) values, (b, H) validity -> (H,) means over the valid (NaN where none)."""
    count = ok.sum(0)
    total = np.where(ok, values, 0.0).sum(0)
    return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def drivable_areas(config: Config, locations: Sequence[str]) -> dict[str, shapely.Geometry]:
    """Each location's drivable area, prepared for fast point tests: INTERACTION's the union
    of its lanelet polygons, from the map the reader finds for it (``map_file``) under
    ``data.raw``; a generated road's the union of its network's lanes
    (``lanes.sumo_net.sumo_drivable_area``)."""
    if config.data.source == "sumo":
        folders = {loc: run for run, loc in run_locations(config.data.raw).items()}
        areas = {}
        for location in locations:
            if location in folders:
                area = sumo_drivable_area(read_sumo_net(folders[location] / NET_FILE))
                shapely.prepare(area)
                areas[location] = area
        return areas
    tracks = {loc: path for loc, _, path in reversed(find_interaction_files(config.data.raw))}
    areas = {}
    for location in locations:
        if location not in tracks:
            continue
        path = map_file(tracks[location], location, config.data.maps_dir)
        if path.is_file():
            area = read_lanelet2(path).drivable_area()
            shapely.prepare(area)
            areas[location] = area
    return areas


# --- the experiment ---------------------------------------------------------------------


@dataclass(frozen=True)
class InteractionResult:
    out: Path
    table: str
    files: tuple[Path, ...]


def run_interaction(
    experiment: InteractionExperiment, *, jobs: int = 2, progress: bool = True
) -> InteractionResult:
    """Prepare, train, score once and summarise (see the module doc)."""
    config = training_config(experiment)
    build_cache(config, progress=progress)
    held = {
        name: held_out_config(config, name, locations)
        for name, locations in experiment.held_out.items()
    }
    for held_config in held.values():
        build_cache(held_config, progress=progress)
    jobs_list = []
    for variant in experiment.variants:
        for seed in experiment.seeds:
            run = run_config(experiment, variant, seed)
            jobs_list.append((run, Path(run.data.cache), experiment.out / "runs" / run.name))
    train_runs(jobs_list, jobs=jobs, progress=progress)
    areas = drivable_areas(config, [*config.data.locations, *experiment.held_out_locations])
    targets = seen_targets(config)
    every_split = ("train", "val", "test") if config.scenes.split == "ids" else ("train", "val")
    targets.update({name: (c, every_split) for name, c in held.items()})
    scores_dir = experiment.out / "scores"
    scores: dict[str, dict[str, Any]] = {}
    for model in experiment.models:
        for seed in experiment.seeds:
            run_dir, name = experiment.run_dir(model, seed), f"{model}-s{seed}"
            if not run_dir.is_dir():
                raise ConfigError(f"{experiment.path}: {model}: no run folder {run_dir}")
            scores[name] = scores_once(
                scores_dir / f"{name}.json",
                targets,
                partial(_score_run, run_dir, areas=areas, experiment=experiment, progress=progress),
            )
    scores["cv"] = scores_once(
        scores_dir / "cv.json",
        targets,
        partial(_score_cv, config, areas=areas, max_scenes=experiment.max_scenes,
                progress=progress),
    )  # fmt: skip
    summary = summarize(experiment, scores)
    table = markdown(experiment, summary)
    files = (
        _write(experiment.out / "results.json", json.dumps(summary, indent=2) + "\n"),
        _write(experiment.out / "results.md", table),
        plot(summary, experiment.out / "results.png"),
    )
    return InteractionResult(experiment.out, table, files)


def _write(path: Path, text: str) -> Path:
    atomic_write_text(path, text)
    return path


def scores_once(
    path: Path, targets: Targets, compute: Callable[[Targets], dict[str, Any]]
) -> dict[str, Any]:
    """A model's scores on ``targets``, each target computed once: the held-out locations are
    scored one time per final model, a rerun reads what was written, and a target added to
    the experiment later (a held-out list filled in) is computed alone and written beside the
    others."""
    found: dict[str, Any] = json.loads(path.read_text()) if path.is_file() else {}
    missing = {name: target for name, target in targets.items() if name not in found}
    if missing:
        found.update(compute(missing))
        _write(path, json.dumps(found, indent=2) + "\n")
    return {name: found[name] for name in targets}


Targets = Mapping[str, tuple[Config, tuple[str, ...]]]  # name -> (cache config, splits)
Predict = Callable[[SceneBatch, np.ndarray], Tensor]


def _score_targets(
    name: str,
    predict: Predict,
    model_config: Config | None,
    targets: Targets,
    areas: Mapping[str, shapely.Geometry],
    *,
    trajectories: bool,
    max_scenes: int,
    progress: bool,
) -> dict[str, Any]:
    """One forecaster's scores on every target, its splits pooled; ``model_config`` the run's
    config (its lane windows), None for the baseline (no lanes)."""
    out: dict[str, Any] = {}
    for target, (config, splits) in targets.items():
        merged = _Merged()
        for split in splits:
            cache = config.data.cache
            dataset = (
                SceneDataset(cache, split)
                if model_config is None
                else SceneDataset.for_model(cache, split, model_config)
            )
            merged.add(
                score_dataset(
                    predict, dataset, areas, trajectories=trajectories, max_scenes=max_scenes,
                    progress=progress, desc=f"{name} {target} {split}",
                )
            )  # fmt: skip
        out[target] = merged.result()
    return out


def _score_run(
    run_dir: Path,
    targets: Targets,
    areas: Mapping[str, shapely.Geometry],
    experiment: InteractionExperiment,
    progress: bool,
) -> dict[str, Any]:
    trained = load_trained(run_dir)
    model = trained.model

    def predict(batch: SceneBatch, indices: np.ndarray) -> Tensor:
        with torch.inference_mode():
            mixture: Tensor = model(batch)
        return mixture

    return _score_targets(
        run_dir.name, predict, trained.config, targets, areas,
        trajectories=experiment.trajectories, max_scenes=experiment.max_scenes,
        progress=progress,
    )  # fmt: skip


def _score_cv(
    config: Config,
    targets: Targets,
    areas: Mapping[str, shapely.Geometry],
    max_scenes: int,
    progress: bool,
) -> dict[str, Any]:
    cv = fit_baseline(config.data.cache, progress=progress)

    def predict(batch: SceneBatch, indices: np.ndarray) -> Tensor:
        return cv.predict_batch(batch, batch.fut.shape[2])

    return _score_targets(
        "cv", predict, None, targets, areas, trajectories=False, max_scenes=max_scenes,
        progress=progress,
    )  # fmt: skip


class _Merged:
    """Scores of several splits pooled by their counts (a held-out location's every file)."""

    def __init__(self) -> None:
        self.parts: list[dict[str, dict[str, list[float | None]]]] = []

    def add(self, scores: dict[str, dict[str, list[float | None]]]) -> None:
        self.parts.append(scores)

    def result(self) -> dict[str, dict[str, list[float | None]]]:
        out: dict[str, dict[str, list[float | None]]] = {}
        for where in {w for part in self.parts for w in part}:
            parts = [p[where] for p in self.parts if where in p]
            counts = [np.asarray(p["count"], dtype=np.float64) for p in parts]
            total = np.sum(counts, axis=0)
            out[where] = {"count": [float(c) for c in total]}
            for name in {n for p in parts for n in p if n != "count"}:
                values = [
                    np.asarray([np.nan if v is None else v for v in p[name]], dtype=np.float64)
                    for p in parts
                    if name in p
                ]
                weights = [c for p, c in zip(parts, counts, strict=True) if name in p]
                num = np.nansum([v * w for v, w in zip(values, weights, strict=True)], axis=0)
                den = np.sum(
                    [np.where(np.isnan(v), 0, w) for v, w in zip(values, weights, strict=True)],
                    axis=0,
                )
                out[where][name] = [
                    float(n / d) if d > 0 else None for n, d in zip(num, den, strict=True)
                ]
        return out


# --- summary ----------------------------------------------------------------------------


def _interval(values: Sequence[float]) -> dict[str, Any]:
    got = seed_interval(values)
    return {"mean": got.mean, "low": got.low, "high": got.high, "n": got.n, "values": list(values)}


def welch_interval(a: Sequence[float], b: Sequence[float], level: float = 0.95) -> dict[str, float]:
    """Welch's interval of mean(a) - mean(b) over seeds, and its p value."""
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    diff = float(x.mean() - y.mean())
    vx, vy = x.var(ddof=1) / len(x), y.var(ddof=1) / len(y)
    se = math.sqrt(vx + vy)
    if se == 0:
        return {"diff": diff, "low": diff, "high": diff, "p": 0.0 if diff else 1.0}
    dof = (vx + vy) ** 2 / (vx**2 / (len(x) - 1) + vy**2 / (len(y) - 1))
    half = float(stats.t.ppf(0.5 + level / 2, dof)) * se
    p = float(2 * stats.t.sf(abs(diff) / se, dof))
    return {"diff": diff, "low": diff - half, "high": diff + half, "p": p}


def difference_key(a: str, b: str) -> str:
    """The summary's key of variant ``a`` minus variant ``b`` (``lane_minus_base``)."""
    return f"{a}_minus_{b}"


def summarize(
    experiment: InteractionExperiment, scores: Mapping[str, Mapping[str, Any]]
) -> dict[str, Any]:
    """Per target and location: each variant's scores over seeds (mean, 95 % t interval), the
    CV baseline's, and the lane variant against the base model (Welch over seeds)."""
    targets = list(scores["cv"])
    out: dict[str, Any] = {
        "experiment": str(experiment.path),
        "seeds": list(experiment.seeds),
        "horizons_s": list(HORIZONS_S),
        "scores": SCORES,
        "targets": {},
    }
    for target in targets:
        per_target: dict[str, Any] = {}
        for where in scores["cv"][target]:
            entry: dict[str, Any] = {"cv": scores["cv"][target][where]}
            for variant in experiment.models:
                runs = [scores[f"{variant}-s{s}"][target][where] for s in experiment.seeds]
                entry[variant] = {
                    name: [
                        _interval([r[name][h] for r in runs])
                        if all(r.get(name) and r[name][h] is not None for r in runs)
                        else None
                        for h in range(len(HORIZONS_S))
                    ]
                    for name in [*SCORES, "count"]
                    if any(name in r for r in runs)
                }
            for a, b in experiment.compare:
                entry[difference_key(a, b)] = {
                    name: [
                        welch_interval(x["values"], y["values"]) if x and y else None
                        for x, y in zip(entry[a][name], entry[b][name], strict=True)
                    ]
                    for name in entry[a]
                    if name in entry[b] and name != "count"
                }
            per_target[where] = entry
        out["targets"][target] = per_target
    return out


TABLE_SCORES = ("min_ade", "min_fde", "mr", "ot_min_fde", "min_joint_fde", "fde_most_probable",
                "mnll", "off_road")  # fmt: skip


def markdown(experiment: InteractionExperiment, summary: Mapping[str, Any]) -> str:
    """The results as markdown tables: per target, location x model, at 3 s (and every
    horizon for the pooled rows)."""
    seeds = ", ".join(map(str, experiment.seeds))
    lines = [
        f"# {experiment.description or 'INTERACTION'}",
        "",
        f"Seeds {seeds}; mean ± 95 % t interval over seeds; CV: the constant-velocity Kalman "
        "baseline (one mode). `lane - base`: Welch's interval over seeds, `*` where it "
        "excludes 0. Generated by `sammp-ext interaction` "
        f"({experiment.path.name}).",
        "",
    ]
    h3 = len(HORIZONS_S) - 1
    for target, per_target in summary["targets"].items():
        title = {
            VALIDATION: "validation split of the training locations",
            SEEN_TEST: "test split of the training locations (seen roads, later traffic)",
        }.get(target, _held_out_title(target, experiment.held_out.get(target, (target,))))
        lines += [f"## {title}", ""]
        header = "| location | model | " + " | ".join(f"{n} 3 s" for n in TABLE_SCORES) + " |"
        lines += [header, "|" + "---|" * (len(TABLE_SCORES) + 2)]
        for where, entry in sorted(per_target.items(), key=lambda kv: kv[0] != POOLED):
            for model in [*experiment.models, "cv"]:
                cells = []
                for name in TABLE_SCORES:
                    value = entry[model].get(name) if model in entry else None
                    cells.append(_cell(value[h3] if value else None, model == "cv"))
                lines.append(f"| {where} | {model} | " + " | ".join(cells) + " |")
            for a, b in experiment.compare:
                differences = entry[difference_key(a, b)]
                cells = [_diff(differences.get(n, [None] * 3)[h3]) for n in TABLE_SCORES]
                lines.append(f"| {where} | {a} - {b} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines) + "\n"


def _held_out_title(target: str, locations: Sequence[str]) -> str:
    if tuple(locations) == (target,):
        return f"held-out location {target} (every file)"
    return f"held-out {target}: {', '.join(locations)} (every file)"


def _cell(value: Any, plain: bool) -> str:
    if value is None:
        return ""
    if plain:
        return f"{value:.3f}"
    if math.isfinite(value["high"] - value["low"]):
        return f"{value['mean']:.3f} ± {(value['high'] - value['low']) / 2:.3f}"
    return f"{value['mean']:.3f}"


def _diff(value: Mapping[str, float] | None) -> str:
    if value is None:
        return ""
    star = "*" if value["high"] < 0 or value["low"] > 0 else ""
    return f"{value['diff']:+.3f}{star}"


def plot(summary: Mapping[str, Any], path: Path) -> Path:
    """minFDE6 and MR at 3 s per target (pooled over its locations): each variant (mean and
    interval over seeds) and CV."""
    targets = list(summary["targets"])
    fig = new_figure((12, 4.2))
    h3 = len(HORIZONS_S) - 1
    for k, (name, label) in enumerate((("min_fde", "minFDE6 at 3 s [m]"), ("mr", "MR6 at 3 s"))):
        ax = fig.add_subplot(1, 2, k + 1)
        models = [m for m in next(iter(summary["targets"].values()))[POOLED] if "_minus_" not in m]
        width = 0.8 / len(models)
        for j, model in enumerate(models):
            xs, ys, errs = [], [], []
            for i, target in enumerate(targets):
                entry = summary["targets"][target][POOLED].get(model, {})
                value = entry.get(name)
                if not value or value[h3] is None:
                    continue
                v = value[h3]
                xs.append(i + (j - (len(models) - 1) / 2) * width)
                if isinstance(v, dict):
                    ys.append(v["mean"])
                    errs.append((v["high"] - v["low"]) / 2 if math.isfinite(v["high"]) else 0.0)
                else:
                    ys.append(v)
                    errs.append(0.0)
            ax.bar(xs, ys, width, yerr=errs, label=model, capsize=3)
        ax.set_xticks(range(len(targets)))
        ax.set_xticklabels(
            [t.replace("DR_", "").replace("_", " ") for t in targets], rotation=20, fontsize=8
        )
        ax.set_ylabel(label)
        ax.grid(True, axis="y", color="0.9")
        ax.legend(fontsize=8)
    fig.tight_layout()
    return save_png(fig, path)
