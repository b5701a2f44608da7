"""One writer at a time: a training run or a cache build whose folder another process holds
fails at once with FolderLocked naming that process; a killed holder leaves no stale lock."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from sammp_ext.config import LanesConfig, ScenesConfig, load_config
from sammp_ext.data.prepare import prepare
from sammp_ext.errors import FolderLocked, SammpError
from sammp_ext.io import folder_lock, lock_path
from sammp_ext.training import train
from tests.synthetic_tracks import driving

REPO = Path(__file__).resolve().parents[1]
HOLD = """\
import sys, time
from sammp_ext.io import folder_lock
with folder_lock(sys.argv[1], "x"):
    print("held", flush=True)
    time.sleep(120)
"""


@contextmanager
def held_by_another_process(folder: Path) -> Iterator[subprocess.Popen[str]]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(folder)], stdout=subprocess.PIPE, text=True, env=env
    )
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "held"
        yield proc
    finally:
        proc.kill()
        proc.wait()


def test_a_held_cache_refuses_a_second_build_and_a_killed_holder_frees_it(tmp_path: Path) -> None:
    out = tmp_path / "cache"
    recording = driving(vehicles=10, seconds=12.0)
    with held_by_another_process(out) as holder:
        with pytest.raises(FolderLocked, match=rf"{out}: another cache build .*pid {holder.pid}"):
            prepare([recording], out, ScenesConfig(), LanesConfig(), sources=[], progress=False)
        assert not out.exists()  # nothing written
        holder.send_signal(signal.SIGKILL)
        holder.wait()
        result = prepare([recording], out, ScenesConfig(), LanesConfig(), sources=[],
                         progress=False)  # fmt: skip
    assert not result.skipped and (out / "manifest.json").is_file()
    assert lock_path(out).parent == out.parent and not lock_path(out).exists()  # cleaned up


def test_a_held_run_folder_refuses_a_second_training(tmp_path: Path) -> None:
    run = tmp_path / "run"
    config = load_config(None, ["data.source=sumo", "data.cache=nowhere"])
    with held_by_another_process(run) as holder:
        with pytest.raises(FolderLocked, match=rf"another training run .*pid {holder.pid}"):
            train(config, out=run, progress=False)
    assert not run.exists()


def test_the_lock_is_exclusive_within_one_process_too_and_released_on_error(tmp_path: Path) -> None:
    folder = tmp_path / "f"
    with folder_lock(folder, "job"):
        with pytest.raises(FolderLocked, match=f"pid {os.getpid()}"):
            with folder_lock(folder, "job"):
                pass
    with pytest.raises(RuntimeError), folder_lock(folder, "job"):
        raise RuntimeError("the job failed")
    with folder_lock(folder, "job"):  # released by the failure
        pass


def test_a_lock_under_a_file_is_a_clear_error(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("x")
    with pytest.raises(SammpError, match="cannot create its lock file"):
        with folder_lock(tmp_path / "file" / "cache", "cache build"):
            pass
