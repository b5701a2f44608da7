"""Every read of a cache checks what it reads (issue 23, items 1 and 3): 64 zeroed bytes in
the middle of a file (its size unchanged) are a CacheError naming the file and the rebuild
command, from the dataset, the readers and training; a manifest whose recorded protocol was
edited is one naming the key, checked against the protocol the data files record (and,
for a cache written before files recorded it, against the manifest's own fingerprint)."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest

from sammp_ext.config import LanesConfig, ScenesConfig, load_config
from sammp_ext.data.cache import (
    PROTOCOL_METADATA,
    describe_files,
    read_cache_tracks,
    read_lanes,
    read_scenes,
    verify_files,
)
from sammp_ext.data.dataset import SceneDataset
from sammp_ext.data.prepare import prepare
from sammp_ext.errors import CacheError
from sammp_ext.training import train
from tests.synthetic_tracks import driving

REPO = Path(__file__).resolve().parents[1]
SCENES = ScenesConfig(sample_stride=10)
LANES = LanesConfig(points=6)
SMALL = [
    "model.feature_size=8", "model.heads=2", "model.decoder_hidden=8", "model.n_mix=2",
    "lanes.points=6", "train.epochs=1", "train.batch_size=8", "train.max_batches_per_epoch=1",
    "train.max_val_batches=1", "train.threads=1",
]  # fmt: skip
FILES = ["tracks.parquet", "train/scenes.parquet", "lanes.parquet"]


def _recording() -> Any:
    return driving(vehicles=30, seconds=20.0, centerlines=True)


def _build(out: Path, *, sources: list[Path] | None = None) -> int:
    """Prepare the cache (from a source file unless ``sources=[]``); how often it was read."""
    calls = []

    def loader() -> Any:
        calls.append(1)
        return iter([_recording()])

    sources = [REPO / "pyproject.toml"] if sources is None else sources
    prepare(loader, out, SCENES, LANES, sources=sources, progress=False)
    return len(calls)


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("integrity") / "cache"
    _build(out)
    return out


@pytest.fixture()
def cache(built: Path, tmp_path: Path) -> Path:
    out = tmp_path / "cache"
    shutil.copytree(built, out)
    return out


def _zero_middle(path: Path, count: int = 64) -> None:
    """Zero ``count`` bytes in the middle of the data of ``path`` (its largest column chunk:
    the small files of a test cache are mostly footer), checked: they were not all zero, and
    the size is unchanged."""
    meta = pq.read_metadata(path)
    chunks = [meta.row_group(r).column(c) for r in range(meta.num_row_groups)
              for c in range(meta.num_columns)]  # fmt: skip
    largest = max(chunks, key=lambda c: c.total_compressed_size)
    assert largest.total_compressed_size > count
    start = largest.dictionary_page_offset or largest.data_page_offset
    middle = start + largest.total_compressed_size // 2 - count // 2
    data = bytearray(path.read_bytes())
    assert any(data[middle : middle + count]), "the bytes to zero are zero already"
    data[middle : middle + count] = bytes(count)
    size = path.stat().st_size
    path.write_bytes(bytes(data))
    assert path.stat().st_size == size


def _reads(cache: Path) -> dict[str, Any]:
    """Every reader of a cache file, by the file it reads."""
    return {
        "tracks.parquet": lambda: read_cache_tracks(cache),
        "train/scenes.parquet": lambda: read_scenes(cache, "train"),
        "lanes.parquet": lambda: read_lanes(cache, 1),
    }


@pytest.mark.parametrize("name", FILES)
def test_zeroed_bytes_are_found_by_every_read_of_the_file(cache: Path, name: str) -> None:
    path = cache / name
    _zero_middle(path)
    named = rf"{re.escape(str(path))}: its content differs .*--force"
    with pytest.raises(CacheError, match=named):
        _reads(cache)[name]()
    with pytest.raises(CacheError, match=named):
        SceneDataset(cache, "train", lanes=True)
    with pytest.raises(CacheError, match=named):
        verify_files(cache, checksums=True)
    for other, read in _reads(cache).items():  # the other files still read
        if other != name:
            read()


def test_zeroed_tracks_stop_training_before_it_writes(cache: Path, tmp_path: Path) -> None:
    path = cache / "tracks.parquet"
    _zero_middle(path)
    run = tmp_path / "run"
    with pytest.raises(CacheError, match=rf"{re.escape(str(path))}: its content differs"):
        train(load_config(None, SMALL), data=cache, out=run, progress=False)
    assert not run.exists()


def test_the_data_files_record_the_protocol_of_their_manifest(cache: Path) -> None:
    manifest = json.loads((cache / "manifest.json").read_text())
    for name in [*FILES, "val/scenes.parquet", "test/scenes.parquet"]:
        recorded = pq.read_schema(cache / name).metadata[PROTOCOL_METADATA]
        assert json.loads(recorded) == manifest["protocol"]
    assert manifest["protocol"]["scenes"]["history"] == 16


def _edit(cache: Path, section: str, key: str, value: Any) -> Any:
    path = cache / "manifest.json"
    manifest = json.loads(path.read_text())
    before = manifest["protocol"][section][key]
    manifest["protocol"][section][key] = value
    path.write_text(json.dumps(manifest))
    return before


EDITS = [
    ("scenes", "history", 8), ("scenes", "future", 30), ("scenes", "rate_hz", 10.0),
    ("scenes", "sample_stride", 1), ("lanes", "points", 20), ("lanes", "assign", "bands"),
]  # fmt: skip


@pytest.mark.parametrize(("section", "key", "value"), EDITS)
def test_an_edited_protocol_in_the_manifest_is_a_cache_error_naming_the_key(
    cache: Path, tmp_path: Path, section: str, key: str, value: Any
) -> None:
    before = _edit(cache, section, key, value)
    assert before != value
    named = (
        rf"manifest.json: protocol\.{section}\.{key} is {re.escape(repr(value))} there, but "
        rf".*\.parquet was written with {re.escape(repr(before))}.*--force"
    )
    with pytest.raises(CacheError, match=named):
        SceneDataset(cache, "train")
    with pytest.raises(CacheError, match=named):
        read_scenes(cache, "val")
    with pytest.raises(CacheError, match=named):
        verify_files(cache)
    run = tmp_path / "run"
    with pytest.raises(CacheError, match=named):  # before the config's own check
        train(load_config(None, [*SMALL, f"{section}.{key}={json.dumps(value)}"]), data=cache,
              out=run, progress=False)  # fmt: skip
    assert not run.exists()


def test_prepare_rebuilds_a_cache_whose_manifest_protocol_was_edited(cache: Path) -> None:
    assert _build(cache) == 0  # up to date
    _edit(cache, "scenes", "history", 8)
    assert _build(cache) == 1  # not up to date: rebuilt
    assert SceneDataset(cache, "train").scenes_config.history == 16


def _as_written_before(cache: Path) -> None:
    """The cache as this library wrote it before files recorded their protocol: the same
    tables without that metadata, the manifest's file list describing them."""
    for path in cache.rglob("*.parquet"):
        table = pq.read_table(path)
        pq.write_table(table.replace_schema_metadata(None), path, compression="zstd")
        assert PROTOCOL_METADATA not in (pq.read_schema(path).metadata or {})
    manifest_path = cache / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    manifest["files"] = describe_files(cache)
    manifest_path.write_text(json.dumps(manifest))


def test_a_cache_written_before_is_read_and_checked_by_its_fingerprint(cache: Path) -> None:
    _as_written_before(cache)
    fresh = SceneDataset(cache, "train", lanes=True)
    assert len(fresh) > 0 and fresh.scenes_config.history == 16
    _edit(cache, "scenes", "history", 8)
    with pytest.raises(CacheError, match=r"manifest.json: its protocol.* no longer give its fing"):
        SceneDataset(cache, "train")


def test_a_cache_written_before_from_memory_cannot_be_checked_and_is_refused(
    tmp_path: Path,
) -> None:
    out = tmp_path / "cache"
    _build(out, sources=[])
    SceneDataset(out, "train")
    _as_written_before(out)
    with pytest.raises(CacheError, match=r"records no scene protocol.*cannot be checked.*--force"):
        SceneDataset(out, "train")
    assert _build(out, sources=[]) == 1  # prepare rebuilds it rather than call it up to date
    SceneDataset(out, "train")


def test_a_manifest_without_its_file_list_is_refused(cache: Path) -> None:
    path = cache / "manifest.json"
    manifest = json.loads(path.read_text())
    del manifest["files"]
    path.write_text(json.dumps(manifest))
    with pytest.raises(CacheError, match=r"lists no data files .* cannot be checked.*--force"):
        SceneDataset(cache, "train")
    with pytest.raises(CacheError, match="lists no data files"):
        verify_files(cache)


def test_an_intact_cache_reads_the_same_positions_as_its_files(cache: Path) -> None:
    # the checked read parses the very bytes it checked: the positions are the file's
    plain = pq.read_table(cache / "tracks.parquet")
    checked = read_cache_tracks(cache)
    assert np.array_equal(plain["x"].to_numpy(), checked["x"].to_numpy())
    assert checked.num_rows == plain.num_rows > 0
