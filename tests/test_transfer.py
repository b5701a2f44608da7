"""The simulation-to-real experiment end to end on a tiny budget.

'Real' data is a tracks CSV without lane ids written from another SUMO run (as the shared
NGSIM subset: positions only). Oracles: the intervals in results.json are seed_interval of
the per-seed scores in evaluation.json; the fine-tuned runs record the sim run they
started from; a rerun reuses everything.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from needs_sumo import skip_without_sumo

from sammp_ext.cli import main
from sammp_ext.config import load_config
from sammp_ext.data.sources.sumo import read_sumo
from sammp_ext.errors import ConfigError
from sammp_ext.experiments.transfer import load_transfer, run_transfer
from sammp_ext.metrics.intervals import seed_interval
from sammp_ext.simulation import simulate

pytestmark = pytest.mark.slow  # trained runs

skip_without_sumo()

SIM = """
[data]
source = "sumo"
raw = "{root}/sim"
cache = "{root}/sim-cache"
[simulation]
scenario = "us101"
seconds = 60.0
warmup_s = 20.0
demand_veh_h_lane = 1500.0
bottleneck_speed_m_s = 10.0
demand_levels = []
bottleneck_levels = []
[scenes]
sample_stride = 10
[lanes]
points = 6
lane_width_m = 3.5
estimate_centerlines = true
[model]
feature_size = 8
heads = 2
n_mix = 2
decoder_hidden = 8
[train]
epochs = 1
batch_size = 8
max_batches_per_epoch = 2
max_val_batches = 1
threads = 1
"""

REAL = """
include = "sim.toml"
[data]
source = "tracks"
raw = "{root}/real.csv"
cache = "{root}/real-cache"
hz = 10.0
"""

EXPERIMENT = """
description = "tiny"
seeds = [0, 1]
sim = "sim.toml"
real = "real.toml"
out = "exp"
[finetune]
train.lr = 0.0005
[variants.base]
model.lanes = false
[variants.lane]
model.lanes = true
"""


def _real_csv(root: Path) -> None:
    sim = load_config(root / "sim.toml").simulation
    (rec,) = read_sumo(simulate(dataclasses.replace(sim, seed=9), root / "other").out)
    t = rec.tracks
    rows = zip(*(t[c].to_pylist() for c in ("vehicle_id", "frame", "x", "y")), strict=True)
    lines = ["recording,vehicle_id,frame,x,y"]
    lines += [f"real,{v},{f},{x:.3f},{y:.3f}" for v, f, x, y in rows]
    (root / "real.csv").write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def experiment(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("transfer")
    (root / "sim.toml").write_text(SIM.format(root=root))
    (root / "real.toml").write_text(REAL.format(root=root))
    (root / "exp.toml").write_text(EXPERIMENT)
    _real_csv(root)
    return root / "exp.toml"


def test_transfer_trains_evaluates_and_summarises(
    experiment: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["transfer", str(experiment), "--jobs", "2", "--quiet"]) == 0
    out = experiment.parent / "exp"
    table = capsys.readouterr().out
    for label in ("simulation only", "real only", "sim + fine-tune"):
        assert f"| MNLL | {label}, base |" in table and f"| MNLL | {label}, lane |" in table
    assert "over 2 seeds (0, 1)" in table
    scores = json.loads((out / "evaluation.json").read_text())
    summary = json.loads((out / "results.json").read_text())
    names = [f"sim2real-lane-seed{s}" for s in (0, 1)]
    values = [scores["rows"][n]["mnll"][-1] for n in names]
    got = summary["models"]["sim2real-lane"]["mnll"][-1]
    want = seed_interval(values)
    assert (got["mean"], got["low"], got["high"]) == pytest.approx((want.mean, want.low, want.high))
    diff = summary["models"]["sim2real-lane"]["mnll_minus_cv"][-1]["mean"]
    assert diff == pytest.approx(np.mean(values) - scores["rows"]["cv"]["mnll"][-1])
    # the fine-tuned run started from its own seed's simulation run
    tuned = load_config(out / "runs" / "sim2real-base-seed1" / "config.toml")
    assert Path(tuned.train.init).parent.name == "sim-base-seed1"
    assert tuned.train.lr == 0.0005 and tuned.data.source == "tracks"
    assert (out / "results.png").stat().st_size > 10_000
    written = (out / "evaluation.json").stat().st_mtime_ns
    run_transfer(load_transfer(experiment), jobs=1, progress=False)  # all reused
    assert (out / "evaluation.json").stat().st_mtime_ns == written


def test_bad_experiment_files_are_refused(tmp_path: Path, experiment: Path) -> None:
    root = experiment.parent
    cases = {
        'seeds = [1, 1]\nsim = "sim.toml"\nreal = "real.toml"\nout = "x"\n': "distinct",
        'sim = "sim.toml"\nreal = "real.toml"\n': "out: expected a path",
        'sim = "sim.toml"\nreal = "real.toml"\nout = "x"\ncolour = 1\n': "unknown key",
        'sim = "sim.toml"\nreal = "real.toml"\nout = "x"\n[variants.a]\nmodel.hedas = 2\n': (
            "unknown key 'hedas'"
        ),
    }
    for text, match in cases.items():
        path = root / "bad.toml"
        path.write_text(text)
        with pytest.raises(ConfigError, match=match):
            load_transfer(path)
