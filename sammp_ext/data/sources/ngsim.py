"""NGSIM US-101 and I-80 "vehicle trajectory data": the raw text files and the CSV export.

Raw files: whitespace separated, no header, 18 columns (``RAW_COLUMNS``), feet, 10 Hz, one
15-minute recording per file. The CSV export: the same columns under a header (any
capitalisation), extra columns (``O_Zone`` ... ``Location``), all sites and periods in one
file; rows of ``us-101`` and ``i-80`` are kept and split into recordings by period.
Recordings are named and ordered as Deo & Trivedi's dataset ids 1-6 (``DEO_NAMES``).
Feet become metres here (``FEET_TO_METRES``). See docs/data_sources.md.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone, tzinfo
from pathlib import Path
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from lanes import Centerline
from lanes.errors import LaneFileError
from lanes.ngsim_cad import read_centerlines
from lanes.transform import RigidTransform, fit_rigid_transform
from sammp_ext.data.schema import FEET_TO_METRES, Recording
from sammp_ext.data.sources._parse import (
    LINES,
    Numbering,
    check_numbers,
    csv_header,
    match_columns,
    numeric_column,
    read_csv_columns,
    read_whitespace_rows,
    sniff,
    tracks_table,
)
from sammp_ext.data.sources.ngsim_write import NGSIM_HZ, write_ngsim_raw
from sammp_ext.errors import DataError

__all__ = ["DEO_NAMES", "NGSIM_HZ", "RAW_COLUMNS", "read_ngsim", "write_ngsim_raw"]

RAW_COLUMNS = (
    "Vehicle_ID",
    "Frame_ID",
    "Total_Frames",
    "Global_Time",
    "Local_X",
    "Local_Y",
    "Global_X",
    "Global_Y",
    "v_Length",
    "v_Width",
    "v_Class",
    "v_Vel",
    "v_Acc",
    "Lane_ID",
    "Preceding",
    "Following",
    "Space_Headway",
    "Time_Headway",
)
# the columns the readers use, in the order of ``_Rows``' value columns
_USED = (
    "Vehicle_ID",
    "Frame_ID",
    "Local_X",
    "Local_Y",
    "Global_X",
    "Global_Y",
    "v_Length",
    "v_Width",
    "v_Class",
    "Lane_ID",
)
# a header line: comma-separated names (an unnamed index column first, as pandas writes it)
_CSV_HEADER = re.compile(rb'\s*(,\s*)?"?[A-Za-z_][^\n,]*,')
_INTEGER = frozenset({"Vehicle_ID", "Frame_ID", "v_Class", "Lane_ID"})
_RAW_HINT = "NGSIM raw trajectory data: 18 whitespace-separated numbers per line"
_CSV_HINT = "the NGSIM trajectory CSV export with a header line"


@dataclass(frozen=True)
class _Period:
    """One of the six highway recordings; ``start`` is its local clock time [min after 0:00]."""

    name: str
    road: str
    start: int
    times: tuple[tuple[str, str], ...]  # HHMM-HHMM ranges naming it: NGSIM's, 24-hour ones


_PERIODS = (
    _Period("us101-0750", "us-101", 7 * 60 + 50, (("0750", "0805"),)),
    _Period("us101-0805", "us-101", 8 * 60 + 5, (("0805", "0820"),)),
    _Period("us101-0820", "us-101", 8 * 60 + 20, (("0820", "0835"),)),
    _Period("i80-0400", "i-80", 16 * 60, (("0400", "0415"), ("1600", "1615"))),
    _Period("i80-0500", "i-80", 17 * 60, (("0500", "0515"), ("1700", "1715"))),
    _Period("i80-0515", "i-80", 17 * 60 + 15, (("0515", "0530"), ("1715", "1730"))),
)
DEO_NAMES = tuple(p.name for p in _PERIODS)  # Deo & Trivedi's dataset ids 1-6, in order
ROADS = ("us-101", "i-80")
_ROAD_PREFIX = {"us-101": "us101", "i-80": "i80"}
_CAD_FILES = {"us-101": "centerlines101.txt", "i-80": "centerlines80.txt"}
# CAD lanes not named centerline<k>: the lane ids NGSIM's trajectories use for them
_CAD_LANE_IDS = {"auxilliary": 6, "auxiliary": 6, "onramp": 7, "offramp": 8}
_US101_LAST_LANE = 6  # Deo's protocol: US-101 auxiliary lane and ramps (6, 7, 8) become 6
_TIME_RANGE = re.compile(r"(\d{4})(?:am|pm)?-(\d{4})(?:am|pm)?")
_SNAP_MIN = 7.5  # a period starting this close to a known start [min] is that recording
_PERIOD_GAP_MS = 60_000  # frame-0 clock times further apart belong to different periods
_FIT_ROWS = 50_000  # rows used to fit the global -> local transform
_FIT_INLIER_M = 0.5  # rows further than this and 5 median residuals from the fit are dropped
_FIT_MAX_RMS_M = 1.0  # a worse refit means the two frames are not rigidly related


@dataclass
class _Rows:
    """Parsed rows of one recording: ``values`` (N, len(_USED)) in file units, ``rows`` (N,)
    their numbers (a raw file's lines, a CSV export's data rows), named as ``numbering``
    names them (the lines of the file)."""

    name: str
    road: str | None
    path: Path
    values: np.ndarray
    rows: np.ndarray
    numbering: Numbering

    def column(self, name: str) -> np.ndarray:
        return self.values[:, _USED.index(name)]


def read_ngsim(
    path: str | Path,
    *,
    lanes_dir: str | Path | None = None,
    merge_us101_aux_lanes: bool = True,
    road: str | None = None,
    progress: bool = True,
) -> Iterator[Recording]:
    """NGSIM highway trajectories, one recording at a time: a raw text file, a CSV export, or
    a folder of them.

    A folder: every ``.txt`` and ``.csv`` file directly in it. Recordings come in Deo &
    Trivedi's order (``DEO_NAMES``), then others by name. A raw file is named from its file
    name (``trajectories-0750am-0805am.txt`` -> ``us101-0750``); an unknown name gives a
    recording named by the file stem, on the road ``road`` (``us-101``, ``i-80`` or None).
    ``merge_us101_aux_lanes``: US-101 lane ids >= 6 become 6, as in Deo's protocol.
    ``lanes_dir``: a folder with NGSIM's CAD ``centerlines101.txt`` / ``centerlines80.txt``;
    each recording then carries its road's centerlines in its local frame (metres).

    ``road`` and the path are checked at the call. The files are read as the recordings are
    asked for: a raw file when its turn comes, so that memory holds one raw file's rows, not
    the dataset's; the CSV exports (whose rows name their recordings) before the first.
    """
    path = Path(path)
    if road is not None and road not in ROADS:
        raise DataError(f"read_ngsim: road {road!r}, expected one of {ROADS} or None")
    files = _files(path)
    return _recordings(
        files, road, Path(lanes_dir) if lanes_dir else None, merge_us101_aux_lanes, progress
    )


def _recordings(
    files: list[Path], road: str | None, lanes: Path | None, merge_us101: bool, progress: bool
) -> Iterator[Recording]:
    entries = sorted(_entries(files), key=lambda e: _deo_order(e[0]), reverse=True)
    while entries:  # hand over each entry's rows and drop them, to bound memory
        yield _entry_recording(entries.pop(), road, lanes, merge_us101, progress)


def _entries(files: list[Path]) -> list[tuple[str, Path | _Rows]]:
    """Each recording's name and where its rows are, before any raw file is parsed: a raw
    file is named by its file name (and read when its turn comes), a CSV export's recordings
    by their rows (so it is read now). A name twice is an error."""
    entries: list[tuple[str, Path | _Rows]] = []
    seen: dict[str, Path] = {}
    for file in sorted(files, key=lambda f: _deo_order(_raw_name(f))):
        if _is_csv_export(file):
            parts = sorted(_read_csv_export(file), key=lambda p: _deo_order(p.name))
            held: list[tuple[str, Path | _Rows]] = [(p.name, p) for p in parts]
        else:
            held = [(_raw_name(file), file)]
        for name, _ in held:
            if name in seen:
                raise DataError(
                    f"{file}: recording {name!r} is also in {seen[name]}; "
                    "expected each recording once"
                )
            seen[name] = file
        entries += held
    return entries


def _entry_recording(
    entry: tuple[str, Path | _Rows],
    road: str | None,
    lanes: Path | None,
    merge_us101: bool,
    progress: bool,
) -> Recording:
    name, item = entry
    part = _read_raw(item, name, road, progress) if isinstance(item, Path) else item
    return _recording(part, lanes, merge_us101)


def _deo_order(name: str) -> tuple[int, str]:
    return (DEO_NAMES.index(name) if name in DEO_NAMES else len(DEO_NAMES), name)


def _files(path: Path) -> list[Path]:
    if path.is_dir():
        files = sorted(
            p for p in path.iterdir() if p.is_file() and p.suffix.lower() in (".txt", ".csv")
        )
        if not files:
            raise DataError(f"{path}: the folder holds no .txt or .csv file; expected NGSIM data")
        return files
    if not path.is_file():
        raise DataError(f"{path}: no such file or folder; expected NGSIM trajectory data")
    return [path]


def _raw_name(path: Path) -> str:
    """The recording a raw file holds: the highway recording its name denotes, else its stem."""
    known = _known_period(path)
    return known.name if known is not None else path.stem


def _is_csv_export(path: Path) -> bool:
    head = sniff(path, expected=f"{_RAW_HINT}, or {_CSV_HINT}")
    return _CSV_HEADER.match(head) is not None


def _read_raw(path: Path, name: str, road: str | None, progress: bool) -> _Rows:
    values, rows = read_whitespace_rows(
        path, RAW_COLUMNS, [RAW_COLUMNS.index(c) for c in _USED], hint=_RAW_HINT, progress=progress
    )
    for i, column in enumerate(_USED):
        # Global_X/Y are checked only where used (to place lanes)
        if not column.startswith("Global_"):
            check_numbers(
                path, column, values[:, i], rows, integer=column in _INTEGER, numbering=LINES
            )
    known = _known_period(path)
    return _Rows(name, known.road if known is not None else road, path, values, rows, LINES)


def _known_period(path: Path) -> _Period | None:
    """The highway recording a file name denotes, if any (case-insensitive)."""
    stem = path.stem.lower()
    for period in _PERIODS:
        if stem.startswith(period.name):
            return period
    match = _TIME_RANGE.search(stem)
    if match is not None:
        for period in _PERIODS:
            if match.groups() in period.times:
                return period
    return None


def _read_csv_export(path: Path) -> list[_Rows]:
    header = csv_header(path, expected=_CSV_HINT)
    wanted = (*_USED, "Global_Time", "Location")
    names = match_columns(path, header, wanted, fold=str.lower)
    types = {names[c]: pa.float64() for c in wanted if c != "Location"}
    types[names["Location"]] = pa.string()
    table, lines = read_csv_columns(path, types, expected=_CSV_HINT)
    location = pc.utf8_lower(pc.utf8_trim_whitespace(table[names["Location"]]))
    rows = np.arange(1, table.num_rows + 1)
    found = sorted(str(v) for v in pc.unique(location).to_pylist() if v is not None)
    parts = []
    for road in ROADS:
        keep = pc.fill_null(pc.equal(location, road), False).to_numpy()
        if not keep.any():
            continue
        sub = table.filter(pa.array(keep))
        sub_rows = rows[keep]
        cols = [
            numeric_column(path, sub, names[c], sub_rows, integer=c in _INTEGER, numbering=lines)[0]
            for c in _USED
        ]
        gtime = numeric_column(
            path, sub, names["Global_Time"], sub_rows, integer=True, numbering=lines
        )[0]
        values = np.column_stack(cols)
        for name, idx in _split_periods(road, gtime, values[:, _USED.index("Frame_ID")]):
            parts.append(_Rows(name, road, path, values[idx], sub_rows[idx], lines))
    if not parts:
        raise DataError(
            f"{path}: no rows with Location 'us-101' or 'i-80' (found {found}); "
            "expected NGSIM highway data"
        )
    return parts


def _split_periods(
    road: str, global_time_ms: np.ndarray, frame: np.ndarray
) -> list[tuple[str, np.ndarray]]:
    """Group a road's rows by recording: (name, row indices) per period.

    Frame ids restart in every recording while Global_Time runs on (epoch ms), so
    Global_Time - frame * 100 ms, the clock time of frame 0, is constant within one
    recording and differs between recordings, even between back-to-back ones.
    """
    origin = global_time_ms - frame * (1000.0 / NGSIM_HZ)
    order = np.argsort(origin, kind="stable")
    breaks = np.flatnonzero(np.diff(origin[order]) > _PERIOD_GAP_MS) + 1
    groups = []
    for idx in np.split(order, breaks):
        idx = np.sort(idx)
        groups.append((_period_name(road, float(np.median(origin[idx]))), idx))
    return groups


def _pacific() -> tzinfo:
    try:
        return ZoneInfo("America/Los_Angeles")
    except ZoneInfoNotFoundError:
        # no tz database (some Windows installs): every NGSIM highway recording was made
        # under Pacific daylight time
        return timezone(timedelta(hours=-7), "PDT")


def _period_name(road: str, origin_ms: float) -> str:
    """The recording's name from the local clock time of its frame 0."""
    local = datetime.fromtimestamp(origin_ms / 1000.0, _pacific())
    minutes = local.hour * 60 + local.minute + local.second / 60.0
    candidates = [p for p in _PERIODS if p.road == road]
    nearest = min(candidates, key=lambda p: abs(p.start - minutes))
    if abs(nearest.start - minutes) <= _SNAP_MIN:
        return nearest.name
    return f"{_ROAD_PREFIX[road]}-{local:%I%M}"


def _recording(part: _Rows, lanes_dir: Path | None, merge_us101: bool) -> Recording:
    col = part.column
    lane = col("Lane_ID").astype(np.int64)
    lane[lane <= 0] = -1
    merge = merge_us101 and part.road == "us-101"
    if merge:
        lane = np.minimum(lane, _US101_LAST_LANE)
    # a size <= 0 is no size: unknown (write_ngsim_raw writes unknown sizes as 0)
    length = np.where(col("v_Length") > 0, col("v_Length") * FEET_TO_METRES, np.nan)
    width = np.where(col("v_Width") > 0, col("v_Width") * FEET_TO_METRES, np.nan)
    classes = np.array(["unknown", "motorcycle", "car", "truck"], dtype=object)
    code = col("v_Class").astype(np.int64)
    vehicle_class = classes[np.where((code >= 1) & (code <= 3), code, 0)]
    tracks = tracks_table(
        part.numbering,
        part.rows,
        source=part.path,
        recording=part.name,
        vehicle_id=col("Vehicle_ID").astype(np.int64),
        frame=col("Frame_ID").astype(np.int64),
        hz=NGSIM_HZ,
        x=col("Local_X") * FEET_TO_METRES,
        y=col("Local_Y") * FEET_TO_METRES,
        lane_id=lane,
        length=length,
        width=width,
        vehicle_class=vehicle_class,
    )
    if lanes_dir is None:
        return Recording(part.name, NGSIM_HZ, tracks, sources=(part.path,))
    cad = _cad_file(part, lanes_dir)
    centerlines = _local_centerlines(part, cad, merge)
    return Recording(part.name, NGSIM_HZ, tracks, centerlines=centerlines, sources=(part.path, cad))


def _cad_file(part: _Rows, lanes_dir: Path) -> Path:
    if part.road is None:
        raise DataError(
            f"{part.path}: cannot tell which road recording {part.name!r} is on, so not which "
            f"CAD file of {lanes_dir} applies; pass road='us-101' or road='i-80'"
        )
    cad = lanes_dir / _CAD_FILES[part.road]
    if not cad.is_file():
        found = "is a folder" if cad.is_dir() else "no such file"
        raise DataError(f"{cad}: {found}; expected NGSIM's CAD centerlines of {part.road}")
    return cad


def _local_centerlines(part: _Rows, cad: Path, merge_us101: bool) -> tuple[Centerline, ...]:
    """The road's CAD centerlines in the recording's local frame, lane ids from their names."""
    try:
        lines = read_centerlines(cad)
    except LaneFileError as error:
        raise DataError(str(error)) from None
    transform = _global_to_local(part)
    out = []
    for line in lines:
        lane = line.lane_id if line.lane_id is not None else _CAD_LANE_IDS.get(line.name.lower())
        if merge_us101 and lane is not None:
            lane = min(lane, _US101_LAST_LANE)
        moved = transform.apply_centerline(line)
        out.append(Centerline(moved.name, moved.line, lane))
    return tuple(out)


def _global_to_local(part: _Rows) -> RigidTransform:
    """Least-squares rigid map Global_X/Y -> Local_X/Y [m], refitted without outlier rows."""
    for name in ("Global_X", "Global_Y"):
        check_numbers(part.path, name, part.column(name), part.rows, numbering=part.numbering)
    pick = np.unique(np.linspace(0, len(part.rows) - 1, min(_FIT_ROWS, len(part.rows))).astype(int))
    src = part.values[pick][:, [_USED.index("Global_X"), _USED.index("Global_Y")]]
    dst = part.values[pick][:, [_USED.index("Local_X"), _USED.index("Local_Y")]]
    src, dst = src * FEET_TO_METRES, dst * FEET_TO_METRES
    try:
        transform = fit_rigid_transform(src, dst)
        error = np.linalg.norm(transform.apply(src) - dst, axis=1)
        inliers = error <= max(_FIT_INLIER_M, 5.0 * float(np.median(error)))
        transform = fit_rigid_transform(src[inliers], dst[inliers])
    except ValueError as error:
        raise DataError(
            f"{part.path}: cannot fit Global_X/Y -> Local_X/Y for {part.name!r}: {error}"
        ) from None
    rms = transform.residual_rms(src[inliers], dst[inliers])
    if rms > _FIT_MAX_RMS_M:
        raise DataError(
            f"{part.path}: Global_X/Y and Local_X/Y of {part.name!r} are not related by a rigid "
            f"transform (RMS residual {rms:.2f} m, expected < {_FIT_MAX_RMS_M} m), so its CAD "
            "centerlines cannot be placed"
        )
    return transform


READER = read_ngsim  # the reader of this source kind (sammp_ext.data.sources.SOURCES)
