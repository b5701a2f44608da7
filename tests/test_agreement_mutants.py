"""Agreement checks that the mutation pass found untested (sammp_ext.runs.agreement): a lane
model whose config says another ``lanes.estimate_centerlines`` than its cache's is refused,
with a hint spelled as TOML (``true`` / ``false``), and training refuses a cache file of
another size than its manifest records before it writes anything."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

from sammp_ext.config import LanesConfig, ScenesConfig, load_config
from sammp_ext.data.manifest import read_manifest
from sammp_ext.data.prepare import prepare
from sammp_ext.errors import CacheError
from sammp_ext.runs.agreement import DataMismatch, check_config_on_cache, check_training_data
from tests.synthetic_tracks import driving

LANE = ["model.lanes=true", "lanes.points=6"]


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("agreement-mutants") / "cache"
    recording = driving(vehicles=20, seconds=20.0, centerlines=True)
    prepare([recording], out, ScenesConfig(sample_stride=10), LanesConfig(points=6),
            sources=[], progress=False)  # fmt: skip
    return out


def test_a_lane_config_of_other_estimated_centerlines_is_refused_with_a_toml_hint(
    cache: Path,
) -> None:
    manifest = read_manifest(cache)
    assert manifest.lanes_config.estimate_centerlines is False
    config = load_config(None, [*LANE, "lanes.estimate_centerlines=true"])
    message = (
        r"train: lanes.estimate_centerlines is True in the config, but the cache "
        rf"{re.escape(str(cache))} was prepared with lanes.estimate_centerlines = False; "
        r"expected the same \(train on it with --set lanes.estimate_centerlines=false, or "
        r"prepare a cache with lanes.estimate_centerlines = true\)"
    )
    with pytest.raises(DataMismatch, match=message):
        check_config_on_cache(config, manifest, cache, "train")
    # the base model reads no lanes: the key does not matter for it; the cache's own value passes
    base = load_config(None, ["lanes.estimate_centerlines=true"])
    check_config_on_cache(base, manifest, cache, "train")
    check_config_on_cache(load_config(None, LANE), manifest, cache, "train")


def test_training_checks_the_files_sizes_before_it_writes(cache: Path, tmp_path: Path) -> None:
    config = load_config(None, LANE)
    assert check_training_data(config, cache, "train", allow_missing_lanes=False).fingerprint
    copy = Path(shutil.copytree(cache, tmp_path / "cache"))
    parquet = sorted(copy.glob("*.parquet"))[0]
    parquet.write_bytes(parquet.read_bytes() + b"\0")  # one byte more than the manifest says
    with pytest.raises(CacheError, match=re.escape(parquet.name)):
        check_training_data(config, copy, "train", allow_missing_lanes=False)
