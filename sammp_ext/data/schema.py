"""The canonical raw tracks table that every source adapter produces.

One row is one vehicle at one frame of one recording. Units are metres and seconds;
source adapters convert feet to metres, and nothing downstream converts again.

Columns (``TRACKS_SCHEMA``):

============== ========= ==========================================================
column         type      meaning
============== ========= ==========================================================
recording      string    recording name, unique within a dataset (e.g. ``us101-0750``)
vehicle_id     int64     vehicle id, unique within its recording
frame          int64     frame number at the recording's rate ``hz``
t              float64   time [s] = frame / hz
x              float64   lateral position [m] (NGSIM Local_X; world x for SUMO)
y              float64   longitudinal position [m] (NGSIM Local_Y; world y for SUMO)
lane_id        int32     lane id, nullable (NGSIM: 1 = leftmost; SUMO: 1 = leftmost)
length         float32   vehicle length [m], NaN when unknown
width          float32   vehicle width [m], NaN when unknown
heading        float32   heading (yaw) [rad], counter-clockwise from +x, NaN when unknown
vehicle_class  string    ``car``, ``truck``, ``motorcycle`` or ``unknown``
============== ========= ==========================================================
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import cast

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from lanes import Centerline
from sammp_ext.errors import DataError

FEET_TO_METRES = 0.3048

TRACKS_SCHEMA = pa.schema(
    [
        pa.field("recording", pa.string(), nullable=False),
        pa.field("vehicle_id", pa.int64(), nullable=False),
        pa.field("frame", pa.int64(), nullable=False),
        pa.field("t", pa.float64(), nullable=False),
        pa.field("x", pa.float64(), nullable=False),
        pa.field("y", pa.float64(), nullable=False),
        pa.field("lane_id", pa.int32(), nullable=True),
        pa.field("length", pa.float32(), nullable=False),
        pa.field("width", pa.float32(), nullable=False),
        pa.field("heading", pa.float32(), nullable=False),
        pa.field("vehicle_class", pa.string(), nullable=False),
    ]
)

VEHICLE_CLASSES = ("car", "truck", "motorcycle", "unknown")
SPLITS = ("train", "val", "test")  # the scene splits: train, validation, test
MAX_COORDINATE_M = 4e7  # the Earth's circumference: any georeferenced frame fits in it


@dataclass(frozen=True)
class Recording:
    """One continuous recording of one road: its tracks and, when known, its lanes.

    ``tracks`` follows ``TRACKS_SCHEMA`` and holds this recording's rows only, sorted by
    (vehicle_id, frame). ``centerlines`` are in the same frame as the tracks (metres).
    ``reference_line``, when given, defines "along the road": the scene protocol measures
    longitudinal distances as arc length on it; without one, along the road is ``y``
    (true for NGSIM, whose local frame is aligned with the road).
    ``sources`` are the files the recording was read from (for the cache manifest).
    ``file_split``, when the source assigns whole files to splits (INTERACTION's official
    validation files), is this recording's split (one of ``SPLITS``), which
    ``scenes.split = "files"`` uses instead of the split by vehicle id.
    """

    name: str
    hz: float
    tracks: pa.Table
    centerlines: tuple[Centerline, ...] = ()
    reference_line: Centerline | None = None
    sources: tuple[Path, ...] = field(default=())
    file_split: str | None = None

    def __post_init__(self) -> None:
        if self.hz <= 0:
            raise DataError(f"recording {self.name!r}: frame rate must be > 0 Hz, got {self.hz}")
        if self.file_split is not None and self.file_split not in SPLITS:
            raise DataError(
                f"recording {self.name!r}: file_split {self.file_split!r}, expected one of "
                f"{', '.join(SPLITS)}"
            )
        if not self.tracks.schema.equals(TRACKS_SCHEMA):
            raise DataError(
                f"recording {self.name!r}: tracks table does not follow TRACKS_SCHEMA; "
                f"got {self.tracks.schema}"
            )

    @property
    def num_rows(self) -> int:
        return cast(int, self.tracks.num_rows)


def make_tracks_table(
    *,
    source: str | Path,
    recording: str | Sequence[str] | np.ndarray,
    vehicle_id: np.ndarray,
    frame: np.ndarray,
    hz: float,
    x: np.ndarray,
    y: np.ndarray,
    lane_id: np.ndarray | None = None,
    length: np.ndarray | None = None,
    width: np.ndarray | None = None,
    heading: np.ndarray | None = None,
    vehicle_class: np.ndarray | Sequence[str] | None = None,
    row_numbers: np.ndarray | None = None,
    row_word: str = "row",
) -> pa.Table:
    """Build a canonical, validated, sorted tracks table from column arrays (metres).

    Validation, each failure a ``DataError`` naming ``source`` and the row:
    non-finite positions, a negative vehicle id (the train / val / test split is by id,
    from 0 up), and two rows for the same (recording, vehicle, frame) with different values.
    Exact duplicate rows are dropped. Unsorted rows are sorted by
    (recording, vehicle_id, frame). ``row_numbers`` are the rows' numbers in the
    source file (1-based, for messages); by default their positions; ``row_word`` how a
    message names one (``row``, or ``line`` where the numbers are a text file's lines).
    ``lane_id`` may be a masked array or contain negative values for "unknown".
    ``length``, ``width`` and ``heading`` (radians, counter-clockwise from +x) default to
    NaN: unknown.
    """
    n = len(vehicle_id)
    if row_numbers is None:
        row_numbers = np.arange(1, n + 1)
    if isinstance(recording, str):
        rec = pa.repeat(pa.scalar(recording, pa.string()), n)
    else:
        rec = pa.array(np.asarray(recording, dtype=object), pa.string())
    vehicle_id = np.asarray(vehicle_id, dtype=np.int64)
    frame = np.asarray(frame, dtype=np.int64)
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if (vehicle_id < 0).any():
        i = int(np.flatnonzero(vehicle_id < 0)[0])
        raise DataError(
            f"{source}: {row_word} {int(row_numbers[i])}: column 'vehicle_id' is "
            f"{int(vehicle_id[i])}, "
            "expected an id >= 0 (the splits are by id)"
        )
    for name, col in (("x", x), ("y", y)):
        bad = ~(np.abs(col) <= MAX_COORDINATE_M)  # NaN fails too
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise DataError(
                f"{source}: {row_word} {int(row_numbers[i])}: column {name!r} is "
                f"{float(col[i])!r} m, "
                f"expected a finite coordinate within +-{MAX_COORDINATE_M:g} m (the size of "
                "the Earth; in other units than the reader's?)"
            )
    if lane_id is None:
        lanes_arr = pa.nulls(n, pa.int32())
    else:
        lane_np = np.ma.asarray(lane_id)
        mask = np.ma.getmaskarray(lane_np) | (np.ma.filled(lane_np, -1) < 0)
        lanes_arr = pa.array(np.ma.filled(lane_np, 0).astype(np.int32), pa.int32(), mask=mask)
    nan = np.full(n, np.nan, dtype=np.float32)
    length_arr = nan if length is None else np.asarray(length, dtype=np.float32)
    width_arr = nan if width is None else np.asarray(width, dtype=np.float32)
    heading_arr = nan if heading is None else np.asarray(heading, dtype=np.float32)
    if vehicle_class is None:
        cls = pa.repeat(pa.scalar("unknown", pa.string()), n)
    else:
        cls = pa.array(np.asarray(vehicle_class, dtype=object), pa.string())
    t = frame / float(hz)
    table = pa.Table.from_arrays(
        [rec, vehicle_id, frame, t, x, y, lanes_arr, length_arr, width_arr, heading_arr, cls],
        schema=TRACKS_SCHEMA,
    )
    return _sorted_unique(table, source, np.asarray(row_numbers), row_word)


def _sorted_unique(
    table: pa.Table, source: str | Path, row_numbers: np.ndarray, row_word: str
) -> pa.Table:
    """Sort by (recording, vehicle, frame); drop exact duplicates, refuse conflicting ones."""
    if table.num_rows < 2:
        return table
    encoded = pc.dictionary_encode(table["recording"]).combine_chunks()
    # Codes ranked by name, so that recordings sort by name, not by first appearance.
    names = encoded.dictionary.to_numpy(zero_copy_only=False)
    rank = np.empty(len(names), dtype=np.int64)
    rank[np.argsort(names)] = np.arange(len(names))
    rec = rank[encoded.indices.to_numpy()]
    vid = table["vehicle_id"].to_numpy()
    frm = table["frame"].to_numpy()
    d_rec, d_vid, d_frm = np.diff(rec), np.diff(vid), np.diff(frm)
    in_order = (d_rec > 0) | ((d_rec == 0) & ((d_vid > 0) | ((d_vid == 0) & (d_frm >= 0))))
    # Raw files are usually in order already; the sort and its take would cost most of the time.
    if not in_order.all():
        order = np.lexsort((frm, vid, rec))
        table = table.take(order)
        row_numbers = row_numbers[order]
        rec, vid, frm = rec[order], vid[order], frm[order]
    same = (rec[1:] == rec[:-1]) & (vid[1:] == vid[:-1]) & (frm[1:] == frm[:-1])
    if not same.any():
        return table
    dup = np.flatnonzero(same) + 1
    values = ("x", "y", "lane_id", "length", "width", "heading", "vehicle_class")
    for name in values:
        column = pc.fill_null(table[name], -1) if name == "lane_id" else table[name]
        col = column.to_numpy(zero_copy_only=False)
        a, b = col[dup], col[dup - 1]
        if col.dtype.kind == "f":
            differs = ~((a == b) | (np.isnan(a) & np.isnan(b)))
        else:
            differs = a != b
        if np.any(differs):
            k = int(np.flatnonzero(differs)[0])
            i, j = dup[k] - 1, dup[k]
            raise DataError(
                f"{source}: {row_word}s {int(row_numbers[i])} and {int(row_numbers[j])} are both "
                f"vehicle {int(vid[j])} at frame {int(frm[j])} but differ in {name!r} "
                f"({_plain(col[i])!r} vs {_plain(col[j])!r}); expected one row per (vehicle, frame)"
            )
    keep = np.ones(table.num_rows, dtype=bool)
    keep[dup] = False
    return table.filter(pa.array(keep))


def _plain(value: object) -> object:
    """A numpy scalar as the Python value it holds, for readable messages."""
    return value.item() if isinstance(value, np.generic) else value
