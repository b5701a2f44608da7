"""``sammp-ext stats`` gives each dataset its own lane settings (issue 23): two roads with
lanes of different widths are compared with bands of each one's width. The oracle is the
Python API called on each dataset alone with its own width."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sammp_ext.cli import main
from sammp_ext.config import load_config
from sammp_ext.stats import load_recordings_for_stats, traffic_stats
from sammp_ext.stats.report import run_stats

RATE = "lane_changes_per_vehicle_km"


def drifting_csv(path: Path, drift_m: float, vehicles: int = 6, seconds: float = 30.0) -> Path:
    """Vehicles at 15 m/s drifting steadily across the road by ``drift_m`` metres (a tracks
    CSV at 10 Hz without lane ids): the lane changes counted depend on the band width."""
    rng = np.random.default_rng(1)
    lines = ["recording,vehicle_id,frame,x,y"]
    for v in range(1, vehicles + 1):
        f = np.arange(int(seconds * 10))
        t = f / 10.0
        x = 0.3 * v + drift_m * t / seconds + rng.normal(0.0, 0.02, len(f))
        y = 15.0 * t + 8.0 * v
        lines += [f"r,{v},{a},{b:.4f},{c:.4f}" for a, b, c in zip(f, x, y, strict=True)]
    path.write_text("\n".join(lines) + "\n")
    return path


def rate(path: Path, width: float, origin: float | str = "min") -> float:
    """The oracle: the API on one dataset with its own width."""
    recordings = load_recordings_for_stats(path, source="tracks", hz=10.0)
    stats = traffic_stats(recordings, lane_width_m=width, band_origin=origin)
    return float(stats.scalars[RATE])


@pytest.fixture
def roads(tmp_path: Path) -> tuple[Path, Path]:
    return drifting_csv(tmp_path / "i80.csv", 11.0), drifting_csv(tmp_path / "us101.csv", 9.0)


def _json(argv: list[str], capsys: pytest.CaptureFixture[str]) -> dict:  # type: ignore[type-arg]
    assert main([*argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)  # type: ignore[no-any-return]


def _base(a: Path, b: Path) -> list[str]:
    return ["stats", str(a), "--source", "tracks", "--hz", "10", "--against", str(b)]


def test_each_dataset_gets_its_own_lane_width(
    roads: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    a, b = roads
    # the widths matter here: one width for both would give other rates
    assert rate(a, 3.7) != rate(a, 2.5) and rate(b, 2.5) != rate(b, 3.7)
    argv = [*_base(a, b), "--lane-width", "3.7", "--against-lane-width", "2.5"]
    report = _json(argv, capsys)
    assert report["data"]["scalars"][RATE] == pytest.approx(rate(a, 3.7), rel=1e-12)
    assert report["against"]["scalars"][RATE] == pytest.approx(rate(b, 2.5), rel=1e-12)
    assert report["data"]["params"]["lane_width_m"] == 3.7
    assert report["against"]["params"]["lane_width_m"] == 2.5
    expected = (rate(a, 3.7) - rate(b, 2.5)) / rate(b, 2.5)
    assert report["comparison"][RATE]["relative_error"] == pytest.approx(expected, rel=1e-12)
    # and the other way round
    argv = [*_base(a, b), "--lane-width", "2.5", "--against-lane-width", "3.7"]
    report = _json(argv, capsys)
    assert report["data"]["scalars"][RATE] == pytest.approx(rate(a, 2.5), rel=1e-12)
    assert report["against"]["scalars"][RATE] == pytest.approx(rate(b, 3.7), rel=1e-12)


def test_the_single_width_still_applies_to_both(
    roads: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    a, b = roads
    for option in (["--set", "lanes.lane_width_m=2.5"], ["--lane-width", "2.5"]):
        report = _json([*_base(a, b), *option], capsys)
        assert report["data"]["scalars"][RATE] == pytest.approx(rate(a, 2.5), rel=1e-12)
        assert report["against"]["scalars"][RATE] == pytest.approx(rate(b, 2.5), rel=1e-12)
    # --set gives DATA's width, --against-lane-width OTHER's
    argv = [*_base(a, b), "--set", "lanes.lane_width_m=2.5", "--against-lane-width", "3.7"]
    report = _json(argv, capsys)
    assert report["data"]["scalars"][RATE] == pytest.approx(rate(a, 2.5), rel=1e-12)
    assert report["against"]["scalars"][RATE] == pytest.approx(rate(b, 3.7), rel=1e-12)


def test_band_origins_and_the_table(
    roads: tuple[Path, Path], capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    a, b = roads
    argv = [*_base(a, b), "--against-lane-width", "2.5", "--against-band-origin", "fit"]
    report = _json(argv, capsys)
    assert report["data"]["params"]["band_origin"] == "min"
    assert report["against"]["params"]["band_origin"] == "fit"
    assert report["against"]["scalars"][RATE] == pytest.approx(rate(b, 2.5, "fit"), rel=1e-12)
    out = tmp_path / "out"
    assert main([*argv, "--lane-width", "3.5", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "lanes: DATA auto, 3.5 m bands from min; OTHER auto, 2.5 m bands from fit" in text
    assert load_config(out / "config.toml").lanes.lane_width_m == 3.5  # DATA's, as --set
    assert "lanes:" not in main_table(a, b, capsys)  # the same settings: no lanes line


def main_table(a: Path, b: Path, capsys: pytest.CaptureFixture[str]) -> str:
    assert main(_base(a, b)) == 0
    return capsys.readouterr().out


def test_the_python_api(roads: tuple[Path, Path]) -> None:
    a, b = roads
    config = load_config(None, [("data.source", "tracks"), ("data.hz", 10.0)])
    result = run_stats(config, a, against=b, lane_width_m=3.7, against_lane_width_m=2.5)
    assert result.against is not None
    assert result.data.scalars[RATE] == pytest.approx(rate(a, 3.7), rel=1e-12)
    assert result.against.scalars[RATE] == pytest.approx(rate(b, 2.5), rel=1e-12)
    same = run_stats(config.replace(**{"lanes.lane_width_m": 2.5}), a, against=b)
    assert same.against is not None
    assert same.against.scalars[RATE] == pytest.approx(rate(b, 2.5), rel=1e-12)
