"""The INTERACTION experiment on synthetic files in the dataset's format (test_lanelet2's map,
cars along its lanelets): scores of hand-made forecasters against hand-worked values, the
experiment file's checks, and the whole experiment end to end (slow)."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
import torch
from interaction_files import write_root

from sammp_ext.cli import main
from sammp_ext.config import Config, load_config
from sammp_ext.data.batch import SceneBatch
from sammp_ext.data.dataset import SceneDataset
from sammp_ext.data.prepare import prepare_from_config
from sammp_ext.errors import ConfigError
from sammp_ext.evaluation import evaluate
from sammp_ext.experiments.interaction import (
    HORIZONS_S,
    POOLED,
    drivable_areas,
    load_interaction,
    run_interaction,
    score_dataset,
    scores_once,
    training_config,
)
from sammp_ext.plots.map_scene import plot_map_scene

TRAIN, HELD = "DR_TEST_Roundabout_AB", "DR_TEST_Intersection_CD"
CONFIG = """
name = "tiny"
[data]
source = "interaction"
raw = "{raw}"
cache = "{cache}"
locations = ["{train}"]
[scenes]
rate_hz = 10.0
history = 10
future = 30
sample_stride = 10
neighbours = "radius"
neighbour_radius_m = 30.0
split = "files"
[lanes]
distinct_m = 0.5
behind_m = 5.0
ahead_m = 15.0
points = 6
[model]
frame = "ego_heading"
feature_size = 8
heads = 2
n_mix = 6
decoder_hidden = 8
sigmas = "cumsum"
[train]
epochs = 1
batch_size = 8
max_batches_per_epoch = 2
max_val_batches = 1
threads = 1
"""


def _config_file(folder: Path, root: Path) -> Path:
    path = folder / "configs" / "interaction" / "tiny.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(CONFIG.format(raw=root, cache=folder / "cache", train=TRAIN))
    return path


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_root(tmp_path_factory.mktemp("interaction"), (TRAIN, HELD))


@pytest.fixture(scope="module")
def prepared(root: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Config, SceneDataset]:
    folder = tmp_path_factory.mktemp("experiment")
    config = load_config(_config_file(folder, root))
    prepare_from_config(config, progress=False)
    return config, SceneDataset(config.data.cache, "val")


def _forecaster(shift: np.ndarray, weights: np.ndarray, sigma: float = 0.05):
    """A forecaster whose component m is the truth shifted by ``shift[m]`` (M, 2) [m]."""

    def predict(batch: SceneBatch, indices: np.ndarray) -> torch.Tensor:
        b, v, t, _ = batch.fut.shape
        mix = torch.zeros(b, v, t, len(shift), 6, dtype=torch.float64)
        mix[..., :2] = batch.fut.double()[..., None, :] + torch.from_numpy(shift)
        mix[..., 2:4] = sigma
        mix[..., 5] = torch.from_numpy(weights / weights.sum())
        return mix

    return predict


def test_a_forecaster_with_the_truth_among_its_modes(prepared: tuple[Config, SceneDataset]) -> None:
    # component 3 is the truth, component 0 (10 m ahead) the most probable
    config, dataset = prepared
    shift = np.zeros((6, 2))
    shift[[0, 1, 2, 4, 5], 0] = [10.0, 20.0, 30.0, 40.0, 50.0]
    weights = np.array([0.5, 0.1, 0.1, 0.1, 0.1, 0.1])
    areas = drivable_areas(config, [TRAIN])
    scores = score_dataset(
        _forecaster(shift, weights), dataset, areas, trajectories=True, progress=False
    )
    got = scores[POOLED]
    assert len(dataset) > 0 and got["count"][0] > 0
    for name in ("min_ade", "min_fde", "mr", "min_joint_ade", "min_joint_fde", "min_joint_mr"):
        np.testing.assert_allclose(got[name], 0.0, atol=1e-9, err_msg=name)
    np.testing.assert_allclose(got["fde_most_probable"], 10.0, atol=1e-9)
    # the truth is on the road (x <= 15.2 m < 20 m); the components 20-50 m ahead are off it
    # (0.4 of the mass), component 0 (0.5) where the car is past x = 10 m, the truth never
    assert got["truth_off_road"] == [0.0, 0.0, 0.0]
    assert all(0.4 - 1e-9 <= v <= 0.9 + 1e-9 for v in got["off_road"])
    assert got["off_road"][2] > got["off_road"][0]  # farther along, component 0 leaves too
    assert set(scores) == {TRAIN, POOLED}
    assert all(np.isfinite(v) for v in got["ot_min_fde"])


def test_a_forecaster_off_by_a_metre_misses_laterally_not_longitudinally(
    prepared: tuple[Config, SceneDataset],
) -> None:
    # the cars drive along +x at 3 m/s: the longitudinal threshold is 1 + (3 - 1.4) / 9.6 =
    # 1.167 m, so 1.1 m along x is no miss and 1.2 m is; 1.1 m across exceeds the lateral 1 m
    _, dataset = prepared
    weights = np.ones(6)
    for shift, missed in (((1.1, 0.0), 0.0), ((1.2, 0.0), 1.0), ((0.0, 1.1), 1.0)):
        predict = _forecaster(np.tile(shift, (6, 1)), weights)
        got = score_dataset(predict, dataset, {}, trajectories=False, progress=False)[POOLED]
        np.testing.assert_allclose(got["mr"], missed, err_msg=str(shift))
        np.testing.assert_allclose(got["min_fde"], np.hypot(*shift), atol=1e-9)
        assert "off_road" not in got  # no drivable area given
    few = score_dataset(predict, dataset, {}, trajectories=False, max_scenes=5, progress=False)
    assert 0 < few[POOLED]["count"][0] <= 5 < len(dataset)


def test_the_experiment_file_is_checked(tmp_path: Path, root: Path) -> None:
    config = _config_file(tmp_path, root)
    folder = config.parent
    good = (
        f'config = "configs/interaction/{config.name}"\nout = "out"\nheld_out = ["{HELD}"]\n'
        "seeds = [0, 1, 2]\n[variants.base.model]\nlanes = false\n"
    )
    (folder / "exp.toml").write_text(good)
    assert training_config(load_interaction(folder / "exp.toml")).data.locations == (TRAIN,)
    (folder / "two.toml").write_text(good.replace("[0, 1, 2]", "[0, 1]"))
    with pytest.raises(ConfigError, match="seeds: expected at least 3"):
        load_interaction(folder / "two.toml")
    (folder / "leak.toml").write_text(good.replace(HELD, TRAIN))
    with pytest.raises(ConfigError, match=f"none of them held out; got \\['{TRAIN}'\\]"):
        training_config(load_interaction(folder / "leak.toml"))
    (folder / "typo.toml").write_text('heldout = ["x"]\n' + good)
    with pytest.raises(ConfigError, match="unknown key 'heldout'"):
        load_interaction(folder / "typo.toml")


def test_each_target_is_scored_once_and_a_new_one_alone(
    tmp_path: Path, prepared: tuple[Config, SceneDataset]
) -> None:
    config, _ = prepared
    calls: list[list[str]] = []

    def compute(targets):  # type: ignore[no-untyped-def]
        calls.append(sorted(targets))
        return {name: {"score": len(calls)} for name in targets}

    path = tmp_path / "scores" / "run.json"
    path.parent.mkdir()
    first = {"validation": (config, ("val",))}
    assert scores_once(path, first, compute) == {"validation": {"score": 1}}
    assert scores_once(path, first, compute) == {"validation": {"score": 1}}
    both = {**first, HELD: (config, ("train", "val"))}
    assert scores_once(path, both, compute) == {
        "validation": {"score": 1}, HELD: {"score": 2}
    }  # fmt: skip
    assert calls == [["validation"], [HELD]]
    assert json.loads(path.read_text()) == {"validation": {"score": 1}, HELD: {"score": 2}}


@pytest.mark.slow
def test_the_experiment_end_to_end_scores_each_model_once(tmp_path: Path, root: Path) -> None:
    config = _config_file(tmp_path, root)
    (config.parent / "exp.toml").write_text(
        f'config = "configs/interaction/{config.name}"\nout = "out"\nheld_out = ["{HELD}"]\n'
        "seeds = [0, 1, 2]\ntrajectories = false\n"
        "[variants.base.model]\nlanes = false\n[variants.lane.model]\nlanes = true\n"
    )
    experiment = load_interaction(config.parent / "exp.toml")
    result = run_interaction(experiment, jobs=1, progress=False)
    summary = json.loads((result.out / "results.json").read_text())
    assert set(summary["targets"]) == {"validation", HELD}
    pooled = summary["targets"][HELD][POOLED]
    assert pooled["base"]["min_fde"][2]["n"] == 3 and "lane_minus_base" in pooled
    assert len(pooled["cv"]["min_fde"]) == len(HORIZONS_S)
    assert (result.out / "results.png").stat().st_size > 0
    assert "held-out location" in (result.out / "results.md").read_text()
    # the figure of a scene on its map, for a lane run (the attention panel reads its tokens)
    cache = Path(training_config(experiment).data.cache)
    map_path = root / "maps" / f"{TRAIN}.osm"
    png = plot_map_scene(
        result.out / "runs" / "lane-s0", cache, map_path, tmp_path / "scene.png", scene=0
    )
    assert struct.unpack(">II", png.read_bytes()[16:24]) == (1300, 640)
    # a rerun reads every model's scores back: the held-out locations are scored once
    written = {p: p.stat().st_mtime_ns for p in (result.out / "scores").iterdir()}
    run_interaction(experiment, jobs=1, progress=False)
    assert {p: p.stat().st_mtime_ns for p in (result.out / "scores").iterdir()} == written


def test_evaluate_scores_the_whole_seconds_of_the_caches_future(
    prepared: tuple[Config, SceneDataset], capsys: pytest.CaptureFixture[str]
) -> None:
    config, _ = prepared
    result = evaluate(cache=config.data.cache, split="val", baseline=True, progress=False)
    assert result.horizons_s == (1.0, 2.0, 3.0)  # 30 steps at 10 Hz, not the paper's 1-5 s
    with pytest.raises(ConfigError, match="horizon 4 s is beyond the 3 s of future"):
        evaluate(cache=config.data.cache, split="val", baseline=True, horizons_s=(1.0, 4.0))
    assert main(["evaluate", "--data", config.data.cache, "--split", "val", "--baseline", "cv",
                 "--horizons", "1,3", "--quiet"]) == 0  # fmt: skip
    assert "3 s" in capsys.readouterr().out
