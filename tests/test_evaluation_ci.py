"""Bootstrap intervals over scenes in the accumulator and in ``evaluate``: against the
bootstrap applied by hand to per-scene sums, the point estimate inside its interval, and the
JSON and table layout."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from synthetic_tracks import driving

from sammp_ext.baselines import CVKalman
from sammp_ext.cli import main
from sammp_ext.config import LanesConfig, ScenesConfig
from sammp_ext.data.dataset import SceneDataset
from sammp_ext.data.prepare import prepare
from sammp_ext.errors import SammpError
from sammp_ext.evaluation import evaluate, format_table
from sammp_ext.evaluation.scoring import _scene_hashes
from sammp_ext.metrics import MetricAccumulator
from sammp_ext.metrics.bootstrap import bootstrap_ratio_interval


def _batch(seed: int, B: int = 16, V: int = 3, T: int = 25, M: int = 2):
    g = torch.Generator().manual_seed(seed)
    mixture = torch.zeros(B, V, T, M, 6)
    mixture[..., :2] = torch.randn(B, V, T, M, 2, generator=g) * 2
    mixture[..., 2:4] = 1.0
    mixture[..., 5] = 1.0 / M
    fut = torch.randn(B, V, T, 2, generator=g) * 2
    fut_mask = torch.rand(B, V, T, generator=g) > 0.1
    agent_mask = torch.ones(B, V, dtype=torch.bool)
    agent_mask[::3, 2] = False
    return mixture, fut, fut_mask, agent_mask, torch.zeros(B, dtype=torch.long)


def test_accumulator_intervals_are_the_bootstrap_of_per_scene_sums() -> None:
    acc = MetricAccumulator(keep_scenes=True)
    plain = MetricAccumulator()
    batches = [_batch(s) for s in range(3)]
    for b in batches:
        acc.update(*b)
        plain.update(*b)
    out = acc.result(0.9, resamples=300, seed=2)
    assert out["ego"]["rmse"] == plain.result()["ego"]["rmse"]  # the point values unchanged
    # by hand: the ego's squared error at each horizon step, one row per scene
    steps = acc.steps
    sq, n = [], []
    for mixture, fut, fut_mask, agent_mask, _ in batches:
        best = mixture[:, 0, :, 0, :2]  # equal weights: the rule picks component 0
        err = (best - fut[:, 0]).square().sum(-1)
        valid = fut_mask[:, 0] & agent_mask[:, :1]
        sq.append(torch.where(valid, err, 0.0)[:, steps].double().numpy())
        n.append(valid[:, steps].numpy())
    low, high = bootstrap_ratio_interval(
        np.concatenate(sq), np.concatenate(n), level=0.9, resamples=300, seed=2, sqrt=True
    )
    np.testing.assert_allclose(out["ego"]["ci_low"]["rmse"], low, rtol=1e-6)  # float32 errors
    np.testing.assert_allclose(out["ego"]["ci_high"]["rmse"], high, rtol=1e-6)
    for group in ("ego", "all"):
        for key in ("mnll", "rmse", "fde", "mr"):
            value = np.array(out[group][key])
            assert np.all(np.array(out[group]["ci_low"][key]) <= value + 1e-12)
            assert np.all(value <= np.array(out[group]["ci_high"][key]) + 1e-12)
    with pytest.raises(ValueError, match="keep_scenes"):
        plain.result(0.95)


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ci") / "cache"
    rec = driving(vehicles=80, seconds=40.0)
    prepare([rec], out, ScenesConfig(sample_stride=10), LanesConfig(), sources=[], progress=False)
    return out


@pytest.mark.slow
def test_evaluate_reports_intervals_in_json_and_table(
    cache: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    result = evaluate(cache=cache, baseline=True, ci=0.95, resamples=200, progress=False)
    table = format_table(result)
    assert "95% percentile bootstrap interval over the" in table and "200 resamples" in table
    row = result.as_json()["rows"]["cv"]
    assert set(row) >= {"mnll", "ci_low", "ci_high"}
    assert all(
        lo <= v <= hi
        for lo, v, hi in zip(row["ci_low"]["fde"], row["fde"], row["ci_high"]["fde"], strict=True)
    )
    assert (
        main(
            [
                "evaluate",
                "--data",
                str(cache),
                "--baseline",
                "cv",
                "--ci",
                "--json",
                "--quiet",
                "--resamples",
                "100",
            ]
        )
        == 0
    )
    printed = json.loads(capsys.readouterr().out)
    assert printed["ci"] == {"level": 0.95, "resamples": 100, "over": "scenes"}
    assert main(["evaluate", "--data", str(cache), "--baseline", "cv", "--ci", "1.5"]) == 2
    assert "ci must be 0" in capsys.readouterr().err
    plain = evaluate(cache=cache, baseline=True, progress=False)
    assert "ci_low" not in plain.as_json()["rows"]["cv"] and "bootstrap" not in format_table(plain)


def test_resamples_are_recorded_only_with_intervals(cache: Path) -> None:
    # a fixed CV filter (no fit) on one batch: what is recorded, not the scores, is tested
    cv = CVKalman(q=(1.0, 1.0), r=(0.04, 0.04), dt=0.1)
    plain = evaluate(cache=cache, baseline=cv, resamples=50, max_batches=1, progress=False)
    assert plain.ci == 0.0 and plain.resamples == 0  # no interval: no resamples drawn
    assert "ci" not in plain.as_json() and "resamples" not in format_table(plain)
    both = evaluate(cache=cache, baseline=cv, ci=0.9, resamples=50, max_batches=1, progress=False)
    assert both.ci == 0.9 and both.resamples == 50
    assert both.as_json()["ci"] == {"level": 0.9, "resamples": 50, "over": "scenes"}


def test_every_scene_of_a_split_has_its_own_hash(cache: Path) -> None:
    # scenes every 10 frames: one ego gives several scenes, told apart only by their frame
    dataset = SceneDataset(cache, "train")
    pairs = set(zip(dataset.recording.tolist(), dataset.ego_id.tolist(), strict=True))
    assert len(pairs) < len(dataset)
    hashes = _scene_hashes(dataset)
    assert hashes.dtype == np.uint64 and len(np.unique(hashes)) == len(dataset)


def test_a_level_of_one_or_more_is_refused(tmp_path: Path) -> None:
    # checked before the cache is opened: a 100% percentile interval is no interval
    for level in (1.0, 1.5, -0.1):
        with pytest.raises(SammpError, match="ci must be 0"):
            evaluate(cache=tmp_path / "none", baseline=True, ci=level, progress=False)
