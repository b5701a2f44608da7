"""The scene cache on disk: a manifest, the tracks and lanes once, and one scenes file per split.

Layout of a cache folder ``DIR`` (see docs/cache.md for the reasons)::

    DIR/manifest.json     schema version, protocol, sources, recordings, counts, fingerprint
    DIR/tracks.parquet    every row of every recording: recording, vehicle_id, frame, x, y, lane
    DIR/lanes.parquet     each recording's centerlines and reference line, once
    DIR/{train,val,test}/scenes.parquet
                          one row per scene: scene_id, recording, ego_id, frame,
                          neighbour_ids (nearest first), lanes (lane windows it gets)

Parquet files are zstd-compressed. A cache is written into a hidden sibling folder and
renamed over ``DIR`` only when complete (``CacheBuild``), so a failed or killed build
never leaves a partial cache behind and keeps the previous one until the last moment.

Every read is checked: a file's bytes against the size and sha256 its manifest records
(damage anywhere in it is a ``CacheError`` naming it), and the scene protocol each parquet
file carries in its metadata (``PROTOCOL_METADATA``) against the manifest's, so that an
edited manifest is one too, naming the key (docs/cache.md, "Checked files").
"""

from __future__ import annotations

import hashlib
import json
import os
import secrets
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from lanes import Centerline
from sammp_ext.data.manifest import (
    MANIFEST,
    Manifest,
    fingerprint,
    fingerprint_inputs,
    read_manifest,
    rebuild_hint,
    write_manifest,
)
from sammp_ext.data.scenes import SPLITS, RecordingScenes, neighbour_ids
from sammp_ext.data.schema import Recording
from sammp_ext.errors import CacheError

TRACKS_FILE = "tracks.parquet"
LANES_FILE = "lanes.parquet"
SCENES_FILE = "scenes.parquet"
# Encodings measured on NGSIM-like tracks: deltas for sorted integers, byte-stream-split
# floats, dictionaries only for the few-valued columns; zstd level 3 (see docs/cache.md).
_DELTA = "DELTA_BINARY_PACKED"
_TRACKS_OPTIONS: dict[str, Any] = {
    "compression": "zstd",
    "compression_level": 3,
    "use_dictionary": ["recording", "lane"],
    "column_encoding": {
        "vehicle_id": _DELTA,
        "frame": _DELTA,
        "x": "BYTE_STREAM_SPLIT",
        "y": "BYTE_STREAM_SPLIT",
    },
}
_SCENES_OPTIONS: dict[str, Any] = {
    "compression": "zstd",
    "compression_level": 3,
    "use_dictionary": ["recording", "lanes"],
    "column_encoding": {
        "scene_id": _DELTA,
        "ego_id": _DELTA,
        "frame": _DELTA,
        "neighbour_ids.list.element": _DELTA,
    },
}
_BUILDING = ".building-"
# The scene protocol (the manifest's "protocol": [scenes] and [lanes] as built) in every
# parquet file's schema metadata: the data's own record of how it was cut, that the
# manifest's is checked against on every read.
PROTOCOL_METADATA = b"sammp_ext.protocol"

CACHE_TRACKS_SCHEMA = pa.schema(
    [
        pa.field("recording", pa.int32(), nullable=False),
        pa.field("vehicle_id", pa.int64(), nullable=False),
        pa.field("frame", pa.int64(), nullable=False),
        pa.field("x", pa.float32(), nullable=False),
        pa.field("y", pa.float32(), nullable=False),
        pa.field("lane", pa.int32(), nullable=False),
    ]
)
LANES_SCHEMA = pa.schema(
    [
        pa.field("recording", pa.int32(), nullable=False),
        pa.field("role", pa.string(), nullable=False),  # "centerline" or "reference"
        pa.field("name", pa.string(), nullable=False),
        pa.field("lane_id", pa.int32(), nullable=True),
        pa.field("x", pa.list_(pa.float64()), nullable=False),
        pa.field("y", pa.list_(pa.float64()), nullable=False),
    ]
)
SCENES_SCHEMA = pa.schema(
    [
        pa.field("scene_id", pa.int64(), nullable=False),
        pa.field("recording", pa.int32(), nullable=False),
        pa.field("ego_id", pa.int64(), nullable=False),
        pa.field("frame", pa.int64(), nullable=False),
        pa.field("neighbour_ids", pa.list_(pa.int64()), nullable=False),
        pa.field("lanes", pa.int16(), nullable=False),
    ]
)


def _relative(path: Path, cache_dir: Path) -> str:
    return path.relative_to(cache_dir).as_posix()


def _missing(path: Path, cache_dir: Path) -> CacheError:
    return CacheError(f"{path}: missing from the cache; {rebuild_hint(cache_dir)}")


def _wrong_size(path: Path, size: int, expected: int, cache_dir: Path) -> CacheError:
    return CacheError(
        f"{path}: {size} bytes, the manifest records {expected}: the file was changed or "
        f"truncated; {rebuild_hint(cache_dir)}"
    )


def _wrong_content(path: Path, cache_dir: Path) -> CacheError:
    return CacheError(
        f"{path}: its content differs from the manifest's checksum (damaged or edited); "
        f"{rebuild_hint(cache_dir)}"
    )


def _listed(manifest: Manifest, cache_dir: Path) -> dict[str, dict[str, Any]]:
    if manifest.files is None:
        raise CacheError(
            f"{cache_dir / MANIFEST}: lists no data files with their checksums (a cache from "
            f"before they were listed), so its files cannot be checked; {rebuild_hint(cache_dir)}"
        )
    return manifest.files


def _verified(path: Path, cache_dir: Path, manifest: Manifest) -> bytes:
    """The bytes of a cache file, checked against the size and sha256 the manifest records
    (one read: the bytes checked are the bytes parsed)."""
    expected = _listed(manifest, cache_dir).get(_relative(path, cache_dir))
    if expected is None:
        raise CacheError(
            f"{path}: not among the files of {cache_dir / MANIFEST}; {rebuild_hint(cache_dir)}"
        )
    if not path.is_file():
        raise _missing(path, cache_dir)
    data = path.read_bytes()
    if len(data) != expected["bytes"]:
        raise _wrong_size(path, len(data), expected["bytes"], cache_dir)
    if hashlib.sha256(data).hexdigest() != expected["sha256"]:
        raise _wrong_content(path, cache_dir)
    return data


_ABSENT = "absent"


def _check_recorded_protocol(
    path: Path, metadata: dict[bytes, bytes] | None, manifest: Manifest, cache_dir: Path
) -> None:
    """``CacheError`` naming the first key where the manifest's protocol differs from the one
    the parquet file ``path`` records (``metadata``: its schema metadata). A file from before
    files recorded it: the manifest's fingerprint recomputed from its recorded inputs."""
    recorded = (metadata or {}).get(PROTOCOL_METADATA)
    if recorded is None:
        _check_fingerprint(path, manifest, cache_dir)
        return
    try:
        theirs = json.loads(recorded)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CacheError(
            f"{path}: unreadable protocol metadata ({exc}); {rebuild_hint(cache_dir)}"
        ) from exc
    mine = manifest.protocol
    for section in sorted(set(mine) | set(theirs)):
        ours, data = mine.get(section, {}), theirs.get(section, {})
        for key in sorted(set(ours) | set(data)):
            a, b = ours.get(key, _ABSENT), data.get(key, _ABSENT)
            if a != b:
                raise CacheError(
                    f"{cache_dir / MANIFEST}: protocol.{section}.{key} is {a!r} there, but "
                    f"{path} was written with {b!r}: the manifest was edited or belongs to "
                    f"other data; {rebuild_hint(cache_dir)}"
                )


def _check_fingerprint(path: Path, manifest: Manifest, cache_dir: Path) -> None:
    """The check of a cache written before its files recorded their protocol: its recorded
    inputs (protocol, reader, sources) must still give its fingerprint."""
    inputs = fingerprint_inputs(manifest)
    if inputs is None:
        raise CacheError(
            f"{path}: records no scene protocol (written before files recorded it), and the "
            "cache was built from recordings in memory, so the protocol of "
            f"{cache_dir / MANIFEST} cannot be checked; {rebuild_hint(cache_dir)}"
        )
    if fingerprint(inputs) != manifest.fingerprint:
        raise CacheError(
            f"{cache_dir / MANIFEST}: its protocol, source, sources or library version no "
            f"longer give its fingerprint {manifest.fingerprint[:12]} (its files, written "
            "before they recorded their protocol, cannot say which key differs): the manifest "
            f"was edited; {rebuild_hint(cache_dir)}"
        )


def _read(path: Path, schema: pa.Schema, cache_dir: Path, manifest: Manifest | None) -> pa.Table:
    if manifest is None:
        manifest = read_manifest(cache_dir)
    data = _verified(path, cache_dir, manifest)
    try:
        table = pq.read_table(pa.BufferReader(data))
    except (OSError, pa.ArrowException) as exc:
        raise CacheError(
            f"{path}: unreadable parquet file ({exc}); {rebuild_hint(cache_dir)}"
        ) from exc
    if not table.schema.equals(schema):
        got = ", ".join(f"{f.name}: {f.type}" for f in table.schema)
        expected = ", ".join(f"{f.name}: {f.type}" for f in schema)
        raise CacheError(
            f"{path}: columns ({got}) differ from those expected ({expected}); "
            f"{rebuild_hint(cache_dir)}"
        )
    _check_recorded_protocol(path, table.schema.metadata, manifest, cache_dir)
    return table


def read_cache_tracks(cache_dir: str | Path, *, manifest: Manifest | None = None) -> pa.Table:
    """All tracks (``CACHE_TRACKS_SCHEMA``), sorted by (recording, vehicle_id, frame).
    ``manifest``: the cache's, when the caller has read it already (as for every reader
    here: the file is checked against it)."""
    cache_dir = Path(cache_dir)
    return _read(cache_dir / TRACKS_FILE, CACHE_TRACKS_SCHEMA, cache_dir, manifest)


def read_scenes(cache_dir: str | Path, split: str, *, manifest: Manifest | None = None) -> pa.Table:
    """The scenes of one split (``SCENES_SCHEMA``)."""
    cache_dir = Path(cache_dir)
    if split not in SPLITS:
        raise CacheError(f"split {split!r}: expected one of {', '.join(SPLITS)}")
    return _read(cache_dir / split / SCENES_FILE, SCENES_SCHEMA, cache_dir, manifest)


def read_lanes(
    cache_dir: str | Path, num_recordings: int, *, manifest: Manifest | None = None
) -> tuple[list[tuple[Centerline, ...]], list[Centerline | None]]:
    """Per recording index: its centerlines and its reference line (or None)."""
    cache_dir = Path(cache_dir)
    table = _read(cache_dir / LANES_FILE, LANES_SCHEMA, cache_dir, manifest).to_pylist()
    centerlines: list[list[Centerline]] = [[] for _ in range(num_recordings)]
    reference: list[Centerline | None] = [None] * num_recordings
    for row in table:
        line = Centerline.from_points(
            row["name"], np.column_stack([row["x"], row["y"]]), row["lane_id"]
        )
        if row["role"] == "reference":
            reference[row["recording"]] = line
        else:
            centerlines[row["recording"]].append(line)
    return [tuple(c) for c in centerlines], reference


def file_digest(path: Path, chunk: int = 1 << 20) -> str:
    """sha256 hex digest of a file's content."""
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        while block := fh.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def _lane_rows(index: int, recording: Recording) -> list[dict[str, Any]]:
    lines = [("centerline", c) for c in recording.centerlines]
    if recording.reference_line is not None:
        lines.append(("reference", recording.reference_line))
    rows = []
    for role, line in lines:
        pts = line.points
        rows.append(
            {
                "recording": index,
                "role": role,
                "name": line.name,
                "lane_id": line.lane_id,
                "x": pts[:, 0].tolist(),
                "y": pts[:, 1].tolist(),
            }
        )
    return rows


class CacheBuild:
    """Writes a cache into a hidden sibling of ``out``; ``commit`` renames it over ``out``.

    Use as a context manager: leaving the block by an exception removes the partial
    folder and leaves ``out`` as it was. ``protocol``: the manifest's ``protocol`` (the
    [scenes] and [lanes] sections as built), recorded in every file's schema metadata.
    """

    def __init__(self, out: Path, protocol: dict[str, dict[str, Any]]) -> None:
        self.out = Path(out)
        self.protocol = protocol
        recorded = {PROTOCOL_METADATA: json.dumps(protocol, sort_keys=True).encode()}
        self._tracks_schema = CACHE_TRACKS_SCHEMA.with_metadata(recorded)
        self._scenes_schema = SCENES_SCHEMA.with_metadata(recorded)
        self._lanes_schema = LANES_SCHEMA.with_metadata(recorded)
        self.out.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = (
            self.out.parent / f".{self.out.name}{_BUILDING}{os.getpid()}-{secrets.token_hex(4)}"
        )
        self.tmp.mkdir()
        self._tracks = pq.ParquetWriter(
            self.tmp / TRACKS_FILE, self._tracks_schema, **_TRACKS_OPTIONS
        )
        self._scenes = {}
        for split in SPLITS:
            (self.tmp / split).mkdir()
            self._scenes[split] = pq.ParquetWriter(
                self.tmp / split / SCENES_FILE, self._scenes_schema, **_SCENES_OPTIONS
            )
        self._lanes: list[dict[str, Any]] = []
        self._next_scene_id = 0
        self.counts = dict.fromkeys(SPLITS, 0)

    def __enter__(self) -> CacheBuild:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is not None:
            self._close_writers()
            shutil.rmtree(self.tmp, ignore_errors=True)

    def add(
        self, index: int, recording: Recording, scenes: RecordingScenes, lanes: np.ndarray
    ) -> list[float]:
        """Append one recording: its tracks, lanes and scenes (``lanes`` (S,): lane windows
        per scene). Returns the recording's origin ``[x0, y0]`` [m]: its positions are stored
        in float32 relative to it (``recording_origin``), so that their precision does not
        depend on where the data's frame puts its origin."""
        n = len(scenes.vehicle_id)
        origin = recording_origin(scenes.xy)
        local = scenes.xy - origin
        if len(local) and np.abs(local).max() > MAX_EXTENT_M:
            raise CacheError(
                f"recording {recording.name!r}: positions span more than {MAX_EXTENT_M:g} m "
                f"around their middle ({np.abs(local).max():.3g} m); expected one road "
                "section (stored in float32, their precision would be lost)"
            )
        self._tracks.write_table(
            pa.Table.from_arrays(
                [
                    pa.array(np.full(n, index, dtype=np.int32)),
                    pa.array(scenes.vehicle_id),
                    pa.array(scenes.frame),
                    pa.array(local[:, 0].astype(np.float32)),
                    pa.array(local[:, 1].astype(np.float32)),
                    pa.array(scenes.lane.astype(np.int32)),
                ],
                schema=self._tracks_schema,
            )
        )
        self._lanes.extend(_lane_rows(index, recording))
        scene_id = self._next_scene_id + np.arange(scenes.num_scenes, dtype=np.int64)
        self._next_scene_id += scenes.num_scenes
        for code, split in enumerate(SPLITS):
            mask = scenes.split == code
            rows = scenes.ego_row[mask]
            table = pa.Table.from_arrays(
                [
                    pa.array(scene_id[mask]),
                    pa.array(np.full(len(rows), index, dtype=np.int32)),
                    pa.array(scenes.vehicle_id[rows]),
                    pa.array(scenes.frame[rows]),
                    neighbour_ids(scenes, mask),
                    pa.array(lanes[mask].astype(np.int16)),
                ],
                schema=self._scenes_schema,
            )
            if table.num_rows:
                self._scenes[split].write_table(table)
            self.counts[split] += table.num_rows
        return [float(origin[0]), float(origin[1])]

    def _close_writers(self) -> None:
        for writer in (self._tracks, *self._scenes.values()):
            writer.close()

    def commit(self, manifest: Manifest) -> Manifest:
        """Finish the files, write the manifest last (with ``files``: each data file's size
        and sha256), rename the folder over ``out``; return the manifest written."""
        if manifest.protocol != self.protocol:
            raise ValueError("CacheBuild.commit: the manifest's protocol is not the one built")
        self._close_writers()
        pq.write_table(
            pa.Table.from_pylist(self._lanes, schema=self._lanes_schema),
            self.tmp / LANES_FILE,
            compression="zstd",
        )
        manifest = manifest.with_files(describe_files(self.tmp))
        write_manifest(manifest, self.tmp)
        _replace_dir(self.tmp, self.out)
        return manifest


MAX_EXTENT_M = 1e5  # float32 keeps ~8 mm at 100 km from the recording's origin


def recording_origin(xy: np.ndarray) -> np.ndarray:
    """``(2,)`` float64: the middle of a recording's positions ``(N, 2)``, rounded to the
    metre (0 for none); the cache stores positions relative to it."""
    if len(xy) == 0:
        return np.zeros(2)
    middle: np.ndarray = np.round((xy.min(axis=0) + xy.max(axis=0)) / 2)
    return middle


def describe_files(cache_dir: Path) -> dict[str, dict[str, Any]]:
    """Every data file of a cache (the manifest aside): its size and sha256, by path
    relative to the cache."""
    return {
        p.relative_to(cache_dir).as_posix(): {"bytes": p.stat().st_size, "sha256": file_digest(p)}
        for p in sorted(cache_dir.rglob("*"))
        if p.is_file() and p.name != MANIFEST
    }


def verify_files(
    cache_dir: str | Path, *, checksums: bool = False, manifest: Manifest | None = None
) -> None:
    """``CacheError`` naming the first data file of the cache that is missing, of another
    size than its manifest records, or (with ``checksums``) of another content, or the first
    key of the manifest's protocol that a parquet file's recorded protocol contradicts (read
    from the files' footers). Sizes and protocols are cheap checks made before a job reads
    the data (which checks every byte as it reads); checksums read every byte. A manifest
    listing no files (a cache from before they were listed) cannot be checked: refused.
    ``manifest``: the cache's, when the caller has read it already."""
    cache_dir = Path(cache_dir)
    if manifest is None:
        manifest = read_manifest(cache_dir)
    for name, expected in _listed(manifest, cache_dir).items():
        path = cache_dir / name
        if not path.is_file():
            raise _missing(path, cache_dir)
        size = path.stat().st_size
        if size != expected["bytes"]:
            raise _wrong_size(path, size, expected["bytes"], cache_dir)
        if checksums and file_digest(path) != expected["sha256"]:
            raise _wrong_content(path, cache_dir)
        if path.suffix == ".parquet":
            _check_footer_protocol(path, manifest, cache_dir)


def _check_footer_protocol(path: Path, manifest: Manifest, cache_dir: Path) -> None:
    """``_check_recorded_protocol`` of a parquet file, reading its footer only."""
    try:
        metadata = pq.read_schema(path).metadata
    except (OSError, pa.ArrowException) as exc:
        raise CacheError(
            f"{path}: unreadable parquet file ({exc}); {rebuild_hint(cache_dir)}"
        ) from exc
    _check_recorded_protocol(path, metadata, manifest, cache_dir)


def _replace_dir(new: Path, out: Path) -> None:
    """Rename ``new`` to ``out``; an existing ``out`` is moved aside first and removed after."""
    if not out.exists():
        os.replace(new, out)
        return
    old = out.parent / f".{out.name}.old-{secrets.token_hex(4)}"
    os.replace(out, old)
    try:
        os.replace(new, out)
    except BaseException:
        os.replace(old, out)
        raise
    shutil.rmtree(old, ignore_errors=True)


def remove_stale_builds(out: Path) -> None:
    """Remove the hidden build folders of ``out`` left by killed builds. Call it holding
    ``out``'s lock (``prepare`` does): no other build of ``out`` runs then."""
    for path in out.parent.glob(f".{out.name}{_BUILDING}*"):
        shutil.rmtree(path, ignore_errors=True)
