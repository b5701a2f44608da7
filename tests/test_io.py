"""``sammp_ext.io.atomic_path``: the one atomic writer (a kill or an error mid-write leaves the
old file whole, and no temporary file behind)."""

from __future__ import annotations

import stat
from pathlib import Path

import pytest

from sammp_ext.io import atomic_path, atomic_write_bytes


def test_the_new_content_replaces_the_old_and_is_readable_by_all(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "out.bin"
    atomic_write_bytes(path, b"old")
    for sync in (False, True):
        with atomic_path(path, sync=sync, suffix=".parquet") as tmp:
            assert tmp.parent == path.parent and tmp.name.endswith(".parquet")
            assert path.read_bytes() == b"old"  # not replaced while the block runs
            tmp.write_bytes(b"new")
        assert path.read_bytes() == b"new"
        assert stat.S_IMODE(path.stat().st_mode) == 0o644
        path.write_bytes(b"old")
    assert sorted(p.name for p in path.parent.iterdir()) == ["out.bin"]


def test_an_error_in_the_block_keeps_the_old_file_and_leaves_no_temporary(tmp_path: Path) -> None:
    path = tmp_path / "out.txt"
    path.write_text("old")
    with pytest.raises(RuntimeError, match="half-way"), atomic_path(path) as tmp:
        tmp.write_text("half")
        raise RuntimeError("half-way")
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]
