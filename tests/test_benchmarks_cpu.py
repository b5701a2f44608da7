"""The GPU benchmarks run on a CPU too: ``benchmarks/gpu_epoch.py`` and
``benchmarks/loader_workers.py`` on a small synthetic cache with lanes, and
``benchmarks/interaction.py`` on a synthetic location, their tables checked row by row (a
figure a benchmark prints must be a positive, finite rate)."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest
from synthetic_tracks import driving

from sammp_ext.config import LanesConfig, ScenesConfig
from sammp_ext.data.prepare import prepare

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("bench") / "cache"
    recordings = [driving("a", vehicles=60, seed=3, centerlines=True)]
    prepare(
        recordings, out, ScenesConfig(sample_stride=2), LanesConfig(), sources=[], progress=False
    )
    return out


def _rows(text: str, columns: int) -> list[list[str]]:
    rows = [
        [c.strip() for c in line.strip().strip("|").split("|")]
        for line in text.splitlines()
        if line.startswith("| ")
        and not line.startswith("| model")
        and not line.startswith(("| workers", "| step |", "| tokens |"))
    ]
    assert all(len(r) == columns for r in rows), rows
    return rows


def _number(cell: str) -> float:
    return float(re.sub(r"[,%a-zA-Z ]", "", cell))


@pytest.fixture()
def benchmarks_on_path(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(BENCHMARKS))


def test_gpu_epoch_runs_on_a_cpu_and_reports_every_configuration(
    cache: Path, benchmarks_on_path: None, capsys: pytest.CaptureFixture[str]
) -> None:
    import gpu_epoch

    gpu_epoch.main(
        ["--data", str(cache), "--device", "cpu", "--steps", "2", "--batch-sizes", "4,8",
         "--precisions", "fp32", "--models", "base,lane", "--threads", "1"]
    )  # fmt: skip
    text = capsys.readouterr().out
    assert "0 loader worker(s)" in text  # auto: none on a CPU
    rows = _rows(text, 8)
    assert [(r[0], r[1], r[2]) for r in rows] == [
        ("base", "4", "fp32"), ("base", "8", "fp32"), ("lane", "4", "fp32"), ("lane", "8", "fp32")
    ]  # fmt: skip
    for r in rows:
        scenes, agents, hours = _number(r[3]), _number(r[4]), _number(r[7])
        assert scenes > 0 and agents >= scenes and math.isfinite(hours)
        assert 0 <= _number(r[6]) <= 100  # data wait, a share


def test_loader_workers_measures_the_worker_counts_against_one_process(
    cache: Path, benchmarks_on_path: None, capsys: pytest.CaptureFixture[str]
) -> None:
    import loader_workers

    loader_workers.main(
        ["--data", str(cache), "--workers", "1,2", "--batch-size", "8", "--batches", "6",
         "--warmup", "2", "--open-repeats", "2"]
    )  # fmt: skip
    workers, checked = capsys.readouterr().out.split("Checked reads")
    rows = _rows(workers, 6)
    assert [r[0] for r in rows] == ["0", "1", "2"]  # the one-process baseline first
    assert _number(rows[0][3]) == 1.0
    for r in rows:
        assert all(_number(c) > 0 for c in (r[2], r[4], r[5]))
    # the checked reads against the same opens with the checks patched out, then an epoch
    opened, whole, inside = [r for r in _rows(checked, 4) if r[0] != "measure"]
    assert [opened[0], whole[0]] == ["open", "open + one epoch"]
    assert inside[0].startswith("of which the checks")
    assert all(_number(c) > 0 for r in (opened, whole) for c in r[1:])
    assert _number(whole[1]) > _number(opened[1])  # the epoch is in it
    assert 0 < _number(inside[1]) <= _number(opened[1])  # timed inside the checked opens
    share = re.search(r"The checks cost (-?[0-9.]+) % of opening and iterating", checked)
    assert share is not None and math.isfinite(float(share.group(1)))


def test_the_interaction_benchmark_reads_builds_and_windows_a_synthetic_location(
    tmp_path: Path, benchmarks_on_path: None, capsys: pytest.CaptureFixture[str]
) -> None:
    import interaction
    from interaction_files import write_root

    root = write_root(tmp_path / "root", ["DR_TEST_Roundabout_AB"], files=3)
    interaction.main(
        ["--root", str(root), "--location", "DR_TEST_Roundabout_AB", "--scenes", "2000",
         "--sample", "50", "--repeats", "1"]
    )  # fmt: skip
    out = capsys.readouterr().out
    reading = _rows(out.split("Lane tokens")[0], 4)
    tokens = _rows(out.split("Lane tokens")[1], 6)
    assert reading[0][0].startswith("pyarrow.csv") and len(reading) == 3
    assert _number(reading[0][3]) == 1.0
    assert all(_number(c) > 0 for r in reading for c in r[1:])
    assert len(tokens) == 4 and all(_number(r[2]) > 0 for r in tokens)
    # merging coinciding routes never gives more tokens than keeping every window
    assert _number(tokens[0][4]) <= _number(tokens[1][4])
