"""The command line end to end on small inputs: simulate -> prepare, reruns, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sammp_ext.cli import main
from sammp_ext.config import load_config


@pytest.fixture(scope="module")
def simulated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("cli") / "sim"
    args = ["simulate", "--scenario", "merge", "--seconds", "40", "--seed", "3", "--out", str(out)]
    assert main([*args, "--quiet", "--set", "simulation.warmup_s=20"]) == 0
    return out


@pytest.mark.slow
def test_simulate_writes_resolved_config(simulated: Path) -> None:
    config = load_config(simulated / "config.toml")
    assert config.simulation.scenario == "merge"
    assert config.simulation.seconds == 40.0 and config.simulation.seed == 3
    info = json.loads((simulated / "simulation.json").read_text())
    assert info["counts"]["rows"] > 0


def test_prepare_then_rerun_does_nothing(
    simulated: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cache = tmp_path / "cache"
    argv = ["prepare", "--source", "sumo", "--raw", str(simulated), "--out", str(cache), "--quiet"]
    assert main([*argv, "--set", "scenes.sample_stride=5"]) == 0
    first = capsys.readouterr().out
    manifest = json.loads((cache / "manifest.json").read_text())
    counts = manifest["counts"]
    assert set(counts) == {"train", "val", "test"} and counts["train"] > 0
    assert f"| train | {counts['train']} |" in first
    assert load_config(cache / "config.toml").scenes.sample_stride == 5
    assert main([*argv, "--set", "scenes.sample_stride=5"]) == 0
    assert "up to date" in capsys.readouterr().out
    assert main([*argv, "--set", "scenes.sample_stride=10"]) == 0  # changed parameter
    assert json.loads((cache / "manifest.json").read_text())["counts"] != counts


def test_bad_input_exits_nonzero_and_leaves_no_cache(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    raw = tmp_path / "trajectories-0400-0415.txt"
    raw.write_text("1 2 3\n")
    cache = tmp_path / "cache"
    argv = ["prepare", "--source", "ngsim", "--raw", str(raw), "--out", str(cache), "--quiet"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"{raw}: line 1 has 3 columns, expected 18" in err
    assert not cache.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")], "partial build left"


def test_bad_override_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["prepare", "--source", "sumo", "--raw", str(tmp_path), "--set", "scenes.histroy=3"]
    assert main(argv) == 2
    assert "unknown key 'histroy'" in capsys.readouterr().err
