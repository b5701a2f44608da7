"""Ablations over scenarios: one ablation per scenario (its own base config and cache) into
OUT/SCENARIO, an overview whose cells are Student t intervals over each run's eval.json
(scipy as the oracle), and clear errors for bad [[scenarios]]."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from sammp_ext.ablation import EVAL_FILE, load_ablation, run_ablation, run_dir
from sammp_ext.ablation.record import SCENES_FILE, read_scene_sums
from sammp_ext.config import LanesConfig, ScenesConfig
from sammp_ext.data.prepare import prepare
from sammp_ext.errors import ConfigError
from tests.synthetic_tracks import driving
from tests.test_ablation import BASE  # the same small model and training

pytestmark = pytest.mark.usefixtures("one_thread")


FILE = """\
description = "two roads"
seeds = [0, 1]

[set]
model.n_mix = 2

[[scenarios]]
name = "slow"
base = "slow.toml"
description = "the slower road"

[[scenarios]]
name = "fast"
base = "fast.toml"
seeds = [0, 1, 2]
train.max_batches_per_epoch = 3

[[variants]]
name = "one"
model.n_mix = 1

[[variants]]
name = "two"
"""


def write_scenario_ablation(
    root: Path, roads: dict[str, float], vehicles: int, base: str, ablation: str
) -> Path:
    """``root`` holding a cache and a base config ``NAME.toml`` (``base`` formatted with its
    cache) per road ``NAME`` of ``roads`` (its seconds of driving), and ``where.toml``."""
    for name, seconds in roads.items():
        cache = root / f"cache-{name}"
        recording = driving(vehicles=vehicles, seconds=seconds, centerlines=True)
        prepare([recording], cache, ScenesConfig(sample_stride=10), LanesConfig(points=6),
                sources=[], progress=False)  # fmt: skip
        (root / f"{name}.toml").write_text(base.format(cache=cache))
    (root / "where.toml").write_text(ablation)
    return root


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("scenarios")
    return write_scenario_ablation(root, {"slow": 40.0, "fast": 30.0}, 40, BASE, FILE)


def test_each_scenario_is_its_own_ablation(folder: Path) -> None:
    ablation = load_ablation(folder / "where.toml")
    assert [a.name for a in ablation.scenarios] == ["where/slow", "where/fast"]
    slow, fast = ablation.scenarios
    assert slow.base == folder / "slow.toml" and slow.description == "the slower road"
    assert slow.seeds == (0, 1) and fast.seeds == (0, 1, 2)
    (run,) = [r for r in fast.runs() if r.variant == "two" and r.seed == 1]
    assert run.config.train.max_batches_per_epoch == 3 and run.config.model.n_mix == 2
    assert run.config.data.cache.endswith("cache-fast") and run.config.train.seed == 1
    assert {r.config.model.n_mix for r in slow.runs() if r.variant == "one"} == {1}


@pytest.mark.slow
def test_overview_cells_are_t_intervals_over_the_runs(folder: Path, tmp_path: Path) -> None:
    result = run_ablation(load_ablation(folder / "where.toml"), out=tmp_path, progress=False)
    assert len(result.scenarios) == 2 and result.trained == 10 and not result.failures
    text = result.md_path.read_text()
    assert "## slow" in text and "## fast" in text and "the slower road" in text
    for scenario in ("slow", "fast"):
        for variant in ("one", "two"):
            for seed in (0, 1):
                run = run_dir(tmp_path / scenario, variant, seed)
                assert (run / EVAL_FILE).is_file() and (run / SCENES_FILE).is_file()
                sums = read_scene_sums(run, "ego")
                record = json.loads((run / EVAL_FILE).read_text())
                assert sums["nll"].shape == (record["scenes"], 5)
                # the per-scene sums add up to the run's own score
                mnll = sums["nll"].sum(0) / sums["count"].sum(0)
                expected = np.array(record["metrics"]["ego"]["mnll"], float)
                np.testing.assert_allclose(mnll, expected, rtol=1e-5)
    # the cell of (fast, ego, MNLL, two) at 5 s: mean ± t(0.975, 2) s / sqrt(3)
    values = [
        json.loads((run_dir(tmp_path / "fast", "two", s) / EVAL_FILE).read_text())["metrics"][
            "ego"
        ]["mnll"][-1]
        for s in (0, 1, 2)
    ]
    half = stats.t.ppf(0.975, 2) * np.std(values, ddof=1) / math.sqrt(3)
    section = text.split("## fast")[1]
    row = next(
        line for line in section.splitlines() if line.startswith("| ego vehicle | MNLL | two")
    )
    assert row.rstrip(" |").endswith(f"{np.mean(values):.2f} ± {half:.2f}")
    assert "two against one" in section and "[" in section  # verdict and scene intervals
    assert result.plot_path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with result.csv_path.open() as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["scenario"], r["variant"]) for r in rows] == [
        ("slow", "one"), ("slow", "two"), ("fast", "one"), ("fast", "two"),
    ]  # fmt: skip


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ('[[scenarios]]\nname = "a"\nbase = "slow.toml"\n' * 2, "name 'a' used twice"),
        ('[[scenarios]]\nname = "../a"\nbase = "slow.toml"\n', "expected a folder name"),
        ('[[scenarios]]\nname = "a"\n', "base: missing"),
        ('[[scenarios]]\nname = "a"\nbase = "nowhere.toml"\n', "'nowhere.toml' not found"),
        ('[[scenarios]]\nname = "a"\nbase = "slow.toml"\nmodel.heads = 3\n', "model.heads"),
        ("scenarios = []\n", "non-empty array"),
    ],
)
def test_bad_scenarios_name_the_file_and_the_entry(folder: Path, body: str, message: str) -> None:
    path = folder / "bad.toml"
    path.write_text("seeds = [0]\n" + body + '[[variants]]\nname = "v"\n')
    with pytest.raises(ConfigError, match=message) as info:
        load_ablation(path)
    assert str(path) in str(info.value)
