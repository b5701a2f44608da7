"""Source adapters: each reads one kind of raw data into ``list[Recording]`` (metres, seconds).

``read_source(kind, path, **options)`` dispatches on ``kind`` (``SOURCES``); readers are
imported on first use, so that reading NGSIM needs neither SUMO nor h5py to be imported.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, cast

from sammp_ext.data.schema import Recording
from sammp_ext.errors import ConfigError, DataError

# kind -> (module, reader function); each reader is ``reader(path, **options)``
SOURCES: dict[str, tuple[str, str]] = {
    "ngsim": ("sammp_ext.data.sources.ngsim", "read_ngsim"),
    "deo-mat": ("sammp_ext.data.sources.deo_mat", "read_deo_mat"),
    "sumo": ("sammp_ext.data.sources.sumo", "read_sumo"),
    "tracks": ("sammp_ext.data.sources.tracks", "read_tracks_file"),
}


def reader(kind: str) -> Callable[..., list[Recording]]:
    """The reader function of a source kind; ``DataError`` listing the kinds if unknown."""
    if kind not in SOURCES:
        raise DataError(f"unknown data source {kind!r}; expected one of {', '.join(SOURCES)}")
    module, name = SOURCES[kind]
    return cast(Callable[..., list[Recording]], getattr(importlib.import_module(module), name))


# readers that can also hand over one recording at a time (bounded memory in `prepare`)
ITERATORS: dict[str, tuple[str, str]] = {
    "ngsim": ("sammp_ext.data.sources.ngsim", "iter_ngsim"),
}


def read_source(kind: str, path: str | Path, **options: Any) -> list[Recording]:
    """Read ``path`` with the reader of ``kind``; an option it does not take is a ConfigError."""
    read = reader(kind)
    _check_options(kind, read, options)
    return read(path, **options)


def iter_source(kind: str, path: str | Path, **options: Any) -> Iterator[Recording]:
    """The recordings of ``path`` one at a time: streamed where the source can (NGSIM
    folders: one file in memory at a time), else those of ``read_source``."""
    read = reader(kind)
    _check_options(kind, read, options)
    if kind in ITERATORS:
        module, name = ITERATORS[kind]
        stream = getattr(importlib.import_module(module), name)(path, **options)
        return cast(Iterator[Recording], stream)
    return iter(read(path, **options))


def _check_options(kind: str, read: Callable[..., object], options: dict[str, Any]) -> None:
    accepted = [
        p.name for p in inspect.signature(read).parameters.values() if p.kind == p.KEYWORD_ONLY
    ]
    unknown = sorted(set(options) - set(accepted))
    if unknown:
        raise ConfigError(
            f"data source {kind!r}: unknown option(s) {', '.join(unknown)}; "
            f"it takes {', '.join(accepted) or 'none'}"
        )
