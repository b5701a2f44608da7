"""The GPU benchmarks run on a CPU too: ``benchmarks/gpu_epoch.py`` and
``benchmarks/loader_workers.py`` on a small synthetic cache with lanes, their tables checked
row by row (a figure a benchmark prints must be a positive, finite rate)."""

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
        and not line.startswith("| workers")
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
         "--warmup", "2"]
    )  # fmt: skip
    rows = _rows(capsys.readouterr().out, 6)
    assert [r[0] for r in rows] == ["0", "1", "2"]  # the one-process baseline first
    assert _number(rows[0][3]) == 1.0
    for r in rows:
        assert all(_number(c) > 0 for c in (r[2], r[4], r[5]))
