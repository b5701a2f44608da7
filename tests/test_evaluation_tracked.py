"""evaluate(trajectories=True): the ego group's OT minFDE against a direct computation from
the tracked trajectories (numpy over the egos' rows), and the all-agents group likewise."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from sammp_ext.data.dataset import SceneDataset
from sammp_ext.evaluation import evaluate
from sammp_ext.inference.track import track_batch
from sammp_ext.runs import load_trained
from tests.small_run import small_run

pytestmark = pytest.mark.slow  # a small trained run


def test_tracked_scores_of_the_ego_and_of_all_agents(tmp_path: Path) -> None:
    run, cache = small_run(tmp_path)
    result = evaluate([run], cache=cache, split="test", horizons_s=(1.0,), trajectories=True,
                      batch_size=4096, device="cpu", progress=False)  # fmt: skip
    tracked = result.model(run.name).tracked
    trained = load_trained(run)
    dataset = SceneDataset.for_model(cache, "test", trained.config)
    batch = dataset.__getitems__(list(range(len(dataset))))
    with torch.inference_mode():
        mixture = trained.model(batch)
    traj = track_batch(mixture, batch.agent_mask).trajectories
    slots = track_batch(mixture, batch.agent_mask).slots
    step = round(1.0 * trained.config.scenes.rate_hz) - 1  # the 1 s step
    expected = {}
    for group in ("ego", "all"):
        best = []
        for agent, (b, v) in enumerate(slots):
            if (group == "ego" and v != int(batch.ego_index[b])) or not batch.fut_mask[b, v, step]:
                continue
            rows = traj.agent == agent
            truth = batch.fut[b, v, step].double().numpy()
            best.append(np.linalg.norm(traj.positions[rows, step] - truth, axis=-1).min())
        expected[group] = float(np.mean(best))
    assert expected["ego"] != pytest.approx(expected["all"])  # the groups tell apart
    for group in ("ego", "all"):
        assert tracked[group]["min_fde"][0] == pytest.approx(expected[group], rel=1e-6)
