"""The INTERACTION dataset's recorded vehicle tracks (``vehicle_tracks_NNN.csv``), 10 Hz.

Layout as downloaded: ``ROOT/recorded_trackfiles/<LOCATION>/vehicle_tracks_NNN.csv`` and
``ROOT/recorded_trackfiles/validation-set-list_INTERACTION-dataset_v1.txt`` (the official
validation files). Each CSV file is one recording, named ``<LOCATION>/<file stem>``
(``DR_USA_Roundabout_FT/vehicle_tracks_000``): ``track_id`` restarts in every file.

Columns (``COLUMNS``, all required, no others): ``track_id, frame_id, timestamp_ms,
agent_type, x, y, vx, vy, psi_rad, length, width``. Positions and sizes are metres already
(the map frame); ``psi_rad`` becomes ``heading``; ``timestamp_ms`` must be
``100 * frame_id`` (10 Hz); ``vx, vy`` are not read. ``agent_type`` ``car`` (``truck``,
``motorcycle``) rows are kept as that ``vehicle_class``; ``pedestrian/bicycle`` rows are
dropped (counted); any other type is an error. A gap inside a track (a missing frame) ends
it: the rest is a new vehicle, never interpolated (counted per file, ``InteractionFile.gaps``).

The lanes come from the location's lanelet2 map, ``ROOT/maps/<LOCATION>.osm`` (or the
folder ``maps_dir``), read with ``lanes.lanelet2``: the recording's centerlines are the map's
routes (``lane_tokens = "routes"``: every path from an entry to an exit, so that a token
follows the lane through the roundabout or the intersection) or its single lanelets
(``"lanelets"``). The tracks must lie on the map: a median distance from the track points to
the nearest centerline above ``MAX_MAP_DISTANCE_M`` (a map in another projection, or another
location's) is an error naming the location and the distance. Official validation files get
``file_split = "val"``, the others ``"train"`` (``scenes.split = "files"``).

Messages name the file and the line as an editor shows it (the header is line 1).
See docs/data_sources.md.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Iterator, Mapping, Sequence, Set
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pcsv

from lanes import Centerline
from lanes.errors import LaneFileError
from lanes.lanelet2 import (
    LaneletMap,
    median_distance_to_centerlines,
    read_lanelet2,
    route_centerlines,
)
from sammp_ext.data.schema import MAX_COORDINATE_M, Recording, make_tracks_table
from sammp_ext.data.sources._parse import (
    CsvLines,
    csv_header,
    decode_text,
    first_uncastable,
    read_text,
    sniff,
    split_lines,
)
from sammp_ext.errors import DataError
from sammp_ext.progress import progress_bar

__all__ = [
    "COLUMNS",
    "INTERACTION_HZ",
    "VALIDATION_LIST",
    "InteractionFile",
    "InteractionReader",
    "find_interaction_files",
    "is_official_validation",
    "map_file",
    "official_validation_files",
    "read_interaction",
    "read_interaction_file",
    "recording_key",
]

INTERACTION_HZ = 10.0
FRAME_MS = 100  # timestamp_ms = FRAME_MS * frame_id
TRACKS_FOLDER = "recorded_trackfiles"
VALIDATION_LIST = "validation-set-list_INTERACTION-dataset_v1.txt"
FILE_PREFIX = "vehicle_tracks"  # the files a folder is searched for: vehicle_tracks*.csv
MAPS_FOLDER = "maps"  # beside recorded_trackfiles: <LOCATION>.osm
LANE_TOKENS = ("routes", "lanelets")
# Tracks lie 0.34-1.08 m from a centerline in median on every map when the projection is
# right (docs/lanes.md); a wrong projection or another location's map gives several metres.
MAX_MAP_DISTANCE_M = 3.0
MAP_CHECK_POINTS = 20_000  # track points the check measures per file
COLUMNS = (
    "track_id",
    "frame_id",
    "timestamp_ms",
    "agent_type",
    "x",
    "y",
    "vx",
    "vy",
    "psi_rad",
    "length",
    "width",
)
# the columns read, with their types; vx, vy are not read (the tracks are positions)
_TYPES: dict[str, pa.DataType] = {
    "track_id": pa.int64(),
    "frame_id": pa.int64(),
    "timestamp_ms": pa.int64(),
    "agent_type": pa.dictionary(pa.int32(), pa.string()),
    "x": pa.float64(),
    "y": pa.float64(),
    "psi_rad": pa.float64(),
    "length": pa.float64(),
    "width": pa.float64(),
}
_OPTIONAL = frozenset({"psi_rad", "length", "width"})  # an empty cell is unknown (NaN)
VEHICLE_TYPES = {"car": "car", "truck": "truck", "motorcycle": "motorcycle"}  # -> vehicle_class
DROPPED_TYPES = frozenset({"pedestrian/bicycle", "pedestrian", "bicycle"})
_EXPECTED = f"an INTERACTION tracks CSV file with the header {','.join(COLUMNS)}"
_STEM = re.compile(r"[A-Za-z_]+_\d+(\.csv)?")
_LOCATION = re.compile(r"[A-Za-z0-9_.-]+")


@dataclass(frozen=True)
class InteractionFile:
    """What the reader found in one file, for the cache manifest (``manifest_details``).

    ``rows``: rows kept; ``tracks``: track ids kept; ``vehicles``: vehicles after the gap
    splits (``tracks + gaps``); ``gaps``: splits at missing frames; ``split_ids``: the
    vehicle id of each piece after a gap -> its ``track_id``; ``duplicates``: exact
    duplicate rows dropped; ``agent_types``: rows per agent type in the file; ``dropped``:
    those of them not kept (pedestrians, bicycles); ``official_validation``: whether the
    file is on the official validation list (None: no list found beside the locations).
    """

    name: str
    location: str
    file: str
    path: Path
    rows: int
    tracks: int
    vehicles: int
    gaps: int
    duplicates: int
    agent_types: Mapping[str, int]
    dropped: Mapping[str, int]
    official_validation: bool | None
    split_ids: Mapping[int, int] = field(default_factory=dict)

    def manifest_details(self) -> dict[str, Any]:
        """JSON-ready facts for the recording's manifest entry."""
        return {
            "location": self.location,
            "file": self.file,
            "official_validation": self.official_validation,
            "tracks": self.tracks,
            "track_gaps": self.gaps,
            "duplicates_dropped": self.duplicates,
            "agent_types": dict(self.agent_types),
            "agents_dropped": dict(self.dropped),
        }


def recording_key(name: str) -> tuple[str, str]:
    """(location, file stem) of a recording name ``LOCATION/stem``."""
    location, sep, stem = name.rpartition("/")
    if not sep or not location or not stem:
        raise DataError(f"recording {name!r}: expected an INTERACTION name 'LOCATION/file stem'")
    return location, stem


def is_official_validation(name: str, validation: Set[tuple[str, str]]) -> bool:
    """Whether recording ``name`` is one of ``validation`` (``official_validation_files``)."""
    return recording_key(name) in validation


def official_validation_files(root: str | Path) -> frozenset[tuple[str, str]]:
    """(location, file stem) of every official validation file.

    ``root``: the list file itself, the ``recorded_trackfiles`` folder holding it, or the
    dataset root above that. The list: a location name on its own line, then its file
    stems (``vehicle_tracks_007``, a ``.csv`` suffix is dropped); surrounding blanks, blank
    lines, a byte-order mark and CRLF line ends are fine. Listed locations need not exist.
    """
    path = _validation_list(Path(root))
    if path is None:
        raise DataError(
            f"{root}: no {VALIDATION_LIST} here (nor in {TRACKS_FOLDER}/); expected the "
            "INTERACTION validation list, the folder holding it, or the dataset root"
        )
    return _parse_validation_list(path)


def _validation_list(root: Path) -> Path | None:
    for candidate in (root, root / VALIDATION_LIST, root / TRACKS_FOLDER / VALIDATION_LIST):
        if candidate.is_file():
            return candidate
    return None


def _parse_validation_list(path: Path) -> frozenset[tuple[str, str]]:
    hint = f"the INTERACTION validation list ({VALIDATION_LIST})"
    sniff(path, expected=hint)
    text = decode_text(path, expected=hint)
    found: set[tuple[str, str]] = set()
    location: str | None = None
    for number, raw in enumerate(split_lines(text), start=1):
        line = raw.strip()
        if not line:
            continue
        if _STEM.fullmatch(line):
            if location is None:
                raise DataError(
                    f"{path}: line {number}: file {line!r} before any location name; expected "
                    f"{hint}: a location name, then its files"
                )
            found.add((location, line.removesuffix(".csv")))
        elif _LOCATION.fullmatch(line):
            location = line
        else:
            raise DataError(
                f"{path}: line {number}: {line[:60]!r} is neither a location name nor a file "
                f"stem (like vehicle_tracks_007); expected {hint}"
            )
    if not found:
        raise DataError(f"{path}: lists no file; expected {hint}")
    return frozenset(found)


@dataclass(frozen=True)
class _Source:
    location: str
    path: Path

    @property
    def name(self) -> str:
        return f"{self.location}/{self.path.stem}"


def find_interaction_files(path: str | Path) -> list[tuple[str, str, Path]]:
    """(location, file stem, path) of every tracks file ``path`` denotes, in reading order.

    ``path``: the dataset root (holding ``recorded_trackfiles/``), the ``recorded_trackfiles``
    folder (location folders without tracks files are skipped), one location's folder, or
    one CSV file (its location: the folder it is in). In a folder, the ``vehicle_tracks*.csv``
    files are read (``pedestrian_tracks*.csv`` and other files are not), by name; hidden
    entries are skipped.
    """
    return [(s.location, s.path.stem, s.path) for s in _sources(Path(path))]


def _sources(path: Path) -> list[_Source]:
    if path.is_file():
        if path.suffix.lower() != ".csv":
            raise DataError(f"{path}: not a .csv file; expected {_EXPECTED}")
        return [_Source(path.absolute().parent.name, path)]
    if not path.is_dir():
        raise DataError(f"{path}: no such file or folder; expected INTERACTION tracks")
    if (path / TRACKS_FOLDER).is_dir():
        path = path / TRACKS_FOLDER
    own = _track_files(path)
    if own:
        return [_Source(path.absolute().name, f) for f in own]
    found = [
        _Source(folder.name, f)
        for folder in sorted(p for p in path.iterdir() if p.is_dir() and not _hidden(p))
        for f in _track_files(folder)
    ]
    if not found:
        raise DataError(
            f"{path}: no {FILE_PREFIX}*.csv file in it or in its location folders; expected "
            f"the INTERACTION dataset root, its {TRACKS_FOLDER} folder, a location folder or "
            "a tracks file"
        )
    return found


def _hidden(path: Path) -> bool:
    return path.name.startswith(".")


def _track_files(folder: Path) -> list[Path]:
    files = [
        p
        for p in folder.iterdir()
        if p.is_file()
        and not _hidden(p)
        and p.suffix.lower() == ".csv"
        and p.name.lower().startswith(FILE_PREFIX)
    ]
    return sorted(files, key=_natural)


def _natural(path: Path) -> tuple[str, int, str]:
    """Sort key: vehicle_tracks_9 before vehicle_tracks_10."""
    match = re.search(r"(\d+)$", path.stem)
    if match is None:
        return (path.stem, -1, path.name)
    return (path.stem[: match.start()], int(match.group(1)), path.name)


def read_interaction(
    path: str | Path,
    *,
    progress: bool = True,
    maps_dir: str | Path = "",
    lane_tokens: str = "routes",
    locations: Sequence[str] = (),
) -> InteractionReader:
    """The recordings of ``path`` one at a time (one file in memory at a time).

    Files are found (and a bad ``path`` refused) at the call; each file is read when its
    recording is asked for. ``progress``: a bar over the files. The returned iterator's
    ``facts`` maps each recording handed over so far to its ``InteractionFile``.
    ``maps_dir``: the folder of the lanelet2 maps (default: ``maps`` beside
    ``recorded_trackfiles``; a recording whose map is not found there has no lanes);
    ``lane_tokens``: the map's routes or its single lanelets as centerlines. ``locations``:
    only these location folders (by name; empty: all), each of which must be there.
    """
    if lane_tokens not in LANE_TOKENS:
        raise DataError(
            f"interaction: lane_tokens {lane_tokens!r}, expected one of {', '.join(LANE_TOKENS)}"
        )
    return InteractionReader(
        Path(path), progress=progress, maps_dir=maps_dir, lane_tokens=lane_tokens,
        locations=locations,
    )  # fmt: skip


class InteractionReader(Iterator[Recording]):
    """An iterator of the recordings of one path; ``facts[name]`` fills as they come.

    A file holding no vehicle rows (only pedestrians) gives no recording, but its facts.
    """

    def __init__(
        self,
        path: Path,
        *,
        progress: bool = True,
        maps_dir: str | Path = "",
        lane_tokens: str = "routes",
        locations: Sequence[str] = (),
    ) -> None:
        self.path = path
        self.sources = _sources(path)
        if locations:
            found = {s.location for s in self.sources}
            missing = [name for name in locations if name not in found]
            if missing:
                raise DataError(
                    f"{path}: no location {missing[0]!r}; expected one of "
                    f"{', '.join(sorted(found))}"
                )
            self.sources = [s for s in self.sources if s.location in set(locations)]
        self.facts: dict[str, InteractionFile] = {}
        self._validation = _validation_near(self.sources)
        self._maps_dir = Path(maps_dir) if str(maps_dir) else None
        if self._maps_dir is not None and not self._maps_dir.is_dir():
            raise DataError(f"{self._maps_dir}: no such folder; expected the lanelet2 maps")
        self._lane_tokens = lane_tokens
        self._maps: dict[str, tuple[LaneletMap, tuple[Centerline, ...]] | None] = {}
        self._stream = self._generate(progress)

    def map_of(
        self, source: Path, location: str
    ) -> tuple[LaneletMap, tuple[Centerline, ...]] | None:
        """The lanelet2 map of ``location`` (read once) and its lane-token centerlines, or None
        when the map is not found (no ``maps_dir`` and no ``maps`` folder beside the tracks)."""
        if location not in self._maps:
            path = map_file(source, location, self._maps_dir or "")
            if not path.is_file():
                if self._maps_dir is not None:
                    raise DataError(
                        f"{path}: no such file; expected the lanelet2 map of {location} in "
                        f"maps_dir {self._maps_dir}"
                    )
                self._maps[location] = None
            else:
                try:
                    lanelet_map = read_lanelet2(path)
                    lines = (
                        route_centerlines(lanelet_map)
                        if self._lane_tokens == "routes"
                        else lanelet_map.centerlines()
                    )
                except (LaneFileError, ValueError) as exc:
                    raise DataError(f"{path}: {exc}") from exc
                self._maps[location] = (lanelet_map, tuple(lines))
        return self._maps[location]

    def __iter__(self) -> InteractionReader:
        return self

    def __next__(self) -> Recording:
        return next(self._stream)

    @property
    def gaps(self) -> dict[str, int]:
        """Splits at gaps per recording read so far."""
        return {name: facts.gaps for name, facts in self.facts.items()}

    def _generate(self, progress: bool) -> Iterator[Recording]:
        with progress_bar(
            total=len(self.sources), desc="interaction", unit="file", disable=not progress
        ) as bar:
            for source in self.sources:
                official = None
                if source.path.parent in self._validation:
                    listed = self._validation[source.path.parent]
                    official = (source.location, source.path.stem) in listed
                recording, facts = read_interaction_file(source.path, source.location, official)
                self.facts[facts.name] = facts
                bar.update()
                if recording is None:
                    continue
                found = self.map_of(source.path, source.location)
                if found is not None:
                    recording = _on_map(recording, *found)
                yield recording


def map_file(tracks_file: Path, location: str, maps_dir: str | Path = "") -> Path:
    """Where the lanelet2 map of ``location`` is for one of its tracks files: in ``maps_dir``
    when given, else in ``maps`` beside ``recorded_trackfiles`` (the dataset's layout)."""
    folder = Path(maps_dir) if str(maps_dir) else tracks_file.absolute().parents[2] / MAPS_FOLDER
    return folder / f"{location}.osm"


def _on_map(
    recording: Recording, lanelet_map: LaneletMap, centerlines: tuple[Centerline, ...]
) -> Recording:
    """``recording`` with the map's lane tokens, once its tracks are checked to lie on it."""
    xy = np.column_stack([recording.tracks["x"].to_numpy(), recording.tracks["y"].to_numpy()])
    # every k-th row, at most MAP_CHECK_POINTS: the median of a wrong map is metres off
    distance = median_distance_to_centerlines(
        lanelet_map, xy[:: max(1, len(xy) // MAP_CHECK_POINTS)]
    )
    if distance > MAX_MAP_DISTANCE_M:
        raise DataError(
            f"{recording.sources[0]}: the tracks of {recording.name.split('/')[0]} lie "
            f"{distance:.1f} m from the nearest centerline of {lanelet_map.path} in median; "
            f"expected <= {MAX_MAP_DISTANCE_M:g} m (a map of another location, or in another "
            "projection than UTM about the origin (0, 0)?)"
        )
    return dataclasses.replace(recording, centerlines=centerlines)


def _validation_near(sources: list[_Source]) -> dict[Path, frozenset[tuple[str, str]]]:
    """Per location folder: the official validation list beside it (in its parent), if any."""
    lists: dict[Path, frozenset[tuple[str, str]]] = {}
    for folder in {s.path.parent for s in sources}:
        path = folder.absolute().parent / VALIDATION_LIST
        if path.is_file():
            lists[folder] = _parse_validation_list(path)
    return lists


def read_interaction_file(
    path: str | Path, location: str | None = None, official_validation: bool | None = None
) -> tuple[Recording | None, InteractionFile]:
    """One tracks file: its recording (None when it holds no vehicle) and its facts.

    ``location`` defaults to the name of the folder the file is in.
    """
    path = Path(path)
    if location is None:
        location = path.absolute().parent.name
    name = f"{location}/{path.stem}"
    header = _check_header(path)
    data = read_text(path)
    lines = CsvLines(data)
    table = _read_csv(path, data, header, lines)
    if table.num_rows == 0:
        raise DataError(f"{path}: the file holds no rows; expected {_EXPECTED}")
    check = _Columns(path, table, lines)
    col = {
        "track_id": check.integers("track_id"),
        "frame_id": check.integers("frame_id"),
        "timestamp_ms": check.integers("timestamp_ms"),
        "x": check.position("x"),
        "y": check.position("y"),
        "psi_rad": check.numbers("psi_rad"),
        "length": check.size("length"),
        "width": check.size("width"),
    }
    col["agent_type"], types = _agent_types(path, table, lines)
    col["row"] = np.arange(1, table.num_rows + 1)  # the data row, for line numbers
    if (col["track_id"] < 0).any():
        i = int(np.flatnonzero(col["track_id"] < 0)[0])
        raise DataError(
            f"{path}: {lines.name(i + 1)}, column 'track_id': {int(col['track_id'][i])}, "
            "expected an id >= 0"
        )
    counts = np.bincount(col["agent_type"], minlength=len(types))  # rows per type, in the file
    agent_types = {t: int(c) for t, c in zip(types, counts, strict=True) if c}

    d_track, d_frame = np.diff(col["track_id"]), np.diff(col["frame_id"])
    if not ((d_track > 0) | ((d_track == 0) & (d_frame >= 0))).all():
        col = _take(col, np.lexsort((col["frame_id"], col["track_id"])))
    dup = _same_track(col) & (col["frame_id"][1:] == col["frame_id"][:-1])
    if dup.any():
        _check_duplicates(path, col, dup, lines)
        col = _take(col, np.r_[True, ~dup])
    _check_rate(path, col, lines)
    vehicle_types = np.array([t in VEHICLE_TYPES for t in types], dtype=bool)
    col = _take(col, vehicle_types[col["agent_type"]])

    track, frame = col["track_id"], col["frame_id"]
    vehicle, split_ids = _split_at_gaps(track, frame)
    gaps = len(split_ids)
    tracks_kept = int(np.count_nonzero(np.r_[True, track[1:] != track[:-1]])) if len(track) else 0
    facts = InteractionFile(
        name=name,
        location=location,
        file=path.stem,
        path=path,
        rows=len(track),
        tracks=tracks_kept,
        vehicles=tracks_kept + gaps,
        gaps=gaps,
        duplicates=int(dup.sum()),
        agent_types=agent_types,
        dropped={t: n for t, n in agent_types.items() if t not in VEHICLE_TYPES},
        official_validation=official_validation,
        split_ids=split_ids,
    )
    if len(track) == 0:
        return None, facts
    classes = np.array([VEHICLE_TYPES.get(t, "unknown") for t in types], dtype=object)
    tracks = make_tracks_table(
        source=path,
        recording=name,
        vehicle_id=vehicle,
        frame=frame,
        hz=INTERACTION_HZ,
        x=col["x"],
        y=col["y"],
        length=col["length"],
        width=col["width"],
        heading=col["psi_rad"],
        vehicle_class=classes[col["agent_type"]],
    )
    split = None if official_validation is None else "val" if official_validation else "train"
    return Recording(name, INTERACTION_HZ, tracks, sources=(path,), file_split=split), facts


def _check_header(path: Path) -> list[str]:
    header = csv_header(path, expected=_EXPECTED)
    unknown = [n for n in header if n not in COLUMNS]
    if unknown:
        raise DataError(
            f"{path}: unknown column {unknown[0]!r}; expected the columns {', '.join(COLUMNS)}"
        )
    twice = sorted({n for n in header if header.count(n) > 1})
    if twice:
        raise DataError(f"{path}: column {twice[0]!r} appears twice; expected it once")
    missing = [n for n in COLUMNS if n not in header]
    if missing:
        raise DataError(
            f"{path}: missing column(s) {', '.join(map(repr, missing))}; the header has "
            f"{', '.join(map(repr, header))}"
        )
    return header


def _read_csv(path: Path, data: bytes, header: list[str], lines: CsvLines) -> pa.Table:
    read = pcsv.ReadOptions(column_names=header, skip_rows=1)
    convert = pcsv.ConvertOptions(
        include_columns=list(_TYPES),
        column_types=_TYPES,
        null_values=[""],  # only an empty cell is missing; "NaN" is a value (and an error)
        strings_can_be_null=True,
    )
    try:
        return pcsv.read_csv(pa.py_buffer(data), read_options=read, convert_options=convert)
    except pa.ArrowInvalid as error:
        raise _locate(path, data, header, lines) or DataError(
            f"{path}: not a readable CSV file ({error}); expected {_EXPECTED}"
        ) from None


def _locate(path: Path, data: bytes, header: list[str], lines: CsvLines) -> DataError | None:
    """Re-read as text to find the line and column of a read failure."""
    bad: list[pcsv.InvalidRow] = []

    def record(row: pcsv.InvalidRow) -> str:
        bad.append(row)
        return "error"

    try:
        table = pcsv.read_csv(
            pa.py_buffer(data),
            read_options=pcsv.ReadOptions(column_names=header, skip_rows=1, use_threads=False),
            parse_options=pcsv.ParseOptions(invalid_row_handler=record),
            convert_options=pcsv.ConvertOptions(
                include_columns=list(_TYPES), column_types=dict.fromkeys(_TYPES, pa.string())
            ),
        )
    except pa.ArrowInvalid:
        if not bad:
            return None
        row = bad[0]
        # arrow's number counts the rows read, the header included: data row number - 1
        where = lines.name(row.number - 1) if row.number is not None else "a line"
        return DataError(
            f"{path}: {where} has {row.actual_columns} fields, expected {row.expected_columns} "
            f"like the header ({row.text[:80]!r})"
        )
    for name, to in _TYPES.items():
        if pa.types.is_dictionary(to):
            continue
        column = table[name].combine_chunks()
        try:
            pc.cast(column, to)
        except pa.ArrowInvalid:
            k = first_uncastable(column, to)
            kind = "an integer" if pa.types.is_integer(to) else "a number"
            return DataError(
                f"{path}: {lines.name(k + 1)}, column {name!r}: {column[k].as_py()!r} is not {kind}"
            )
    return None


class _Columns:
    """Checked numpy columns of one file's table; each fault names the file, line, column."""

    def __init__(self, path: Path, table: pa.Table, lines: CsvLines) -> None:
        self.path, self.table, self.lines = path, table, lines

    def _fail(self, i: int, name: str, what: str) -> DataError:
        return DataError(f"{self.path}: {self.lines.name(i + 1)}, column {name!r}: {what}")

    def _column(self, name: str) -> pa.ChunkedArray:
        column = self.table[name]
        if column.null_count and name not in _OPTIONAL:
            i = int(np.flatnonzero(column.is_null().to_numpy(zero_copy_only=False))[0])
            raise self._fail(i, name, "empty, expected a value")
        return column

    def integers(self, name: str) -> np.ndarray:
        return np.asarray(self._column(name).to_numpy(), dtype=np.int64)

    def numbers(self, name: str) -> np.ndarray:
        """float64; an empty cell (optional columns only) is NaN, a NaN value an error."""
        column = self._column(name)
        values = np.asarray(column.to_numpy(zero_copy_only=False), dtype=np.float64)
        bad = ~np.isfinite(values)
        if column.null_count:
            bad &= ~column.is_null().to_numpy(zero_copy_only=False)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise self._fail(i, name, f"{float(values[i])!r}, expected a finite number")
        return values

    def position(self, name: str) -> np.ndarray:
        values = self.numbers(name)
        bad = np.abs(values) > MAX_COORDINATE_M
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            within = f"expected a coordinate within +-{MAX_COORDINATE_M:g} m"
            raise self._fail(i, name, f"{float(values[i])!r} m, {within}")
        return values

    def size(self, name: str) -> np.ndarray:
        values = self.numbers(name)
        bad = values <= 0  # NaN (unknown) passes
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise self._fail(
                i, name, f"{float(values[i])!r} m, expected a size > 0 (empty = unknown)"
            )
        return values


def _agent_types(path: Path, table: pa.Table, lines: CsvLines) -> tuple[np.ndarray, list[str]]:
    """Per row: a code into the list of agent types found (stripped, lower case)."""
    column = table["agent_type"]
    if column.null_count:
        i = int(np.flatnonzero(column.is_null().to_numpy(zero_copy_only=False))[0])
        raise DataError(f"{path}: {lines.name(i + 1)}, column 'agent_type': empty, expected a type")
    names: list[str] = []
    codes = np.empty(len(table), dtype=np.int64)
    start = 0
    for chunk in column.chunks:
        local = [str(v).strip().lower() for v in chunk.dictionary.to_pylist()]
        for value in local:
            if value not in names:
                names.append(value)
        remap = np.array([names.index(v) for v in local], dtype=np.int64)
        indices = chunk.indices.to_numpy(zero_copy_only=False)
        codes[start : start + len(chunk)] = remap[indices] if len(remap) else indices
        start += len(chunk)
    known = set(VEHICLE_TYPES) | DROPPED_TYPES
    for k, value in enumerate(names):
        if value not in known:
            i = int(np.flatnonzero(codes == k)[0])
            raise DataError(
                f"{path}: {lines.name(i + 1)}, column 'agent_type': {value!r}, expected one of "
                f"{', '.join(VEHICLE_TYPES)} (kept) or {', '.join(sorted(DROPPED_TYPES))} (dropped)"
            )
    return codes, names


def _take(col: dict[str, np.ndarray], index: np.ndarray) -> dict[str, np.ndarray]:
    """Every column at ``index`` (positions or a boolean mask)."""
    return {name: values[index] for name, values in col.items()}


def _same_track(col: Mapping[str, np.ndarray]) -> np.ndarray:
    """(N - 1,) bool: whether row i + 1 continues the track of row i (rows sorted)."""
    track = col["track_id"]
    return np.asarray(track[1:] == track[:-1])


def _check_duplicates(
    path: Path, col: Mapping[str, np.ndarray], dup: np.ndarray, lines: CsvLines
) -> None:
    """Refuse two rows of one (track, frame) that differ; exact copies are dropped."""
    second = np.flatnonzero(dup) + 1
    for name in ("timestamp_ms", "agent_type", "x", "y", "psi_rad", "length", "width"):
        values = col[name]
        a, b = values[second - 1], values[second]
        differs = ~((a == b) | (np.isnan(a) & np.isnan(b))) if values.dtype.kind == "f" else a != b
        if differs.any():
            j = int(second[np.flatnonzero(differs)[0]])
            first, other = sorted(
                (lines.number(int(col["row"][j - 1])), lines.number(int(col["row"][j])))
            )
            raise DataError(
                f"{path}: lines {first} and {other} are both track_id {int(col['track_id'][j])} "
                f"at frame_id {int(col['frame_id'][j])} but differ in {name!r}; expected one "
                "row per (track_id, frame_id)"
            )


def _check_rate(path: Path, col: Mapping[str, np.ndarray], lines: CsvLines) -> None:
    """The file's rate from its timestamps must be 10 Hz, and every timestamp 100 x frame_id.

    The rate: the median over steps within tracks of timestamp change / frame change (one
    wrong timestamp does not move it); with no such step, of timestamp / frame_id.
    """
    frame, stamp = col["frame_id"], col["timestamp_ms"]
    steps = np.flatnonzero(_same_track(col))
    if len(steps):
        period = np.median((stamp[steps + 1] - stamp[steps]) / (frame[steps + 1] - frame[steps]))
    else:
        nonzero = frame != 0
        period = np.median(stamp[nonzero] / frame[nonzero]) if nonzero.any() else FRAME_MS
    if period != FRAME_MS:
        rate = f"{1000.0 / period:.4g} Hz" if period > 0 else "no rate"
        raise DataError(
            f"{path}: timestamp_ms advances {float(period):.4g} ms per frame ({rate}); "
            f"expected {FRAME_MS} ms (INTERACTION is recorded at {INTERACTION_HZ:g} Hz)"
        )
    wrong = stamp != FRAME_MS * frame
    if wrong.any():
        i = int(np.flatnonzero(wrong)[0])
        raise DataError(
            f"{path}: {lines.name(int(col['row'][i]))}, column 'timestamp_ms': {int(stamp[i])} "
            f"with frame_id {int(frame[i])}, expected {FRAME_MS * int(frame[i])} "
            f"(timestamp_ms = {FRAME_MS} x frame_id)"
        )


def _split_at_gaps(track: np.ndarray, frame: np.ndarray) -> tuple[np.ndarray, dict[int, int]]:
    """Vehicle ids (N,) for rows sorted by (track, frame): a missing frame inside a track
    starts a new vehicle, numbered after the largest track id (of the rows kept) in (track,
    frame) order; the first piece keeps the track id. Also new vehicle id -> track id."""
    same = track[1:] == track[:-1]
    new_piece = np.r_[False, same & (frame[1:] - frame[:-1] > 1)]
    if not new_piece.any():
        return track, {}
    count = np.cumsum(new_piece)  # split-off pieces up to and including each row
    first_row = np.r_[True, ~same]
    at_track_start = np.maximum.accumulate(np.where(first_row, np.arange(len(track)), 0))
    within = count - count[at_track_start]  # pieces split off this row's track so far
    vehicle = np.where(within > 0, int(track.max()) + count, track)
    starts = np.flatnonzero(new_piece)
    return vehicle, {int(vehicle[i]): int(track[i]) for i in starts}


READER = read_interaction  # the reader of this source kind (sammp_ext.data.sources.SOURCES)
