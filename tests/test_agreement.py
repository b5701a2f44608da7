"""Data, config and checkpoint agree, or stop: a run on a cache of other scenes (rate,
history, horizon), a resume on another cache, a fine-tune from a model of other scenes, a
lane model on a cache without lanes, a training config whose scenes (or lane tokens) are
not its cache's; each a DataMismatch naming the key and both values."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from sammp_ext.config import LanesConfig, ScenesConfig, load_config
from sammp_ext.data.manifest import read_manifest
from sammp_ext.data.prepare import prepare
from sammp_ext.evaluation import evaluate
from sammp_ext.inference.track import track_split
from sammp_ext.runs.agreement import DataMismatch, check_config_on_cache
from sammp_ext.runs.checkpoint import load_checkpoint
from sammp_ext.training import train
from tests.synthetic_tracks import driving

REPO = Path(__file__).resolve().parents[1]
SMALL = [
    "data.source=sumo", "model.feature_size=16", "model.heads=2", "model.decoder_hidden=16",
    "model.n_mix=2", "lanes.points=6", "train.epochs=1", "train.batch_size=16",
    "train.max_batches_per_epoch=2", "train.max_val_batches=1",
]  # fmt: skip

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def caches(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("agreement")
    out = {}
    specs = {
        "lanes": (ScenesConfig(sample_stride=10), True, 1),
        "other-lanes": (ScenesConfig(sample_stride=10), True, 2),  # other traffic, same scenes
        "short": (ScenesConfig(sample_stride=10, history=8, future=10), True, 1),
        "no-lanes": (ScenesConfig(sample_stride=10), False, 1),
        "long": (ScenesConfig(sample_stride=10, future=30), True, 1),
        "fast": (ScenesConfig(sample_stride=10, rate_hz=10.0), True, 1),
        "lanelets": (ScenesConfig(sample_stride=10), True, 1),
    }
    for name, (scenes, lanes, seed) in specs.items():
        recording = driving(vehicles=40, seconds=30.0, centerlines=lanes, seed=seed)
        tokens = "lanelets" if name == "lanelets" else "routes"
        prepare([recording], root / name, scenes, LanesConfig(points=6, tokens=tokens),
                sources=[], progress=False)  # fmt: skip
        out[name] = root / name
    return out


@pytest.fixture(scope="module")
def run(caches: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run") / "lane"
    train(load_config(None, [*SMALL, "model.lanes=true"]), data=caches["lanes"], out=out,
          progress=False)  # fmt: skip
    return out


@pytest.mark.slow
def test_the_checkpoint_records_its_training_cache(run: Path, caches: dict[str, Path]) -> None:
    data = load_checkpoint(run / "last.pt").data
    assert data is not None and data["protocol"]["scenes"]["history"] == 16
    manifest = (caches["lanes"] / "manifest.json").read_text()
    assert data["fingerprint"] in manifest


@pytest.mark.slow
def test_other_scenes_are_refused_by_evaluate_track_and_the_cli(
    run: Path, caches: dict[str, Path], tmp_path: Path
) -> None:
    short = caches["short"]
    with pytest.raises(DataMismatch, match=r"scenes.history: .* with 16, the cache .* has 8"):
        evaluate([run], cache=short, progress=False)
    with pytest.raises(DataMismatch, match="scenes.history"):
        track_split(run, cache=short, out=tmp_path / "t.parquet", progress=False)
    assert not (tmp_path / "t.parquet").exists()
    result = subprocess.run(
        [sys.executable, "-m", "sammp_ext", "evaluate", str(run), "--data", str(short)],
        capture_output=True, text=True, env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin"},
    )  # fmt: skip
    assert result.returncode == 2 and "scenes.history" in result.stderr
    # another road with the same scenes is what evaluating on new data means: it passes
    evaluate([run], cache=caches["other-lanes"], max_batches=1, progress=False)


@pytest.mark.slow
def test_resume_on_another_cache_is_refused(
    caches: dict[str, Path], tmp_path: Path, run: Path
) -> None:
    config = load_config(None, [*SMALL, "model.lanes=true", "train.epochs=2"])
    out = tmp_path / "resumed"
    train(config.replace(**{"train.epochs": 1}), data=caches["lanes"], out=out, progress=False)
    with pytest.raises(DataMismatch, match=r"--resume: the run was trained on a cache"):
        train(config, data=caches["other-lanes"], out=out, resume=True, progress=False)
    train(config, data=caches["lanes"], out=out, resume=True, progress=False)  # its own: fine


def test_fine_tuning_from_a_model_of_other_scenes_is_refused(
    caches: dict[str, Path], tmp_path: Path, run: Path
) -> None:
    config = load_config(None, [*SMALL, "model.lanes=true", "scenes.history=8",
                                "scenes.future=10"])  # fmt: skip
    with pytest.raises(DataMismatch, match=r"train.init .*scenes.history: .* with 16, .* has 8"):
        train(config, data=caches["short"], out=tmp_path / "ft", init=run, progress=False)


def test_a_lane_model_needs_lanes_unless_allowed(
    caches: dict[str, Path], tmp_path: Path, run: Path
) -> None:
    bare = caches["no-lanes"]
    with pytest.raises(DataMismatch, match=r"needs lane centerlines.*--allow-missing-lanes"):
        evaluate([run], cache=bare, progress=False)
    evaluate([run], cache=bare, max_batches=1, allow_missing_lanes=True, progress=False)
    config = load_config(None, [*SMALL, "model.lanes=true"])
    with pytest.raises(DataMismatch, match="needs lane centerlines"):
        train(config, data=bare, out=tmp_path / "bare", progress=False)
    assert not (tmp_path / "bare").exists() or not any((tmp_path / "bare").iterdir())
    train(config, data=bare, out=tmp_path / "bare", allow_missing_lanes=True, progress=False)


@pytest.mark.parametrize(
    ("name", "key", "mine", "theirs"),
    [("long", "scenes.future", "25", "30"), ("short", "scenes.history", "16", "8"),
     ("fast", "scenes.rate_hz", "5.0", "10.0")],
)  # fmt: skip
def test_a_config_of_other_scenes_than_its_cache_is_refused_before_training_writes(
    caches: dict[str, Path], tmp_path: Path, name: str, key: str, mine: str, theirs: str
) -> None:
    cache = caches[name]
    assert str(read_manifest(cache).protocol["scenes"][key.split(".")[1]]) == theirs
    run = tmp_path / "run"
    message = (
        rf"{re.escape(str(run))}: train: {key} is {mine} in the config, but the cache "
        rf"{re.escape(str(cache))} was prepared with {key} = {theirs}; expected the same "
        rf"\(train on it with --set {key}={theirs}"
    )
    with pytest.raises(DataMismatch, match=message):
        train(load_config(None, SMALL), data=cache, out=run, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no run folder, no lock file


@pytest.mark.slow
def test_the_cli_refuses_tiny_on_a_cache_of_30_future_steps_and_the_hint_trains(
    caches: dict[str, Path], tmp_path: Path
) -> None:
    run = tmp_path / "run"
    argv = [sys.executable, "-m", "sammp_ext", "train", str(REPO / "configs" / "tiny.toml"),
            "--data", str(caches["long"]), "--out", str(run), "--quiet"]  # fmt: skip
    env = {"PYTHONPATH": str(REPO), "PATH": "/usr/bin"}
    result = subprocess.run(argv, capture_output=True, text=True, env=env, cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    assert "scenes.future is 25 in the config" in result.stderr and "= 30" in result.stderr
    assert not run.exists()
    # the hint: the config set to the cache's horizon trains, and its run records it
    config = load_config(None, [*SMALL, "scenes.future=30"])
    trained = train(config, data=caches["long"], out=run, progress=False)
    assert load_config(trained.run_dir / "config.toml").scenes.future == 30


def test_a_lane_model_is_refused_a_cache_of_other_lane_tokens(
    caches: dict[str, Path], tmp_path: Path
) -> None:
    cache = caches["lanelets"]
    run = tmp_path / "run"
    lane = load_config(None, [*SMALL, "model.lanes=true"])
    message = r"lanes.tokens is 'routes' in the config, but the cache .* lanes.tokens = 'lanelets'"
    with pytest.raises(DataMismatch, match=message):
        train(lane, data=cache, out=run, progress=False)
    assert not run.exists()
    # the base model reads no lane tokens: the same cache is fine for it
    base = load_config(None, SMALL)
    check_config_on_cache(base, read_manifest(cache), cache, "train")
    lane_lanelets = lane.replace(**{"lanes.tokens": "lanelets"})
    check_config_on_cache(lane_lanelets, read_manifest(cache), cache, "train")
