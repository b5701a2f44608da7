"""A user's mistake is an error naming the thing and what was expected, never a traceback:
exit code 2, nothing written. One case per kind the reliability issue lists."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sammp_ext.config import LanesConfig, ScenesConfig, dumps, load_config
from sammp_ext.data.manifest import read_manifest
from sammp_ext.data.prepare import prepare
from sammp_ext.data.sources.tracks import read_tracks_file
from sammp_ext.errors import CacheError, ConfigError, DataError, SammpError
from sammp_ext.evaluation import evaluate
from tests.synthetic_tracks import driving

REPO = Path(__file__).resolve().parents[1]


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "sammp_ext", *args], capture_output=True, text=True, cwd=cwd,
        env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"},
    )  # fmt: skip


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("user-errors") / "cache"
    prepare([driving(vehicles=30, seconds=20.0)], out, ScenesConfig(sample_stride=10),
            LanesConfig(), sources=[], progress=False)  # fmt: skip
    return out


@pytest.mark.slow
def test_an_out_that_is_a_file_or_lies_under_one(cache: Path, tmp_path: Path) -> None:
    (tmp_path / "afile").write_text("mine\n")
    for out, said in (("afile", "afile: is a file"), ("afile/run", "lies under the file")):
        result = _cli("train", str(REPO / "configs" / "tiny.toml"), "--data", str(cache),
                      "--out", out, "--set", "train.epochs=0", cwd=tmp_path)  # fmt: skip
        assert result.returncode == 2 and said in result.stderr, result.stderr
        assert "Traceback" not in result.stderr
    assert (tmp_path / "afile").read_text() == "mine\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


def test_an_empty_split_is_named(cache: Path, tmp_path: Path) -> None:
    empty = tmp_path / "empty"
    # every vehicle id <= 0.99 x max id: the test split holds at most the last vehicle; with
    # split_val = 1, none
    prepare([driving(vehicles=10, seconds=12.0)], empty, ScenesConfig(split_val=1.0),
            LanesConfig(), sources=[], progress=False)  # fmt: skip
    with pytest.raises(SammpError, match=r"empty: the test split holds no scenes"):
        evaluate(cache=empty, baseline=True, progress=False)


def test_a_manifest_missing_a_key_is_a_cache_error(cache: Path, tmp_path: Path) -> None:
    broken = tmp_path / "broken"
    broken.mkdir()
    manifest = json.loads((cache / "manifest.json").read_text())
    del manifest["recordings"]
    (broken / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(CacheError, match=r"manifest.json: key 'recordings' missing.*--force"):
        read_manifest(broken)


def test_a_folder_where_a_file_is_expected(tmp_path: Path) -> None:
    with pytest.raises(DataError, match=rf"{tmp_path}: is a folder; expected one file"):
        read_tracks_file(tmp_path, hz=10.0)


def test_negative_vehicle_ids_are_refused_with_the_line(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    path.write_text("frame,vehicle_id,x,y\n1,3,0,0\n1,-2,0,5\n")  # the -2 is on line 3
    with pytest.raises(DataError, match=r"t.csv: line 3: column 'vehicle_id' is -2, expected"):
        list(read_tracks_file(path, hz=10.0))


def test_a_run_name_cannot_leave_train_out() -> None:
    for name in ("../../escape", "/tmp/abs", "a/../../b"):
        with pytest.raises(ConfigError, match="name: expected a relative folder path"):
            load_config(None, ["data.source=sumo", ("name", name)])


def test_any_path_survives_the_config_file(tmp_path: Path) -> None:
    odd = 'a "quoted" \\ path\nwith a newline\tand \x01 control'
    config = load_config(None, ["data.source=sumo", ("data.cache", odd)])
    written = tmp_path / "c.toml"
    written.write_text(dumps(config))
    assert load_config(written) == config
