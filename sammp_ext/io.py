"""File helpers: atomic writes (the library's only ones), the freshness test of the jobs that
reuse what is done, folder checks, the check of a command's outputs and folder locks."""

from __future__ import annotations

import fcntl
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from sammp_ext.errors import FolderLocked, SammpError


@contextmanager
def atomic_path(path: str | Path, *, sync: bool = False, suffix: str = "") -> Iterator[Path]:
    """A temporary path beside ``path`` for the block to write; renamed to ``path`` when the
    block ends, removed if it raises. A reader (or a kill) sees the old file or the new one,
    never half of one. ``sync`` flushes the file to disk before the rename (checkpoints);
    ``suffix`` ends the temporary name (for programs that pick a format by extension)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, 0o644)  # mkstemp makes 0600 files; outputs are meant to be shared
        if sync:
            fd = os.open(tmp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (``atomic_path``)."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path: str | Path, text: str) -> None:
    """``atomic_write_bytes`` of ``text`` in UTF-8."""
    atomic_write_bytes(path, text.encode())


def up_to_date(output: Path, *sources: Path) -> bool:
    """``output`` exists and is not older than any of ``sources``."""
    return output.is_file() and all(output.stat().st_mtime >= s.stat().st_mtime for s in sources)


def check_folder_path(folder: str | Path, what: str) -> Path:
    """``folder`` as a ``Path`` if it is, or can become, a folder: neither it nor a parent is
    an existing file; else ``SammpError`` naming it and ``what`` it should be."""
    folder = Path(folder)
    for path in (folder, *folder.parents):
        if path.exists() and not path.is_dir():
            where = "is a file" if path == folder else f"lies under the file {path}"
            raise SammpError(f"{folder}: {where}; expected {what} (a folder)")
    return folder


def check_output(path: str | Path, option: str, *, folder: bool) -> Path:
    """``path`` as a ``Path`` if a job can write it: an output ``folder`` (else a file) that
    can be created, or already is one, where this process may write. Checked before any work
    (the command line checks every output option with it); a ``SammpError`` otherwise, one
    line naming ``option``, the path and why. Nothing is left behind: writability is tried
    with a temporary file, removed at once, in the output folder when it exists, else in the
    nearest existing folder above it (where the folders to create would go)."""
    path = Path(path)
    what = "an output folder" if folder else "an output file"

    def refuse(why: str) -> SammpError:
        return SammpError(f"{option} {path}: {why}; expected {what} in a folder you can write")

    try:
        if path.exists():
            if folder and not path.is_dir():
                raise refuse("is a file")
            if not folder and path.is_dir():
                raise refuse("is a folder")
        above = (path, *path.parents) if folder else path.parents
        nearest = next((p for p in above if p.exists()), Path("."))
    except OSError as exc:  # a folder above that may not be searched
        raise refuse(f"cannot be reached ({exc.strerror or exc})") from None
    if not nearest.is_dir():
        raise refuse(f"lies under the file {nearest}")
    try:
        fd, name = tempfile.mkstemp(prefix=".sammp-write-check.", dir=nearest)
    except OSError as exc:
        raise refuse(f"cannot create a file in {nearest} ({exc.strerror or exc})") from None
    os.close(fd)
    os.unlink(name)
    return path


def lock_path(folder: str | Path) -> Path:
    """The lock file of ``folder``: the hidden ``.NAME.lock`` beside it (outside the folder,
    so that a job may replace the folder whole)."""
    folder = Path(folder)
    return folder.parent / f".{folder.name}.lock"


@contextmanager
def folder_lock(folder: str | Path, what: str) -> Iterator[None]:
    """Hold an exclusive OS lock (``fcntl.flock``) on ``folder`` while the block runs.

    A second job on the same folder fails at once with ``FolderLocked``, naming the holder's
    pid. The OS releases the lock when its holder exits, however it exits, so a killed job
    leaves no stale lock: only its unlocked lock file, which the next job takes over. The
    holder removes the file when it is done, so a finished job leaves nothing behind.
    ``what`` names the job in the message ("training run", "cache build").
    """
    path = lock_path(folder)
    fd = _locked_file(path, Path(folder), what)
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        path.unlink(missing_ok=True)  # while still locked: nobody can take the old file now
        os.close(fd)


def _locked_file(path: Path, folder: Path, what: str) -> int:
    """An open, locked descriptor of ``path``. A holder removes the file on release, so a
    lock won on a file that is no longer at ``path`` is let go and taken again."""
    for _ in range(100):
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise SammpError(
                f"{folder}: cannot create its lock file {path} ({exc.strerror}); expected a "
                "folder path whose parent is a writable folder"
            ) from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise FolderLocked(
                f"{folder}: another {what} is writing here (pid {holder}, lock {path}); wait "
                "for it to end or choose another folder"
            ) from None
        try:
            current = os.stat(path).st_ino
        except FileNotFoundError:
            current = -1
        if current == os.fstat(fd).st_ino:
            return fd
        os.close(fd)  # the file was removed by its holder after we opened it: again
    raise FolderLocked(f"{folder}: could not take its lock {path}")
