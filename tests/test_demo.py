"""``run_demo`` end to end at a tiny size: every stage runs, every file it names exists, and a
second run reuses everything (nothing is simulated, trained or tracked again)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

import sammp_ext.demo as demo_module
from sammp_ext.demo import busiest_scene, demo_config, run_demo
from sammp_ext.inference.track import TRAJECTORY_SCHEMA

pytestmark = pytest.mark.slow  # the demo end to end

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def tiny_demo(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    config = demo_config().replace(
        **{
            "simulation.seconds": 60.0,
            "simulation.warmup_s": 20.0,
            "simulation.demand_levels": [1.0],
            "simulation.bottleneck_levels": [],
            "train.epochs": 1,
            "train.max_batches_per_epoch": 3,
            "train.max_val_batches": 1,
            "train.batch_size": 8,
        }
    )
    out = tmp_path_factory.mktemp("demo") / "out"
    return out, run_demo(out, config=config, progress=False)


def test_demo_writes_and_names_every_output(tiny_demo: tuple[Path, str]) -> None:
    out, report = tiny_demo
    named = [Path(line.strip()) for line in report.split("files written:")[1].splitlines()[1:]]
    assert named and all(path.is_file() for path in named)
    for figure in ("attention", "density", "trajectories", "training_curves"):
        path = out / "figures" / f"{figure}.png"
        assert path in named and path.read_bytes()[:8] == PNG
    scores = json.loads((out / "evaluation.json").read_text())
    assert set(scores["rows"]) == {"base", "lane", "cv"}
    assert "cv" in report and "MNLL" in report
    tracks = pq.read_table(out / "trajectories.parquet")
    assert tracks.schema.equals(TRAJECTORY_SCHEMA) and tracks.num_rows > 0
    # Each tracked agent's trajectory probabilities sum to 1 at step 0.
    first = tracks.filter(pc.equal(tracks["step"], 0))
    keys = np.stack([first["scene_id"].to_numpy(), first["agent"].to_numpy()], axis=1)
    _, agent = np.unique(keys, axis=0, return_inverse=True)
    sums = np.bincount(agent.ravel(), weights=first["probability"].to_numpy())
    np.testing.assert_allclose(sums, 1.0, atol=1e-6)


def test_second_run_reuses_everything(
    tiny_demo: tuple[Path, str], monkeypatch: pytest.MonkeyPatch
) -> None:
    out, first = tiny_demo

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("a finished stage ran again")

    for stage in ("simulate", "track_split", "evaluate"):
        monkeypatch.setattr(demo_module, stage, refuse)
    again = run_demo(out, config=demo_module.load_config(out / "config.toml"), progress=False)
    assert "simulation: up to date" in again and "trajectories: up to date" in again
    assert "evaluation: up to date" in again
    training = [line for line in again.splitlines() if line.startswith("training ")]
    assert len(training) == 2 and all(line.endswith("(reused)") for line in training)
    assert not any("agent-samples/s" in line for line in training)  # nothing trained now
    assert again.split("files written:")[1] == first.split("files written:")[1]


def test_busiest_scene_has_the_most_vehicles(tiny_demo: tuple[Path, str]) -> None:
    from sammp_ext.data.dataset import SceneDataset

    cache = tiny_demo[0] / "cache"
    dataset = SceneDataset(cache, "test")
    counts = [int(dataset[i].agent_mask.sum()) for i in range(len(dataset))]
    assert counts[busiest_scene(cache)] == max(counts)
