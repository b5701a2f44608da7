"""``prepare``: recordings -> scenes -> a parquet cache, one recording at a time.

Re-running on the same inputs and parameters does nothing (the manifest's fingerprint
matches); other inputs or parameters rebuild. Peak memory is that of one recording:
recordings are read, turned into scenes and appended to the cache files one by one.
"""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import inspect
import io
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

import sammp_ext
from lanes import Centerline
from lanes.estimate import estimate_centerlines
from lanes.window import LaneWindows
from sammp_ext.config import (
    Config,
    LanesConfig,
    ScenesConfig,
    cache_protocol,
    write_config,
)
from sammp_ext.data.cache import CacheBuild, file_digest, remove_stale_builds, verify_files
from sammp_ext.data.manifest import (
    MANIFEST,
    SCHEMA_VERSION,
    Manifest,
    RecordingEntry,
    fingerprint,
    read_manifest,
)
from sammp_ext.data.plausibility import DEFAULT_LIMITS, Limits, check_recording
from sammp_ext.data.scenes import SPLITS, RecordingScenes, build_scenes
from sammp_ext.data.schema import Recording
from sammp_ext.data.sources import iter_source, reader
from sammp_ext.data.thinning import thin_recording
from sammp_ext.errors import CacheError, ConfigError, DataError
from sammp_ext.io import folder_lock
from sammp_ext.progress import progress_bar

RecordingsOrLoader = Iterable[Recording] | Callable[[], Iterable[Recording]]


@dataclass(frozen=True)
class PrepareResult:
    """What ``prepare`` did: ``skipped`` when the cache was already up to date."""

    out: Path
    skipped: bool
    message: str
    manifest: Manifest
    warnings: tuple[str, ...] = ()  # implausible tracks found (data.plausibility)

    @property
    def counts(self) -> dict[str, int]:
        """Scenes per split."""
        return dict(self.manifest.counts)

    def summary(self) -> str:
        """A markdown table: scenes, vehicles per scene and lanes per scene, per split."""
        lines = [
            "| split | scenes | vehicles / scene (mean) | (max) | lanes / scene (mean) | (max) |",
            "|---|---:|---:|---:|---:|---:|",
        ]
        for split in SPLITS:
            s = self.manifest.summary[split]
            lines.append(
                f"| {split} | {s['scenes']} | {s['vehicles_mean']:.2f} | {s['vehicles_max']} "
                f"| {s['lanes_mean']:.2f} | {s['lanes_max']} |"
            )
        return "\n".join(lines)


def source_files(
    sources: Sequence[str | Path], exclude: str | Path | None = None
) -> list[tuple[Path, str]]:
    """Every file of ``sources`` (files, or folders searched recursively, hidden entries
    skipped) with its name relative to the source it came from, sorted. Files under
    ``exclude`` (the cache being built, when it lies inside a source folder) are left out:
    the output is no input."""
    skip = Path(exclude).resolve() if exclude is not None else None
    files: list[tuple[Path, str]] = []
    for source in map(Path, sources):
        if source.is_file():
            files.append((source, source.name))
        elif source.is_dir():
            for path in sorted(source.rglob("*")):
                rel = path.relative_to(source)
                if skip is not None and path.resolve().is_relative_to(skip):
                    continue
                if path.is_file() and not any(p.startswith(".") for p in rel.parts):
                    files.append((path, f"{source.name}/{rel.as_posix()}"))
        else:
            raise DataError(f"{source}: no such file or folder (a prepare source)")
    return files


def _describe_sources(
    sources: Sequence[str | Path], out: Path, progress: bool
) -> list[dict[str, Any]]:
    files = source_files(sources, exclude=out)
    described = []
    for path, name in progress_bar(
        files, desc="hashing sources", unit="file", disable=not progress
    ):
        described.append(
            {
                "name": name,
                "path": str(path),
                "bytes": path.stat().st_size,
                "sha256": file_digest(path),
            }
        )
    return described


def _recording_digest(recording: Recording) -> str:
    """sha256 of a recording's content (tracks and lanes), for inputs with no source files."""
    digest = hashlib.sha256()
    sink = io.BytesIO()
    with pa.ipc.new_stream(sink, recording.tracks.schema) as writer:
        writer.write_table(recording.tracks)
    digest.update(sink.getvalue())
    lines = [*recording.centerlines, recording.reference_line]
    for line in lines:
        if line is not None:
            digest.update(f"{line.name}|{line.lane_id}|".encode())
            digest.update(np.ascontiguousarray(line.points).tobytes())
    digest.update(f"{recording.name}|{recording.hz!r}".encode())
    return digest.hexdigest()


def lane_counts(recording: Recording, scenes: RecordingScenes, lanes: LanesConfig) -> np.ndarray:
    """(S,) int64 lane windows each scene gets: lanes within ``max_distance_m`` of the ego
    at t0, at most ``max_lanes`` (0 without centerlines)."""
    if not recording.centerlines:
        return np.zeros(scenes.num_scenes, dtype=np.int64)
    windows = _lane_windows(recording.centerlines)
    near = windows.lane_counts(scenes.xy[scenes.ego_row], lanes.max_distance_m)
    counts: np.ndarray = np.minimum(near, lanes.max_lanes)
    return counts


@lru_cache(maxsize=16)
def _lane_windows(centerlines: tuple[Centerline, ...]) -> LaneWindows:
    # built once for the recordings of one road (their grids dominated preparing INTERACTION)
    return LaneWindows(list(centerlines))


class _SplitStats:
    """Running scenes / vehicles / lanes statistics of one split."""

    def __init__(self) -> None:
        self.scenes = 0
        self.vehicles_sum = 0
        self.vehicles_max = 0
        self.lanes_sum = 0
        self.lanes_max = 0

    def add(self, vehicles: np.ndarray, lanes: np.ndarray) -> None:
        if len(vehicles) == 0:
            return
        self.scenes += len(vehicles)
        self.vehicles_sum += int(vehicles.sum())
        self.vehicles_max = max(self.vehicles_max, int(vehicles.max()))
        self.lanes_sum += int(lanes.sum())
        self.lanes_max = max(self.lanes_max, int(lanes.max()))

    def as_dict(self) -> dict[str, Any]:
        n = max(self.scenes, 1)
        return {
            "scenes": self.scenes,
            "vehicles_mean": self.vehicles_sum / n,
            "vehicles_max": self.vehicles_max,
            "lanes_mean": self.lanes_sum / n,
            "lanes_max": self.lanes_max,
        }


def _up_to_date(out: Path, wanted: str) -> Manifest | None:
    """The existing manifest when ``out`` holds a complete cache with fingerprint ``wanted``
    whose files are all there with the sizes and checksums its manifest records, and whose
    manifest's protocol is the one its files record (``verify_files``)."""
    if not (out / MANIFEST).is_file():
        return None
    try:
        manifest = read_manifest(out)
        if manifest.fingerprint != wanted or manifest.files is None:
            return None
        verify_files(out, checksums=True, manifest=manifest)
    except CacheError:
        return None
    return manifest


def _check_out(out: Path) -> None:
    """Refuse to replace a non-empty folder that is not a cache (it may be the user's)."""
    if out.exists() and not (out / MANIFEST).is_file():
        if not out.is_dir() or any(out.iterdir()):
            raise CacheError(
                f"{out}: exists and is not a scene cache (no {MANIFEST}); "
                "expected an empty or missing folder, or an existing cache to replace"
            )


def prepare(
    recordings: RecordingsOrLoader,
    out: str | Path,
    scenes: ScenesConfig,
    lanes: LanesConfig,
    *,
    sources: Sequence[str | Path],
    source_kind: str = "",
    source_options: Mapping[str, Any] | None = None,
    force: bool = False,
    limits: Limits = DEFAULT_LIMITS,
    strict: bool = False,
    progress: bool = True,
) -> PrepareResult:
    """Build the scene cache ``out`` from recordings (an iterable, or a loader called only
    when a build is needed).

    ``sources``: the files or folders the recordings are read from; their sizes and
    content hashes go into the manifest and the fingerprint. With no sources the
    recordings themselves are hashed (they are materialised for that). ``source_kind``
    and ``source_options`` (the reader and its options) enter the fingerprint too. One build
    at a time per cache folder: a second one fails with ``FolderLocked`` (``folder_lock``).
    Every recording built is checked against ``limits`` (``check_recording``): findings come
    back in ``PrepareResult.warnings``, or, with ``strict``, stop the build (``DataError``,
    nothing written).
    """
    out = Path(out)
    with folder_lock(out, "cache build"):
        return _prepare(recordings, out, scenes, lanes, sources, source_kind, source_options,
                        force, limits, strict, progress)  # fmt: skip


def _prepare(
    recordings: RecordingsOrLoader,
    out: Path,
    scenes: ScenesConfig,
    lanes: LanesConfig,
    sources: Sequence[str | Path],
    source_kind: str,
    source_options: Mapping[str, Any] | None,
    force: bool,
    limits: Limits,
    strict: bool,
    progress: bool,
) -> PrepareResult:
    remove_stale_builds(out)  # under the lock: whatever build folder is left, its job is dead
    described = _describe_sources(sources, out, progress)
    if not sources:
        materialised = list(recordings() if callable(recordings) else recordings)
        recordings = materialised
        contents = [_recording_digest(r) for r in materialised]
    else:
        contents = []
    inputs: dict[str, Any] = {
        "schema_version": SCHEMA_VERSION,
        "library_version": sammp_ext.__version__,
        "source_kind": source_kind,
        "source_options": dict(source_options or {}),
        "sources": [{k: d[k] for k in ("name", "bytes", "sha256")} for d in described],
        "recording_contents": contents,
        "scenes": cache_protocol(scenes),
        "lanes": cache_protocol(lanes),
    }
    wanted = fingerprint(inputs)
    if not force:
        existing = _up_to_date(out, wanted)
        if existing is not None:
            return PrepareResult(
                out,
                True,
                f"{out}: cache is up to date (same inputs and parameters); nothing to do "
                "(use --force to rebuild)",
                existing,
            )
    _check_out(out)

    stats = {split: _SplitStats() for split in SPLITS}
    described_recordings = []
    names: set[str] = set()
    warnings: list[str] = []
    items = iter(recordings() if callable(recordings) else recordings)
    protocol = {"scenes": inputs["scenes"], "lanes": inputs["lanes"]}
    with (
        CacheBuild(out, protocol) as build,
        progress_bar(desc="scenes", unit="recording", disable=not progress) as bar,
    ):
        # Neither enumerate nor a tqdm-wrapped iterator: both hold the previous recording
        # while the reader makes the next one, doubling peak memory.
        while (recording := next(items, None)) is not None:
            if recording.name in names:
                raise DataError(
                    f"recording {recording.name!r}: appears twice in the input; "
                    "expected unique recording names"
                )
            names.add(recording.name)
            found = check_recording(recording, limits).problems()
            if found and strict:
                raise DataError(
                    "implausible tracks (prepare --strict): "
                    + "; ".join(found)
                    + "; fix the data, or raise data.max_speed_m_s / data.max_accel_m_s2"
                )
            warnings += found
            bar.set_postfix_str(recording.name, refresh=False)
            described_recordings.append(
                _add_recording(build, len(names) - 1, recording, scenes, lanes, stats)
            )
            bar.update()
            del recording
        manifest = build.commit(
            Manifest(
                library={"name": "sammp-ext", "version": sammp_ext.__version__},
                created=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
                fingerprint=wanted,
                protocol=protocol,
                source={"kind": source_kind, "options": inputs["source_options"]},
                sources=described,
                recordings=tuple(described_recordings),
                counts=dict(build.counts),
                summary={split: stats[split].as_dict() for split in SPLITS},
            )
        )
    counts = manifest.counts
    message = (
        f"{out}: wrote {sum(counts.values())} scenes from {len(described_recordings)} "
        f"recordings (train {counts['train']}, val {counts['val']}, test {counts['test']})"
    )
    return PrepareResult(out, False, message, manifest, tuple(warnings))


def _add_recording(
    build: CacheBuild,
    index: int,
    recording: Recording,
    scenes: ScenesConfig,
    lanes: LanesConfig,
    stats: Mapping[str, _SplitStats],
) -> RecordingEntry:
    """Scenes of one recording appended to the cache; its manifest entry."""
    if scenes.keep_one_in < 1:
        raise ConfigError(f"scenes.keep_one_in: expected an integer >= 1, got {scenes.keep_one_in}")
    recording = thin_recording(recording, scenes.keep_one_in)
    built = build_scenes(recording, scenes, lanes)
    if lanes.estimate_centerlines and not recording.centerlines:
        # the lane variant gets lanes on data that has none (a tracker's output, the shared
        # NGSIM subset): per lane id, the median lateral position along the road
        x, y = built.xy[:, 0], built.xy[:, 1]
        found = estimate_centerlines(x, y, built.lane, built.vehicle_id, built.frame)
        recording = dataclasses.replace(recording, centerlines=tuple(found))
    counts = lane_counts(recording, built, lanes)
    origin = build.add(index, recording, built, counts)
    vehicles = built.vehicles_per_scene()
    for code, split in enumerate(SPLITS):
        mask = built.split == code
        stats[split].add(vehicles[mask], counts[mask])
    return _describe_recording(index, recording, built, origin)


def _describe_recording(
    index: int, recording: Recording, built: RecordingScenes, origin: list[float]
) -> RecordingEntry:
    frames = built.frame
    details = {
        "rows": len(frames),
        "vehicles": len(np.unique(built.vehicle_id)),
        "max_vehicle_id": int(built.vehicle_id.max()) if len(frames) else 0,
        "frames": [int(frames.min()), int(frames.max())] if len(frames) else [0, 0],
        "split_limits": {"train": built.split_limits[0], "val": built.split_limits[1]},
        "lane_method": built.lane_method,
        "reference_line": recording.reference_line is not None,
        "sources": [str(p) for p in recording.sources],
    }
    return RecordingEntry(
        name=recording.name,
        step=built.step,
        index=index,
        origin=(origin[0], origin[1]),
        hz=recording.hz,
        centerlines=len(recording.centerlines),
        details=details,
    )


def source_options(config: Config) -> dict[str, Any]:
    """The reader options of ``config.data``: ``hz`` and ``units`` of a tracks file (hz
    checked), the NGSIM CAD lane folder, INTERACTION's maps folder and lane tokens."""
    kind = config.data.source
    if kind == "tracks":
        hz = config.data.hz
        if not (math.isfinite(hz) and hz > 0):
            raise ConfigError(f"data.hz (--hz): expected a frame rate > 0 [Hz], got {hz!r}")
        return {"hz": hz, "units": config.data.units}
    if kind == "ngsim" and config.data.lanes_dir:
        return {"lanes_dir": config.data.lanes_dir}
    if kind == "sumo" and config.data.locations:
        return {"locations": list(config.data.locations)}
    if kind == "interaction":
        return {
            "maps_dir": config.data.maps_dir,
            "lane_tokens": config.lanes.tokens,
            "locations": list(config.data.locations),
        }
    return {}


def progress_option(kind: str, progress: bool) -> dict[str, bool]:
    """``{"progress": progress}`` for readers that show one, else nothing."""
    return (
        {"progress": progress} if "progress" in inspect.signature(reader(kind)).parameters else {}
    )


def prepare_from_config(
    config: Config,
    raw: str | Path | None = None,
    out: str | Path | None = None,
    *,
    force: bool = False,
    strict: bool = False,
    progress: bool = True,
) -> PrepareResult:
    """``prepare`` with the reader of ``config.data.source`` (``raw`` and ``out`` default to
    ``config.data.raw`` and ``config.data.cache``). The reader runs only when a build is
    needed; ``data.lanes_dir`` (NGSIM CAD lanes) is passed to the NGSIM reader and hashed
    as an input."""
    raw = raw if raw is not None else config.data.raw
    if not str(raw):
        raise ConfigError("data.raw: expected the raw input file or folder (--raw), got none")
    raw = Path(raw)
    out = Path(out if out is not None else config.data.cache)
    kind = config.data.source
    options = source_options(config)
    sources = [raw]
    if "lanes_dir" in options:
        sources.append(Path(options["lanes_dir"]))  # its CAD files are inputs too
    # progress only shows; it is no input of the cache (not in the fingerprint)
    shown = progress_option(kind, progress)
    result = prepare(
        lambda: iter_source(kind, raw, **options, **shown),
        out,
        config.scenes,
        config.lanes,
        sources=sources,
        source_kind=kind,
        source_options=options,
        force=force,
        limits=Limits(config.data.max_speed_m_s, config.data.max_accel_m_s2),
        strict=strict,
        progress=progress,
    )
    resolved = config.replace(**{"data.raw": str(raw), "data.cache": str(out)})
    write_config(resolved, out)
    return result
