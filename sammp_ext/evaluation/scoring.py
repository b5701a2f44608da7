"""``evaluate``: the paper's indicators (``sammp_ext.metrics.registry.INDICATORS``) at 1-5 s
for trained runs and the constant-velocity Kalman baseline, on one split of a cache, as an
``EvaluationResult``; ``fit_baseline``: the baseline fitted on the training split."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from sammp_ext.baselines import CVKalman, fit_cv_kalman
from sammp_ext.data.batch import SceneBatch
from sammp_ext.data.dataset import SceneDataset, iter_batches
from sammp_ext.errors import SammpError
from sammp_ext.evaluation.result import EvaluationResult, ModelScores
from sammp_ext.inference.track import track_batch
from sammp_ext.metrics import GROUPS, MetricAccumulator, Rule
from sammp_ext.metrics.horizons import check_horizons, whole_seconds
from sammp_ext.metrics.trajectory_set import TrajectorySetAccumulator, trajectory_set_errors
from sammp_ext.progress import progress_bar
from sammp_ext.runs import load_trained, resolve_device
from sammp_ext.runs.agreement import check_run_on_cache
from sammp_ext.trajectories import TrackingParams


def fit_baseline(
    cache: str | Path, *, max_samples: int = 200_000, batch_size: int = 512, progress: bool = True
) -> CVKalman:
    """The CV Kalman baseline with its noise fitted on the cache's training split: on the
    agents of training scenes drawn uniformly at random until ``max_samples`` agents, then
    ``max_samples`` of those (``fit_cv_kalman``). The draw ranks every scene by a hash of
    its recording, ego and frame, so it depends on which scenes the split holds, not on their
    order in the cache.

    The fit is kept for the process (up to ``_FITS_KEPT`` of them), keyed by the cache's
    folder, the bytes of its manifest (which names every file's sha256), those files' sizes and
    modification times, and the arguments: a second ``evaluate`` of the same cache with the
    baseline in one process reuses the fit."""
    key = _fit_key(cache, max_samples, batch_size)
    if key is not None and key in _FITS:
        return _FITS[key]
    fitted = _fit_baseline(cache, max_samples=max_samples, batch_size=batch_size, progress=progress)
    if key is not None:
        while len(_FITS) >= _FITS_KEPT:
            del _FITS[next(iter(_FITS))]
        _FITS[key] = fitted
    return fitted


_FITS_KEPT = 8
_FITS: dict[tuple[Any, ...], CVKalman] = {}


def _fit_key(cache: str | Path, max_samples: int, batch_size: int) -> tuple[Any, ...] | None:
    """The memo's key of a fit: the folder, the manifest's bytes, the size and modification
    time of every file it names, and the arguments; None where the manifest cannot be read
    (the fit then fails, saying why)."""
    root = Path(cache)
    try:
        manifest = (root / "manifest.json").read_bytes()
        files = sorted(json.loads(manifest).get("files") or {})
        stats = tuple((f, st.st_size, st.st_mtime_ns) for f in files for st in [(root / f).stat()])
    except (OSError, ValueError, AttributeError):
        return None
    digest = hashlib.sha256(manifest).hexdigest()
    return str(root.resolve()), digest, stats, max_samples, batch_size


def _fit_baseline(
    cache: str | Path, *, max_samples: int, batch_size: int, progress: bool
) -> CVKalman:
    dataset = SceneDataset(cache, "train")
    if len(dataset) == 0:
        raise SammpError(f"{cache}: the train split is empty; the CV baseline cannot be fitted")
    parts: dict[str, list[np.ndarray]] = {"hist": [], "hist_mask": [], "fut": [], "fut_mask": []}
    taken = 0
    order = np.argsort(_scene_hashes(dataset), kind="stable")
    chunks = [order[i : i + batch_size] for i in range(0, len(order), batch_size)]
    for chunk in progress_bar(chunks, desc="fitting cv", unit="batch", disable=not progress):
        batch = dataset.__getitems__(chunk)
        real = batch.agent_mask.numpy()
        for name in parts:
            parts[name].append(getattr(batch, name).numpy()[real])
        taken += int(real.sum())
        if taken >= max_samples:
            break
    arrays = {k: np.concatenate(v) for k, v in parts.items()}
    dt = 1.0 / dataset.scenes_config.rate_hz
    return fit_cv_kalman(
        arrays["hist"],
        arrays["hist_mask"],
        arrays["fut"],
        arrays["fut_mask"],
        dt=dt,
        max_samples=max_samples,
    )


def _scene_hashes(dataset: SceneDataset) -> np.ndarray:
    """(S,) uint64: a hash of each scene's (recording name, ego id, frame), mixed by
    splitmix64 so that its order is a uniform random permutation of the scenes."""
    names = np.array(
        [
            int.from_bytes(hashlib.sha256(n.encode()).digest()[:8], "little")
            for n in dataset.recording_names
        ],
        dtype=np.uint64,
    )
    with np.errstate(over="ignore"):
        x = names[dataset.recording] if len(names) else np.zeros(len(dataset), np.uint64)
        for value in (dataset.ego_id, dataset.t0):
            x = (x ^ value.astype(np.uint64)) * np.uint64(0x9E3779B97F4A7C15)
            x ^= x >> np.uint64(30)
            x *= np.uint64(0xBF58476D1CE4E5B9)
            x ^= x >> np.uint64(27)
            x *= np.uint64(0x94D049BB133111EB)
            x ^= x >> np.uint64(31)
    return x


def evaluate(
    runs: Sequence[str | Path] = (),
    *,
    cache: str | Path,
    split: str = "test",
    baseline: CVKalman | bool = False,
    batch_size: int = 256,
    max_batches: int = 0,
    device: str = "auto",
    horizons_s: Sequence[float] | None = None,
    trajectories: TrackingParams | bool = False,
    ci: float = 0.0,
    resamples: int = 1000,
    scene_sums: bool = False,
    allow_missing_lanes: bool = False,
    progress: bool = True,
) -> EvaluationResult:
    """Evaluate trained runs (folders or checkpoint files) and, when ``baseline`` is True
    (fitted here on the train split) or a fitted ``CVKalman``, the CV baseline.

    Each run is named by its folder (or checkpoint stem); the baseline is ``cv``. All are
    scored on the same scenes with ``MetricAccumulator`` (exact sums, not batch means).
    ``trajectories`` (True or ``TrackingParams``): also track every run's forecasts by OT
    and score the trajectory sets (minADE, minFDE, MR, and RMSE/FDE of the most probable
    tracked trajectory, beside the component-index rule of the forecast's scores), in
    ``ModelScores.tracked``.
    ``ci`` (a level in (0, 1), e.g. 0.95): also the percentile bootstrap interval over test
    scenes of every indicator and horizon (``resamples``, seed 0), in each ``Scores``;
    ``scene_sums``: also each group's per-scene sums (``Scores.scene_sums``).
    ``horizons_s``: the horizons scored, by default every whole second of the cache's future
    (1..5 s for the NGSIM protocol, 1..3 s for INTERACTION's); one beyond it is a ConfigError.
    """
    if not (ci == 0 or 0 < ci < 1):
        raise SammpError(f"evaluate: ci must be 0 (none) or a level in (0, 1), got {ci}")
    if ci and resamples < 1:
        raise SammpError(f"evaluate: resamples must be >= 1, got {resamples}")
    if not runs and baseline is False:
        raise SammpError("evaluate: give a run, the baseline, or both")
    torch_device = resolve_device(device)
    models: dict[str, tuple[nn.Module, Any]] = {}
    for run in runs:
        path = Path(run)
        name = path.name if path.is_dir() else path.stem
        trained = load_trained(path, map_location=torch_device)
        check_run_on_cache(trained, cache, "evaluate", allow_missing_lanes=allow_missing_lanes)
        models[name] = trained.model, trained.config
    dataset = SceneDataset(cache, split)
    if len(dataset) == 0:
        raise SammpError(f"{cache}: the {split} split holds no scenes; nothing to evaluate")
    # Each lane model sees the lane windows it was trained on (its own [lanes] section).
    lane_sets = {
        name: SceneDataset.for_model(cache, split, cfg)
        for name, (_, cfg) in models.items()
        if cfg.model.lanes
    }
    rate_hz = dataset.scenes_config.rate_hz
    future = dataset.scenes_config.future
    if horizons_s is None:
        horizons_s = whole_seconds(future, rate_hz)
    check_horizons(horizons_s, future, rate_hz, f"evaluate {cache}")
    cv = fit_baseline(cache, progress=progress) if baseline is True else baseline or None

    def accumulator(rule: Rule, sigma_min: float) -> MetricAccumulator:
        return MetricAccumulator(
            horizons_s,
            rate_hz=rate_hz,
            rule=rule,
            sigma_min=sigma_min,
            keep_scenes=ci > 0 or scene_sums,
        )

    accs = {
        n: accumulator(c.evaluation.most_probable, c.model.sigma_min)
        for n, (_, c) in models.items()
    }
    if cv is not None:
        accs["cv"] = accumulator("last", 0.1)
    params = trajectories if isinstance(trajectories, TrackingParams) else TrackingParams()
    set_accs = (
        {n: TrajectorySetAccumulator(horizons_s, rate_hz=rate_hz) for n in models}
        if trajectories is not False
        else {}
    )
    scenes = 0
    with torch.no_grad():
        for batch in iter_batches(
            dataset, batch_size, limit=max_batches, progress=progress, desc=f"evaluating {split}"
        ):
            indices = np.arange(scenes, scenes + len(batch))
            scenes += len(batch)
            on_device = batch.to(torch_device)  # once for every model without lanes
            for name, (model, _) in models.items():
                if name in lane_sets:
                    inputs = lane_sets[name].__getitems__(indices).to(torch_device)
                else:
                    inputs = on_device
                mixture = model(inputs)
                accs[name].update(
                    mixture.cpu(), batch.fut, batch.fut_mask, batch.agent_mask, batch.ego_index
                )
                if name in set_accs:
                    _score_tracks(set_accs[name], mixture, batch, params)
            if cv is not None:
                mixture = cv.predict_batch(batch, batch.fut.shape[2])
                accs["cv"].update(
                    mixture, batch.fut, batch.fut_mask, batch.agent_mask, batch.ego_index
                )
    scored = []
    for name, acc in accs.items():
        groups = {g: acc.scores(g, ci, resamples=resamples, scene_sums=scene_sums) for g in GROUPS}
        tracked = {g: set_accs[name].scores(g) for g in GROUPS} if name in set_accs else {}
        scored.append(ModelScores(name, groups, tracked))
    return EvaluationResult(
        horizons_s=tuple(horizons_s),
        models=tuple(scored),
        split=split,
        scenes=scenes,
        ci=ci,
        resamples=resamples if ci else 0,
    )


def _score_tracks(
    acc: TrajectorySetAccumulator, mixture: torch.Tensor, batch: SceneBatch, params: TrackingParams
) -> None:
    tracked = track_batch(mixture, batch.agent_mask, params)
    b, v = tracked.slots.T
    t = tracked.trajectories
    errors = trajectory_set_errors(
        t.agent, t.probability, t.positions, batch.fut.numpy()[b, v], batch.fut_mask.numpy()[b, v]
    )
    is_ego = v == batch.ego_index.numpy()[b]
    acc.update(errors, batch.fut_mask.numpy()[b, v], ego=is_ego, all=np.ones_like(is_ego))
