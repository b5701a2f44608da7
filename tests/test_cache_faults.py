"""The cache's fault suite: a truncated, bit-flipped, deleted or replaced file, or an edited
manifest, is found (by every read: sizes and checksums of what it reads; by prepare when it
compares and with ``prepare --verify``), reported with the file and the rebuild command, and
rebuilt by the next prepare."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from sammp_ext.config import LanesConfig, ScenesConfig
from sammp_ext.data.cache import verify_files
from sammp_ext.data.dataset import SceneDataset
from sammp_ext.data.prepare import prepare
from sammp_ext.errors import CacheError
from tests.synthetic_tracks import driving

REPO = Path(__file__).resolve().parents[1]


def _build(out: Path) -> int:
    calls = []

    def loader():
        calls.append(1)
        return iter([driving(vehicles=20, seconds=15.0)])

    scenes = ScenesConfig(sample_stride=10)
    prepare(loader, out, scenes, LanesConfig(), sources=[REPO / "pyproject.toml"], progress=False)
    return len(calls)


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[:-7])


def _flip(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x40
    path.write_bytes(bytes(data))


FAULTS: dict[str, tuple[Callable[[Path], None], bool]] = {
    # fault -> (what it does to the file, whether a size check finds it)
    "truncated": (_truncate, True),
    "bit flipped": (_flip, False),
    "deleted": (lambda p: p.unlink(), True),
}


@pytest.mark.parametrize("fault", sorted(FAULTS))
@pytest.mark.parametrize("name", ["tracks.parquet", "train/scenes.parquet"])
def test_a_damaged_file_is_found_named_and_rebuilt(tmp_path: Path, fault: str, name: str) -> None:
    out = tmp_path / "cache"
    assert _build(out) == 1
    damage, _ = FAULTS[fault]
    damage(out / name)
    with pytest.raises(CacheError, match=rf"{re.escape(str(out / name))}: .*--force"):
        verify_files(out, checksums=True)
    with pytest.raises(CacheError, match=re.escape(str(out / name))):  # by size or content
        SceneDataset(out, "train")
    assert _build(out) == 1  # not "up to date": rebuilt
    verify_files(out, checksums=True)
    SceneDataset(out, "train")


def test_an_edited_manifest_is_not_up_to_date(tmp_path: Path) -> None:
    out = tmp_path / "cache"
    _build(out)
    path = out / "manifest.json"
    manifest = json.loads(path.read_text())
    manifest["files"]["tracks.parquet"]["sha256"] = "0" * 64
    path.write_text(json.dumps(manifest))
    assert _build(out) == 1


@pytest.mark.slow
def test_prepare_verify_on_the_command_line(tmp_path: Path) -> None:
    out = tmp_path / "cache"
    _build(out)

    def verify() -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "sammp_ext", "prepare", "--verify", "--out", str(out)],
            capture_output=True, text=True, env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin"},
        )  # fmt: skip

    assert verify().returncode == 0
    _flip(out / "val" / "scenes.parquet")
    result = verify()
    assert result.returncode == 2 and "val/scenes.parquet: its content differs" in result.stderr
