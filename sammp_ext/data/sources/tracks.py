"""A generic tracks file: any tracker's output as CSV (with a header) or parquet.

Columns: ``frame``, ``vehicle_id``, ``x``, ``y`` (required), ``recording``, ``lane_id``,
``length``, ``width``, ``vehicle_class`` (optional); any other column is an error, so a typo
is not silently ignored. ``units`` ('m' or 'ft') applies to x, y, length and width; ``hz`` is
the frame rate. One recording per distinct ``recording`` value (default: the file stem).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path
from typing import cast

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from sammp_ext.data.schema import FEET_TO_METRES, VEHICLE_CLASSES, Recording
from sammp_ext.data.sources._parse import (
    ROWS,
    Numbering,
    csv_header,
    numeric_column,
    read_csv_columns,
    tracks_table,
)
from sammp_ext.errors import DataError

REQUIRED = ("frame", "vehicle_id", "x", "y")
OPTIONAL = ("recording", "lane_id", "length", "width", "vehicle_class")
UNITS = {"m": 1.0, "ft": FEET_TO_METRES}
_STRINGS = frozenset({"recording", "vehicle_class"})
_EXPECTED = "a tracks file with columns frame, vehicle_id, x, y"


def read_tracks_file(
    path: str | Path, *, hz: float = 10.0, units: str = "m", progress: bool = True
) -> Iterator[Recording]:
    """The recordings of a ``.csv`` or ``.parquet`` tracks file, one at a time, in order of
    their names.

    ``hz``, ``units`` and the path are checked at the call; the file is read (in one go: it
    is one table) when the first recording is asked for. Messages name a row of a CSV file
    by its line (the header is line 1), a row of a parquet file by its number. ``progress``
    is accepted for a uniform reader signature; one file is read in one call, with nothing
    to show.
    """
    path = Path(path)
    if units not in UNITS:
        raise DataError(f"{path}: units {units!r}, expected one of {sorted(UNITS)}")
    if not (isinstance(hz, int | float) and math.isfinite(hz) and hz > 0):
        raise DataError(f"{path}: hz {hz!r}, expected a frame rate > 0")
    if path.is_dir():
        raise DataError(f"{path}: is a folder; expected one file: {_EXPECTED}")
    if not path.is_file():
        raise DataError(f"{path}: no such file; expected {_EXPECTED}")
    return _recordings(path, float(hz), UNITS[units])


def _recordings(path: Path, hz: float, scale: float) -> Iterator[Recording]:
    yield from _split(_tracks(path, hz, scale), hz, path)


def _tracks(path: Path, hz: float, scale: float) -> pa.Table:
    """The file's canonical tracks table (``make_tracks_table``: sorted and checked)."""
    table, numbering = _read(path)
    if table.num_rows == 0:
        raise DataError(f"{path}: the file holds no rows; expected {_EXPECTED}")
    rows = np.arange(1, table.num_rows + 1)

    def number(name: str, **kw: bool) -> tuple[np.ndarray, np.ndarray]:
        return numeric_column(path, table, name, rows, numbering=numbering, **kw)

    names = table.column_names
    lane = None
    if "lane_id" in names:
        values, nulls = number("lane_id", integer=True, nullable=True)
        lane = np.ma.masked_array(np.where(nulls, -1, values).astype(np.int64), mask=nulls)
    sizes = {}
    for name in ("length", "width"):
        if name in names:
            sizes[name] = number(name, nullable=True)[0]  # an empty cell is NaN: unknown
    tracks = tracks_table(
        numbering,
        rows,
        source=path,
        recording=_strings(path, table, "recording", rows, numbering, default=path.stem),
        vehicle_id=number("vehicle_id", integer=True)[0].astype(np.int64),
        frame=number("frame", integer=True)[0].astype(np.int64),
        hz=hz,
        x=number("x")[0] * scale,
        y=number("y")[0] * scale,
        lane_id=lane,
        length=sizes["length"] * scale if "length" in sizes else None,
        width=sizes["width"] * scale if "width" in sizes else None,
        vehicle_class=_classes(path, table, rows, numbering),
    )
    return tracks


def _read(path: Path) -> tuple[pa.Table, Numbering]:
    """The file's table and how messages name its rows (lines of a CSV file, parquet rows)."""
    suffix = path.suffix.lower()
    if suffix == ".csv":
        header = csv_header(path, expected=_EXPECTED)
        _check_columns(path, header)
        types = {n: pa.string() if n in _STRINGS else pa.float64() for n in header}
        return read_csv_columns(path, types, expected=_EXPECTED)
    if suffix in (".parquet", ".pq"):
        try:
            table = pq.read_table(path)
        except (pa.ArrowException, OSError) as error:
            raise DataError(f"{path}: not a readable parquet file ({error})") from None
        _check_columns(path, table.column_names)
        return table, ROWS
    raise DataError(f"{path}: unknown file type {suffix!r}; expected a .csv or .parquet file")


def _check_columns(path: Path, header: list[str]) -> None:
    unexpected = [n for n in header if n not in REQUIRED + OPTIONAL]
    if unexpected:
        raise DataError(
            f"{path}: unexpected column {unexpected[0]!r}; expected columns "
            f"{', '.join(REQUIRED)} and optionally {', '.join(OPTIONAL)}"
        )
    missing = [n for n in REQUIRED if n not in header]
    if missing:
        raise DataError(
            f"{path}: missing column(s) {', '.join(map(repr, missing))}; the header has "
            f"{', '.join(map(repr, header))}"
        )
    duplicated = sorted({n for n in header if header.count(n) > 1})
    if duplicated:
        raise DataError(f"{path}: column {duplicated[0]!r} appears twice; expected it once")


def _strings(
    path: Path,
    table: pa.Table,
    name: str,
    rows: np.ndarray,
    numbering: Numbering,
    *,
    default: str,
) -> np.ndarray | str:
    """Column ``name`` as an object array of str (N,), or ``default`` when absent."""
    if name not in table.column_names:
        return default
    try:
        column = pc.cast(table[name], pa.string())
    except pa.ArrowException:
        raise DataError(
            f"{path}: column {name!r} holds {table[name].type} values, expected text"
        ) from None
    values = column.to_numpy(zero_copy_only=False)
    empty = np.flatnonzero(pc.fill_null(pc.equal(column, ""), True).to_numpy())
    if len(empty):
        raise DataError(
            f"{path}: {numbering.name(int(rows[empty[0]]))}, column {name!r}: empty, expected text"
        )
    return cast(np.ndarray, values)


def _classes(
    path: Path, table: pa.Table, rows: np.ndarray, numbering: Numbering
) -> np.ndarray | None:
    if "vehicle_class" not in table.column_names:
        return None
    column = pc.fill_null(pc.cast(table["vehicle_class"], pa.string()), "")
    values = column.to_numpy(zero_copy_only=False)
    values[values == ""] = "unknown"
    bad = np.flatnonzero(~np.isin(values, VEHICLE_CLASSES))
    if len(bad):
        raise DataError(
            f"{path}: {numbering.name(int(rows[bad[0]]))}, column 'vehicle_class': "
            f"{values[bad[0]]!r}, "
            f"expected one of {', '.join(VEHICLE_CLASSES)}"
        )
    return cast(np.ndarray, values)


def _split(tracks: pa.Table, hz: float, path: Path) -> Iterator[Recording]:
    """One Recording per recording name; the table is sorted by name, so each is a slice."""
    names = tracks["recording"].to_numpy(zero_copy_only=False)
    starts = np.flatnonzero(np.r_[True, names[1:] != names[:-1]])
    stops = np.r_[starts[1:], len(names)]
    for a, b in zip(starts, stops, strict=True):
        yield Recording(str(names[a]), hz, tracks.slice(a, b - a), sources=(path,))


READER = read_tracks_file  # the reader of this source kind (sammp_ext.data.sources.SOURCES)
