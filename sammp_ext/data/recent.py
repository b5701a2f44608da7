"""The recent positions of the vehicles present at one frame: what a forecast starts from.

``checked_tracks_table`` checks a user's tracks table, ``read_tracks_file_recording`` reads one
recording of a tracks file, ``histories_at`` cuts each vehicle's last points before ``t0``
(as the scenes of the cache are cut); ``sammp_ext.inference.Forecaster`` uses them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from sammp_ext.data.schema import make_tracks_table
from sammp_ext.data.sources import read_source
from sammp_ext.data.sources._parse import numeric_column
from sammp_ext.errors import DataError


def checked_tracks_table(table: pa.Table, hz: float, name: str | None) -> pa.Table:
    """A tracks table (``frame``, ``vehicle_id``, ``x``, ``y`` [m], optional ``recording``,
    of which ``name`` is chosen) checked and sorted as a tracks file is (``TRACKS_SCHEMA``)."""
    missing = [c for c in ("frame", "vehicle_id", "x", "y") if c not in table.column_names]
    if missing:
        raise DataError(
            f"tracks table: missing column(s) {', '.join(missing)}; it has {table.column_names}"
        )
    if "recording" in table.column_names:
        names = sorted(set(table["recording"].to_pylist()))
        if name is None and len(names) > 1:
            raise DataError(f"tracks table: holds recordings {names}; pass recording= to choose")
        if name is not None:
            table = table.filter(pc.equal(table["recording"], name))
            if table.num_rows == 0:
                raise DataError(f"tracks table: no recording {name!r}; it holds {names}")
    if table.num_rows == 0:
        raise DataError("tracks table: holds no rows")

    rows = np.arange(1, table.num_rows + 1)

    def column(key: str, integer: bool = False) -> np.ndarray:
        return numeric_column(Path("tracks table"), table, key, rows, integer=integer)[0]

    return make_tracks_table(
        source="tracks table",
        recording="table",
        vehicle_id=column("vehicle_id", integer=True).astype(np.int64),
        frame=column("frame", integer=True).astype(np.int64),
        hz=hz,
        x=column("x"),
        y=column("y"),
        row_numbers=rows,
    )


def read_tracks_file_recording(
    path: str | Path, hz: float, units: str, name: str | None
) -> pa.Table:
    """The tracks (``TRACKS_SCHEMA``) of recording ``name`` of a tracks file (the only one
    when None), read as ``prepare --source tracks`` reads it."""
    recordings = read_source("tracks", path, hz=hz, units=units)
    names = [r.name for r in recordings]
    if name is None and len(recordings) > 1:
        raise DataError(f"{path}: holds recordings {names}; pass recording= to choose one")
    if name is not None and name not in names:
        raise DataError(f"{path}: no recording {name!r}; it holds {names}")
    return recordings[names.index(name) if name else 0].tracks


def histories_at(
    table: pa.Table, t0: int | None, history: int, step: int, where: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The vehicles of ``table`` present at frame ``t0`` (default: the last frame), ordered
    by id, with their positions at frames ``t0 - k * step`` for k < ``history``: points
    (V, history, 2) [m], the current one last, mask (V, history), ids (V,) and t0."""
    frame = table["frame"].to_numpy()
    vid = table["vehicle_id"].to_numpy()
    t0 = int(frame.max()) if t0 is None else int(t0)
    present = np.unique(vid[frame == t0])
    if not len(present):
        raise DataError(
            f"{where}: no vehicle at frame t0 = {t0} (frames {frame.min()} to {frame.max()})"
        )
    back = t0 - frame
    keep = (back >= 0) & (back < history * step) & (back % step == 0) & np.isin(vid, present)
    v_idx = np.searchsorted(present, vid[keep])
    h_idx = history - 1 - back[keep] // step
    points = np.zeros((len(present), history, 2))
    mask = np.zeros((len(present), history), dtype=bool)
    points[v_idx, h_idx, 0] = table["x"].to_numpy()[keep]
    points[v_idx, h_idx, 1] = table["y"].to_numpy()[keep]
    mask[v_idx, h_idx] = True
    return points, mask, present.astype(np.int64), t0
