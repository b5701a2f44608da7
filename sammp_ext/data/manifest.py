"""The cache manifest (``DIR/manifest.json``) as a typed record, read and written here only.

``Manifest.from_json`` checks what readers rely on and names the first fault;
``read_manifest`` reads a cache's; ``write_manifest`` writes one (the last file of a build).
docs/cache.md describes every key.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sammp_ext.config import LanesConfig, ScenesConfig
from sammp_ext.errors import CacheError

SCHEMA_VERSION = 1
MANIFEST = "manifest.json"


def rebuild_hint(cache_dir: Path) -> str:
    """How to replace a cache this version cannot read."""
    return (
        f"rebuild it with `sammp-ext prepare ... --out {cache_dir} --force`, "
        "or delete the folder and run `sammp-ext prepare` again"
    )


@dataclass(frozen=True)
class RecordingEntry:
    """One recording of a cache: ``index`` its number in the tables, ``origin`` [m] the point
    its stored positions are relative to, ``step`` frames per scene step, ``centerlines``
    how many lane centerlines it has; the rest describes it (rows, vehicles, frames ...)."""

    name: str
    step: int
    index: int = 0
    origin: tuple[float, float] = (0.0, 0.0)
    hz: float = 10.0
    centerlines: int = 0
    details: dict[str, Any] = field(default_factory=dict)  # rows, vehicles, frames, ...

    _KEYS = ("name", "step", "index", "origin", "hz", "centerlines")

    @classmethod
    def from_json(cls, raw: Mapping[str, Any]) -> RecordingEntry:
        x0, y0 = raw.get("origin", (0.0, 0.0))  # 0 in caches from before it was recorded
        return cls(
            name=str(raw["name"]),
            step=int(raw["step"]),
            index=int(raw.get("index", 0)),
            origin=(float(x0), float(y0)),
            hz=float(raw.get("hz", 10.0)),
            centerlines=int(raw.get("centerlines", 0)),
            details={k: v for k, v in raw.items() if k not in cls._KEYS},
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "step": self.step,
            "index": self.index,
            "origin": list(self.origin),
            "hz": self.hz,
            "centerlines": self.centerlines,
            **self.details,
        }


@dataclass(frozen=True)
class Manifest:
    """What a cache holds and how it was made.

    ``fingerprint``: the hash of the inputs and parameters (a rebuild with the same ones is
    skipped); ``protocol``: ``{"scenes": ..., "lanes": ...}``, the scene and lane-window
    parameters (``scenes_config`` / ``lanes_config``); ``sources``: the input files and their
    hashes; ``recordings``; ``counts``: scenes per split; ``summary``: per split, vehicles
    and lanes per scene; ``files``: each data file's size and sha256 (None in caches from
    before they were listed).
    """

    fingerprint: str
    protocol: dict[str, dict[str, Any]]
    sources: list[dict[str, Any]]
    recordings: tuple[RecordingEntry, ...]
    counts: dict[str, int]
    schema_version: int = SCHEMA_VERSION
    summary: dict[str, dict[str, Any]] = field(default_factory=dict)
    source: dict[str, Any] = field(default_factory=dict)  # the reader: kind and options
    library: dict[str, str] = field(default_factory=dict)
    created: str = ""
    units: dict[str, str] = field(default_factory=lambda: {"length": "m", "time": "s"})
    files: dict[str, dict[str, Any]] | None = None

    @property
    def scenes_config(self) -> ScenesConfig:
        return ScenesConfig(**self.protocol["scenes"])

    @property
    def lanes_config(self) -> LanesConfig:
        return LanesConfig(**self.protocol["lanes"])

    @property
    def has_lanes(self) -> bool:
        """Whether any recording has lane centerlines."""
        return any(r.centerlines for r in self.recordings)

    def with_files(self, files: dict[str, dict[str, Any]]) -> Manifest:
        return dataclasses.replace(self, files=files)

    def to_json(self) -> dict[str, Any]:
        out = {
            "schema_version": self.schema_version,
            "fingerprint": self.fingerprint,
            "protocol": self.protocol,
            "sources": self.sources,
            "recordings": [r.to_json() for r in self.recordings],
            "counts": self.counts,
            "summary": self.summary,
            "source": self.source,
            "library": self.library,
            "created": self.created,
            "units": self.units,
        }
        if self.files is not None:
            out["files"] = self.files
        return out

    @classmethod
    def from_json(cls, raw: Any, path: Path, cache_dir: Path) -> Manifest:
        """The manifest of the parsed ``raw``, or a CacheError naming ``path`` and the first
        key that is missing, of the wrong type or unknown to this version."""

        def fail(what: str) -> CacheError:
            return CacheError(f"{path}: {what}; {rebuild_hint(cache_dir)}")

        if not isinstance(raw, dict):
            raise fail("expected a JSON object")
        for key, kind in _REQUIRED.items():
            if not isinstance(raw.get(key), kind):
                raise fail(f"key {key!r} missing or not a {kind.__name__}")
        for section, config in (("scenes", ScenesConfig), ("lanes", LanesConfig)):
            values = raw["protocol"].get(section)
            if not isinstance(values, dict):
                raise fail(f"key 'protocol.{section}' missing or not a dict")
            unknown = sorted(set(values) - {f.name for f in dataclasses.fields(config)})
            if unknown:
                raise fail(f"protocol.{section} has key {unknown[0]!r}, unknown to this version")
        for i, recording in enumerate(raw["recordings"]):
            if not isinstance(recording, dict) or not {"name", "step"} <= set(recording):
                raise fail(f"recordings[{i}]: expected a dict with 'name' and 'step'")
        files = raw.get("files")
        if files is not None and not isinstance(files, dict):
            raise fail("key 'files' is not a dict")
        return cls(
            fingerprint=raw["fingerprint"],
            protocol=raw["protocol"],
            sources=raw["sources"],
            recordings=tuple(RecordingEntry.from_json(r) for r in raw["recordings"]),
            counts=raw["counts"],
            schema_version=raw["schema_version"],
            summary=raw.get("summary", {}),
            source=raw.get("source", {}),
            library=raw.get("library", {}),
            created=raw.get("created", ""),
            units=raw.get("units", {"length": "m", "time": "s"}),
            files=files,
        )


_REQUIRED: dict[str, type] = {
    "fingerprint": str, "protocol": dict, "sources": list, "recordings": list, "counts": dict,
}  # fmt: skip


def read_manifest(cache_dir: str | Path) -> Manifest:
    """The manifest of a complete cache of this schema version, else a CacheError."""
    cache_dir = Path(cache_dir)
    path = cache_dir / MANIFEST
    if not path.is_file():
        raise CacheError(
            f"{cache_dir}: no scene cache here (no {MANIFEST}); build one with "
            f"`sammp-ext prepare --source ... --raw ... --out {cache_dir}`"
        )
    try:
        raw = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise CacheError(f"{path}: unreadable manifest ({exc}); {rebuild_hint(cache_dir)}") from exc
    version = raw.get("schema_version") if isinstance(raw, dict) else None
    if version != SCHEMA_VERSION:
        raise CacheError(
            f"{cache_dir}: cache schema version {version!r}, but this sammp-ext reads version "
            f"{SCHEMA_VERSION}; {rebuild_hint(cache_dir)}"
        )
    return Manifest.from_json(raw, path, cache_dir)


def fingerprint(inputs: Mapping[str, Any]) -> str:
    """sha256 of the canonical JSON of everything a cache depends on."""
    return hashlib.sha256(json.dumps(inputs, sort_keys=True).encode()).hexdigest()


def fingerprint_inputs(manifest: Manifest) -> dict[str, Any] | None:
    """What ``prepare`` hashed into ``manifest.fingerprint``, as the manifest records it, or
    None for a cache built from recordings given in memory (no source files: their content
    hashes, which the fingerprint covers, are not recorded)."""
    if not manifest.sources:
        return None
    return {
        "schema_version": manifest.schema_version,
        "library_version": manifest.library.get("version"),
        "source_kind": manifest.source.get("kind"),
        "source_options": manifest.source.get("options"),
        "sources": [{k: s.get(k) for k in ("name", "bytes", "sha256")} for s in manifest.sources],
        "recording_contents": [],
        "scenes": manifest.protocol["scenes"],
        "lanes": manifest.protocol["lanes"],
    }


def write_manifest(manifest: Manifest, cache_dir: Path) -> Path:
    """Write ``cache_dir/manifest.json`` (sorted keys). The caller writes it into a build
    folder that is renamed into place whole, so it needs no atomic write of its own."""
    path = cache_dir / MANIFEST
    path.write_text(json.dumps(manifest.to_json(), indent=2, sort_keys=True) + "\n")
    return path
