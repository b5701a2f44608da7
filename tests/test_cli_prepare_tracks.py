"""``sammp-ext prepare --source tracks --hz HZ --units UNITS``: the flags set data.hz and
data.units, override a config file, reach the manifest and convert the positions."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from sammp_ext.cli import main
from sammp_ext.config import load_config

FT = 0.3048  # metres per foot
HZ = 5  # the scene protocol's rate: scene steps are single frames


def _tracks_csv(path: Path) -> Path:
    """12 vehicles, 3 per lane, lanes 12 ft wide, for 60 frames each (12 s at 5 Hz), in feet:
    vehicle v, lane k = (v - 1) % 3 + 1: x = 6 + 12 (k - 1), y = 10 v + 2 f (frame f)."""
    lines = ["recording,vehicle_id,frame,x,y,lane_id"]
    for v in range(1, 13):
        lane = (v - 1) % 3 + 1
        lines += [f"r,{v},{f},{6 + 12 * (lane - 1)},{10 * v + 2 * f},{lane}" for f in range(60)]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_hz_and_units_flags_reach_the_manifest_and_convert_feet(tmp_path: Path) -> None:
    raw, cache = _tracks_csv(tmp_path / "tracks.csv"), tmp_path / "cache"
    argv = ["prepare", "--source", "tracks", "--raw", str(raw), "--out", str(cache), "--quiet"]
    assert main([*argv, "--hz", str(HZ), "--units", "ft"]) == 0

    manifest = json.loads((cache / "manifest.json").read_text())
    assert manifest["source"] == {"kind": "tracks", "options": {"hz": 5.0, "units": "ft"}}
    (recording,) = manifest["recordings"]
    assert recording["hz"] == 5.0 and recording["step"] == 1  # 5 Hz scenes of 5 Hz frames
    assert manifest["units"] == {"length": "m", "time": "s"}  # converted once, in the reader
    assert sum(manifest["counts"].values()) > 0
    saved = load_config(cache / "config.toml")
    assert (saved.data.hz, saved.data.units) == (5.0, "ft")

    tracks = pq.read_table(cache / "tracks.parquet").to_pydict()
    vid, frame = np.array(tracks["vehicle_id"]), np.array(tracks["frame"])
    assert len(vid) == 12 * 60
    lane = (vid - 1) % 3 + 1
    expected_x = (6.0 + 12.0 * (lane - 1)) * FT  # by hand: 6 ft = 1.8288 m, 18 ft, 30 ft
    expected_y = (10.0 * vid + 2.0 * frame) * FT
    x0, y0 = recording["origin"]  # stored in float32 relative to the recording's origin
    np.testing.assert_allclose(np.array(tracks["x"]) + x0, expected_x, atol=1e-5)
    np.testing.assert_allclose(np.array(tracks["y"]) + y0, expected_y, atol=1e-5)
    first = (vid == 1) & (frame == 0)
    assert np.array(tracks["x"])[first][0] + x0 == pytest.approx(1.8288, abs=1e-6)
    assert np.array(tracks["y"])[first][0] + y0 == pytest.approx(3.048, abs=1e-6)


def test_hz_flag_overrides_the_config_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    raw, cache = _tracks_csv(tmp_path / "tracks.csv"), tmp_path / "cache"
    config = tmp_path / "tracks.toml"
    config.write_text('[data]\nsource = "tracks"\nhz = 10.0\nunits = "ft"\n')
    argv = ["prepare", "--config", str(config), "--raw", str(raw), "--out", str(cache), "--quiet"]
    assert main([*argv, "--hz", "5"]) == 0
    manifest = json.loads((cache / "manifest.json").read_text())
    assert manifest["source"]["options"] == {"hz": 5.0, "units": "ft"}  # units from the file
    assert load_config(cache / "config.toml").data.hz == 5.0
    # --hz wins over --set too: the same inputs as before, so nothing is rebuilt.
    capsys.readouterr()
    assert main([*argv, "--set", "data.hz=10", "--hz", "5"]) == 0
    assert "up to date" in capsys.readouterr().out


@pytest.mark.parametrize("value", ["0", "-1", "inf"])
def test_a_bad_hz_exits_2_naming_the_flag_and_value(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], value: str
) -> None:
    raw, cache = _tracks_csv(tmp_path / "tracks.csv"), tmp_path / "cache"
    argv = ["prepare", "--source", "tracks", "--raw", str(raw), "--out", str(cache), "--quiet"]
    with pytest.raises(SystemExit) as stop:  # argparse checks the number itself
        main([*argv, "--hz", value])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert f"argument --hz: expected float > 0, got '{value}'" in err
    assert not cache.exists()


def test_hz_and_units_are_refused_for_other_sources(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["prepare", "--source", "sumo", "--raw", str(tmp_path), "--out", str(tmp_path / "c")]
    assert main([*argv, "--units", "ft", "--hz", "5"]) == 2
    err = capsys.readouterr().err
    assert "--hz and --units: options of --source tracks only (data.source is 'sumo')" in err
