"""Evaluation: the CV baseline on exact constant-velocity traffic (closed form: zero error),
a trained run scored through the API equals the metric code applied by hand, JSON layout."""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace
from typing import cast

import numpy as np
import pytest
import torch

from sammp_ext.cli import main
from sammp_ext.config import LanesConfig, ScenesConfig, load_config
from sammp_ext.data.dataset import SceneDataset, iter_batches
from sammp_ext.data.prepare import prepare
from sammp_ext.data.schema import Recording, make_tracks_table
from sammp_ext.evaluation import EvaluationResult, evaluate, fit_baseline, format_table
from sammp_ext.evaluation.scoring import _scene_hashes
from sammp_ext.inference import load_model
from sammp_ext.metrics import GROUPS, MetricAccumulator
from sammp_ext.training import train
from tests.synthetic_tracks import driving

SCENES = ScenesConfig(sample_stride=10)


pytestmark = pytest.mark.usefixtures("one_thread")


def _constant_velocity(vehicles: int = 60) -> Recording:
    """Vehicles at exactly constant velocity, in three lanes, no noise."""
    rng = np.random.default_rng(1)
    parts = []
    for vid in range(1, vehicles + 1):
        start, speed, lane = rng.integers(0, 300), rng.uniform(10, 30), rng.integers(1, 4)
        frame = np.arange(start, start + 120)
        parts.append((np.full(120, vid), frame, (lane - 0.5) * 3.7 + 0 * frame, speed * frame / 10))
    vid, frame, x, y = (np.concatenate(c) for c in zip(*parts, strict=True))
    table = make_tracks_table(
        source="cv",
        recording="cv",
        vehicle_id=vid,
        frame=frame,
        hz=10.0,
        x=x,
        y=y,
        lane_id=np.repeat(rng.integers(1, 4, vehicles), 120),
    )
    return Recording(name="cv", hz=10.0, tracks=table)


def test_cv_baseline_is_exact_on_constant_velocity(tmp_path: Path) -> None:
    # deo_compat: neighbours keep full histories (one seen point gives no velocity)
    scenes = ScenesConfig(sample_stride=10, deo_compat=True)
    cache = tmp_path / "cache"
    prepare([_constant_velocity()], cache, scenes, LanesConfig(), sources=[], progress=False)
    result = evaluate(cache=cache, split="test", baseline=True, progress=False)
    cv = result.model("cv")
    test = SceneDataset(cache, "test")
    assert test.__getitems__(np.arange(len(test))).agent_mask.sum() > len(test), "no neighbours"
    for group in GROUPS:
        np.testing.assert_allclose(cv.group(group)["rmse"], 0.0, atol=1e-3)
        np.testing.assert_allclose(cv.group(group)["fde"], 0.0, atol=1e-3)
        assert cv.group(group)["mr"] == (0.0,) * 5
    assert result.scenes == len(SceneDataset(cache, "test"))


def test_json_and_table_are_the_accumulators_in_the_former_layout(tmp_path: Path) -> None:
    """``as_json`` of the typed result is, byte for byte, the former JSON written from the
    accumulator's nested dicts (``result()``), scores and intervals, each group; and reads
    back to itself."""
    cache = tmp_path / "cache"
    prepare(
        [driving(vehicles=40, seconds=30.0)],
        cache,
        SCENES,
        LanesConfig(),
        sources=[],
        progress=False,
    )
    cv = fit_baseline(cache, progress=False)
    result = evaluate(
        cache=cache,
        baseline=cv,
        ci=0.9,
        resamples=30,
        batch_size=32,
        scene_sums=True,
        progress=False,
    )
    acc = MetricAccumulator(keep_scenes=True)
    for batch in iter_batches(SceneDataset(cache, "test"), 32, progress=False):
        mixture = cv.predict_batch(batch, batch.fut.shape[2])
        acc.update(mixture, batch.fut, batch.fut_mask, batch.agent_mask, batch.ego_index)
    out = acc.result(0.9, resamples=30)
    keys = ("mnll", "rmse", "fde", "mr")

    def plain(values: list[float]) -> list[float | None]:
        return [float(v) if math.isfinite(v) else None for v in values]

    for group in GROUPS:
        row = {k: plain(out[group][k]) for k in keys}
        row |= {b: {k: plain(out[group][b][k]) for k in keys} for b in ("ci_low", "ci_high")}
        legacy = {
            "horizons_s": [1, 2, 3, 4, 5],
            "split": "test",
            "group": group,
            "rows": {"cv": row},
            "ci": {"level": 0.9, "resamples": 30, "over": "scenes"},
        }
        text = json.dumps(result.as_json(group))
        assert text == json.dumps(legacy)
        assert json.dumps(EvaluationResult.from_json(json.loads(text)).as_json(group)) == text
    table = format_table(result, "all")
    assert f"| MR | cv | {out['all']['mr'][0]:.3f} [{out['all']['ci_low']['mr'][0]:.3f}, " in table
    sums = result.model("cv").group("ego").scene_sums
    assert sums is not None and sums["count"].shape == (result.scenes, 5)


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("evaluation")
    cache = root / "cache"
    recording = driving(vehicles=60, seconds=40.0, centerlines=True)
    prepare([recording], cache, SCENES, LanesConfig(points=6), sources=[], progress=False)
    config = load_config(
        None,
        [
            "name=small",
            "model.lanes=true",
            "model.feature_size=16",
            "model.heads=2",
            "model.decoder_hidden=16",
            "model.n_mix=2",
            "train.epochs=1",
            "train.batch_size=16",
            "train.max_batches_per_epoch=3",
            "train.max_val_batches=1",
        ],
    )
    result = train(config, data=cache, out=root / "small", progress=False)
    return result.run_dir, cache


@pytest.mark.slow
def test_run_equals_metric_code_by_hand(trained: tuple[Path, Path]) -> None:
    run, cache = trained
    result = evaluate([run], cache=cache, split="val", batch_size=7, progress=False)
    model, config = load_model(run)
    dataset = SceneDataset(cache, "val", lanes=True, lanes_config=config.lanes)  # as trained
    acc = MetricAccumulator(sigma_min=config.model.sigma_min, rule=config.evaluation.most_probable)
    batch = dataset.__getitems__(np.arange(len(dataset)))  # one batch: another batching
    with torch.no_grad():
        mixture = model(batch)
    acc.update(mixture, batch.fut, batch.fut_mask, batch.agent_mask, batch.ego_index)
    expected = acc.result()
    for group in GROUPS:
        for key in ("mnll", "rmse", "fde", "mr"):
            np.testing.assert_allclose(
                result.model("small").group(group)[key], expected[group][key], rtol=1e-4, atol=1e-5
            )


@pytest.mark.slow
def test_cli_json_and_table(trained: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    run, cache = trained
    assert main(["evaluate", str(run), "--data", str(cache), "--baseline", "cv", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["horizons_s"] == [1, 2, 3, 4, 5]
    assert set(out["rows"]) == {"small", "cv"}
    for row in out["rows"].values():
        assert set(row) == {"mnll", "rmse", "fde", "mr"}
        assert all(len(v) == 5 for v in row.values())
    assert main(["evaluate", "--data", str(cache), "--baseline", "cv", "--quiet"]) == 0
    table = capsys.readouterr().out
    assert "| MNLL | cv |" in table and "| RMSE (m) | cv |" in table and "small" not in table
    args = ["evaluate", "--data", str(cache), "--baseline", "cv", "--quiet"]
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        assert main([*args, "--group", "ego", "--group", "all", "--threads", "1"]) == 0
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(threads)
    both = capsys.readouterr().out
    assert "ego vehicle" in both and "all agents" in both and both.count("| MNLL | cv |") == 2
    assert main([*args, "--group", "ego", "--group", "all", "--json"]) == 2
    assert "give one --group" in capsys.readouterr().err


def test_format_table_layout(trained: tuple[Path, Path]) -> None:
    run, cache = trained
    text = format_table(evaluate([run], cache=cache, split="val", progress=False))
    header = [line for line in text.splitlines() if line.startswith("| indicator")]
    assert header == ["| indicator | model | 1 s | 2 s | 3 s | 4 s | 5 s |"]


def test_the_scene_hash_tells_apart_the_recording_the_ego_and_the_frame() -> None:
    # four scenes, each pair differing in one field only: 0-1 the frame, 0-2 the ego, 0-3
    # the recording; a hash that ignored any of them would give two equal values
    scenes = SimpleNamespace(
        recording_names=["a", "b"],
        recording=np.array([0, 0, 0, 1]),
        ego_id=np.array([5, 5, 6, 5], dtype=np.int64),
        t0=np.array([100, 110, 100, 100], dtype=np.int64),
    )
    hashes = _scene_hashes(cast(SceneDataset, scenes))
    assert hashes.dtype == np.uint64 and len(set(hashes.tolist())) == 4
    # a function of the scene, not of its position: the same scenes reversed, hashes reversed
    backwards = SimpleNamespace(
        recording_names=["a", "b"],
        recording=scenes.recording[::-1].copy(),
        ego_id=scenes.ego_id[::-1].copy(),
        t0=scenes.t0[::-1].copy(),
    )
    np.testing.assert_array_equal(_scene_hashes(cast(SceneDataset, backwards)), hashes[::-1])
