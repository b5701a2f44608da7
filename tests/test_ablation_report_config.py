"""The config an ablation's report names reproduces its runs: loaded on its own, with the
variant's keys and the seed of the command the report gives, it is the config the run was
trained with (the run folder's config.toml), the run's name aside. Before, the overview and
each scenario's report named the scenario's base file, which misses the ablation's own keys
(a scenario entry's overrides, the file's [set], the caller's --set): docs/results_lanes_where.md
named configs/results/ngsim_us101_partial.toml for runs trained 12 x 200 steps at 4e-3 with
summed sigmas, where that file alone trains 4 x 300 steps at 6e-3 with per-step ones."""

from __future__ import annotations

import dataclasses
import re
import shlex
from pathlib import Path

import pytest

from sammp_ext.ablation import Ablation, load_ablation, run_ablation, run_dir
from sammp_ext.ablation.report import (
    BASE_CONFIG_FILE,
    markdown_text,
    rebased,
    summarize,
    train_command,
    write_base_config,
)
from sammp_ext.config import Config, load_config, parse_override
from tests.test_ablation import BASE  # the same small model and training
from tests.test_ablation_scenarios import write_scenario_ablation

pytestmark = pytest.mark.usefixtures("one_thread")

# Every kind of key an ablation adds to a scenario's file: the scenario entry's own
# (max_batches_per_epoch), the file's [set] (n_mix) and the caller's --set (lr, below).
FILE = """\
seeds = [0]

[set]
model.n_mix = 1

[[scenarios]]
name = "road"
base = "road.toml"
train.max_batches_per_epoch = 3

[[scenarios]]
name = "other"
base = "other.toml"

[[variants]]
name = "base"

[[variants]]
name = "more"
model.n_mix = 2
"""
CALLER = ("train.lr=0.003",)


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("report-config")
    return write_scenario_ablation(root, {"road": 30.0, "other": 24.0}, 30, BASE, FILE)


def _unnamed(config: Config) -> Config:
    """The config but its name (a run's folder label, not how it trains)."""
    return dataclasses.replace(config, name="-")


def _load_command(command: str) -> Config:
    """The config ``sammp-ext train FILE --set K=V ...`` trains with."""
    words = shlex.split(command)
    assert words[:2] == ["sammp-ext", "train"]
    sets = [parse_override(words[i + 1]) for i, w in enumerate(words) if w == "--set"]
    return load_config(words[2], sets)


def _scenario(ablation: Ablation, name: str) -> Ablation:
    (part,) = [p for p in ablation.scenarios if p.name.endswith(f"/{name}")]
    return part


def test_the_named_file_with_a_runs_command_is_that_runs_config(
    folder: Path, tmp_path: Path
) -> None:
    ablation = load_ablation(folder / "where.toml", CALLER)
    part = _scenario(ablation, "road")
    # the scenario's file alone is not what the runs train with: the case the report got wrong
    for run in part.runs():
        alone = load_config(part.base, [("train.seed", run.seed), *_variant(part, run.variant)])
        assert _unnamed(alone) != _unnamed(run.config)
    path = write_base_config(part, tmp_path)
    assert path == tmp_path / BASE_CONFIG_FILE
    for variant in part.variants:
        for seed in part.seeds:
            command = train_command(path, variant, seed)
            assert _unnamed(_load_command(command)) == _unnamed(part.config(variant, seed))
    # the rebased ablation (what the overview names) expands to the same runs
    again = rebased(part, path)
    assert again.base == path and again.common == ()
    for a, b in zip(part.runs(), again.runs(), strict=True):
        assert a.config == b.config


def _variant(part: Ablation, name: str) -> tuple[tuple[str, object], ...]:
    (variant,) = [v for v in part.variants if v.name == name]
    return variant.overrides


def test_the_report_names_the_file_and_one_runs_command(folder: Path, tmp_path: Path) -> None:
    part = _scenario(load_ablation(folder / "where.toml", CALLER), "road")
    path = write_base_config(part, tmp_path)
    text = markdown_text(part, summarize(part, []), (1.0, 2.0), [], base_config=path)
    named = re.search(r"base config `([^`]+)`", text)
    assert named is not None and Path(named.group(1)) == path
    command = re.search(r"`(sammp-ext train [^`]+)`", text)
    assert command is not None
    more = part.variants[-1]
    assert _unnamed(_load_command(command.group(1))) == _unnamed(part.config(more, 0))


@pytest.mark.slow
def test_the_overview_names_configs_that_reproduce_the_trained_runs(
    folder: Path, tmp_path: Path
) -> None:
    ablation = load_ablation(folder / "where.toml", CALLER)
    result = run_ablation(ablation, out=tmp_path, progress=False)
    assert result.trained == 4 and not result.failures
    overview = result.md_path.read_text()
    for part in ablation.scenarios:
        scenario = part.name.rsplit("/", 1)[-1]
        section = overview.split(f"## {scenario}\n")[1].split("\n## ")[0]
        named = re.search(r"Base config `([^`]+)`", section)
        assert named is not None
        report = (tmp_path / scenario / "results.md").read_text()
        command = re.search(r"`(sammp-ext train [^`]+)`", report)
        assert command is not None and named.group(1) in command.group(1)
        for variant in part.variants:
            trained = load_config(run_dir(tmp_path / scenario, variant.name, 0) / "config.toml")
            sets = [*variant.overrides, ("train.seed", 0)]
            # the file the overview names, loaded on its own with the run's keys ...
            assert _unnamed(load_config(named.group(1), sets)) == _unnamed(trained)
            # ... and the report's command, for its variant
            if variant == part.variants[-1]:
                assert _unnamed(_load_command(command.group(1))) == _unnamed(trained)
