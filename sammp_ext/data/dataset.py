"""The torch side of the cache: ``SceneDataset``, which gives padded ``SceneBatch``es.

A dataset reads its cache once into numpy arrays; ``__getitems__`` gathers a whole batch
at once (torch's DataLoader calls it with the indices of a batch), so no Python loop runs
per scene or per vehicle. Positions are translated so that the ego is at the origin at
``t0``; they keep the recording frame's orientation (no rotation).
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from lanes import Centerline
from lanes.window import LaneWindows
from sammp_ext.config import Config, LanesConfig
from sammp_ext.data.batch import SceneBatch, lane_window_batch
from sammp_ext.data.cache import (
    read_cache_tracks,
    read_lanes,
    read_scenes,
    verify_files,
)
from sammp_ext.data.manifest import read_manifest
from sammp_ext.data.scenes import TrackIndex, csr_expand, window_steps
from sammp_ext.errors import CacheError
from sammp_ext.progress import progress_bar


class SceneDataset(Dataset[SceneBatch]):
    """The scenes of one split of a cache.

    ``lanes=True`` adds lane windows (``lanes.window.LaneWindows``) with the cache's
    ``[lanes]`` parameters, or ``lanes_config`` when given.
    """

    def __init__(
        self,
        cache_dir: str | Path,
        split: str,
        *,
        lanes: bool = False,
        lanes_config: LanesConfig | None = None,
    ) -> None:
        self.cache_dir = Path(cache_dir)
        self.split = split
        self.manifest = read_manifest(self.cache_dir)
        # sizes and recorded protocols: a truncated or replaced file, or an edited
        # manifest, fails here, named; each file read below is checked byte for byte
        verify_files(self.cache_dir, manifest=self.manifest)
        self.scenes_config = self.manifest.scenes_config
        self.lanes_config = lanes_config or self.manifest.lanes_config
        recordings = self.manifest.recordings
        self.recording_names = [r.name for r in recordings]

        tracks = read_cache_tracks(self.cache_dir, manifest=self.manifest)
        rec = tracks["recording"].to_numpy()
        vid = tracks["vehicle_id"].to_numpy()
        frame = tracks["frame"].to_numpy()
        # one 8-byte item per (x, y): 1-D takes of it are ~10x faster than row gathers
        xy = np.stack([tracks["x"].to_numpy(), tracks["y"].to_numpy()], axis=1)
        self._xy_pairs = np.ascontiguousarray(xy, dtype=np.float32).view(np.complex64).ravel()
        new_track = np.ones(len(vid), dtype=bool)
        new_track[1:] = (vid[1:] != vid[:-1]) | (rec[1:] != rec[:-1])
        starts = np.flatnonzero(new_track)
        self._index = TrackIndex(np.cumsum(new_track) - 1, frame)
        self._track_vid = vid[starts]
        self._track_rec = rec[starts]

        scenes = read_scenes(self.cache_dir, split, manifest=self.manifest)
        self.scene_id = scenes["scene_id"].to_numpy()
        self.recording = scenes["recording"].to_numpy()
        self.ego_id = scenes["ego_id"].to_numpy()
        self.t0 = scenes["frame"].to_numpy()
        neighbours = scenes["neighbour_ids"].combine_chunks()
        nb_offsets = neighbours.offsets.to_numpy().astype(np.int64)
        nb_ids = neighbours.values.to_numpy()
        counts = np.diff(nb_offsets) + 1
        self._offsets = np.zeros(len(counts) + 1, dtype=np.int64)
        np.cumsum(counts, out=self._offsets[1:])
        member_vid = np.empty(int(self._offsets[-1]), dtype=np.int64)
        is_ego = np.zeros(len(member_vid), dtype=bool)
        is_ego[self._offsets[:-1]] = True
        member_vid[is_ego] = self.ego_id
        member_vid[~is_ego] = nb_ids
        self._member_track = self._tracks_of(np.repeat(self.recording, counts), member_vid)

        # positions are stored relative to each recording's origin (0 in older caches)
        self._recording_origin = np.array([r.origin for r in recordings], dtype=np.float64).reshape(
            -1, 2
        )
        steps = np.array([r.step for r in recordings], dtype=np.int64)
        self._scene_step = steps[self.recording] if len(steps) else np.zeros(0, np.int64)
        self._window = window_steps(self.scenes_config)
        self._history = self.scenes_config.history
        self._lane_windows: list[LaneWindows] | None = None
        if lanes:
            self._lane_windows, group = _shared_lane_windows(
                read_lanes(self.cache_dir, len(recordings), manifest=self.manifest)[0]
            )
            self._lane_group = group[self.recording] if len(group) else group

    @classmethod
    def for_model(cls, cache_dir: str | Path, split: str, config: Config) -> SceneDataset:
        """The split as a model of ``config`` sees it: with lane windows for the lane variant
        (``model.lanes``), built with the run's own ``[lanes]`` section."""
        return cls(cache_dir, split, lanes=config.model.lanes, lanes_config=config.lanes)

    def _tracks_of(self, rec: np.ndarray, vid: np.ndarray) -> np.ndarray:
        """(M,) int32 track number of each (recording, vehicle id); ``rec`` nondecreasing."""
        if np.any(np.diff(rec) < 0):
            raise CacheError(
                f"{self.cache_dir}: scenes of split {self.split!r} are not grouped by recording"
            )
        out = np.empty(len(vid), dtype=np.int32)
        num = len(self.recording_names)
        rec_bounds = np.searchsorted(self._track_rec, np.arange(num + 1))
        mem_bounds = np.searchsorted(rec, np.arange(num + 1))
        for r in range(num):
            lo, hi = rec_bounds[r], rec_bounds[r + 1]
            m0, m1 = mem_bounds[r], mem_bounds[r + 1]
            ids, wanted = self._track_vid[lo:hi], vid[m0:m1]
            pos = np.searchsorted(ids, wanted)
            found = pos < len(ids)
            found[found] = ids[pos[found]] == wanted[found]
            if not found.all():
                missing = int(wanted[~found][0])
                raise CacheError(
                    f"{self.cache_dir}: split {self.split!r} names vehicle {missing} of "
                    f"recording {self.recording_names[r]!r}, which has no track in the cache"
                )
            out[m0:m1] = pos + lo
        return out

    def __len__(self) -> int:
        return len(self.scene_id)

    def __getitem__(self, index: int) -> SceneBatch:
        """One scene as a batch of one (``collate_scenes`` pads and joins them)."""
        return self.__getitems__([index])

    def __getitems__(self, indices: Sequence[int] | np.ndarray) -> SceneBatch:
        """The scenes ``indices`` gathered at once into one padded batch."""
        idx = np.asarray(indices, dtype=np.int64)
        if idx.ndim != 1 or len(idx) == 0:
            raise IndexError(
                f"expected a non-empty 1-D list of scene indices, got shape {idx.shape}"
            )
        if idx.min() < -len(self) or idx.max() >= len(self):
            raise IndexError(f"scene index out of range for {len(self)} scenes")
        idx %= len(self)
        b = len(idx)
        start = self._offsets[idx]
        count = self._offsets[idx + 1] - start
        v = int(count.max())
        scene = np.repeat(np.arange(b), count)
        slot = np.arange(len(scene)) - np.repeat(np.cumsum(count) - count, count)
        dest = scene * v + slot  # (M,) flat (scene, vehicle) position
        track = self._member_track[csr_expand(start, count)]
        frames = (self.t0[idx] + self._scene_step[idx] * self._window[:, None]).T[scene]
        rows, found = self._index.rows(track[:, None], frames)  # (M, T)
        pts = np.take(self._xy_pairs, rows)  # (M, T) complex64: x + i y
        h = self._history
        origin = pts[slot == 0, h - 1]  # the ego at t0 always exists
        rel = np.where(found, pts - origin[scene, None], 0)
        t = len(self._window)
        hist = np.zeros((b * v, h), dtype=np.complex64)
        fut = np.zeros((b * v, t - h), dtype=np.complex64)
        flat_mask = np.zeros((b * v, t), dtype=bool)
        hist[dest] = rel[:, :h]
        fut[dest] = rel[:, h:]
        flat_mask[dest] = found
        agent_mask = np.zeros(b * v, dtype=bool)
        agent_mask[dest] = True
        vehicle_id = np.full(b * v, -1, dtype=np.int64)
        vehicle_id[dest] = self._track_vid[track]
        mask = flat_mask.reshape(b, v, t)
        origin = np.stack([origin.real, origin.imag], axis=1).astype(np.float64)
        origin += self._recording_origin[self.recording[idx]]  # back to the recording frame
        batch = SceneBatch(
            hist=torch.from_numpy(hist.view(np.float32).reshape(b, v, h, 2)),
            hist_mask=torch.from_numpy(np.ascontiguousarray(mask[:, :, :h])),
            fut=torch.from_numpy(fut.view(np.float32).reshape(b, v, t - h, 2)),
            fut_mask=torch.from_numpy(np.ascontiguousarray(mask[:, :, h:])),
            agent_mask=torch.from_numpy(agent_mask.reshape(b, v)),
            ego_index=torch.zeros(b, dtype=torch.long),
            origin=torch.from_numpy(origin),
            scene_id=torch.from_numpy(self.scene_id[idx]),
            vehicle_id=torch.from_numpy(vehicle_id.reshape(b, v)),
        )
        if self._lane_windows is not None:
            lanes, lane_mask = self._lanes(self._lane_group[idx], origin)
            batch.lanes = torch.from_numpy(lanes)
            batch.lane_mask = torch.from_numpy(lane_mask)
        return batch

    def _lanes(self, group: np.ndarray, origin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lane windows of a batch whose scenes use the lane geometries ``group`` (B,) (-1:
        none) around ``origin`` (B, 2): ``lane_window_batch`` over each geometry's scenes."""
        assert self._lane_windows is not None
        return lane_window_batch(
            [
                (self._lane_windows[g], np.flatnonzero(group == g))
                for g in np.unique(group[group >= 0])
            ],
            origin,
            self.lanes_config,
        )


def _shared_lane_windows(
    centerlines: Sequence[tuple[Centerline, ...]],
) -> tuple[list[LaneWindows], np.ndarray]:
    """One ``LaneWindows`` per distinct lane geometry (recordings of one road, e.g. SUMO runs
    with several seeds, share it, so a batch needs one call) and each recording's index
    into them, (R,) int64, -1 for a recording without centerlines."""
    windows: list[LaneWindows] = []
    seen: dict[bytes, int] = {}
    group = np.full(len(centerlines), -1, dtype=np.int64)
    for r, lines in enumerate(centerlines):
        if not lines:
            continue
        digest = hashlib.sha256()
        for c in lines:
            digest.update(f"{c.name}|{c.lane_id}|".encode())
            digest.update(np.ascontiguousarray(c.points).tobytes())
        key = digest.digest()
        if key not in seen:
            seen[key] = len(windows)
            windows.append(LaneWindows(list(lines)))
        group[r] = seen[key]
    return windows, group


def iter_batches(
    dataset: SceneDataset,
    batch_size: int,
    *,
    limit: int = 0,
    progress: bool = False,
    desc: str = "batches",
) -> Iterator[SceneBatch]:
    """The dataset in order, ``batch_size`` scenes at a time (the first ``limit`` batches
    when ``limit`` > 0), with a progress bar when ``progress``."""
    starts = range(0, len(dataset), batch_size)
    if limit:
        starts = starts[:limit]
    for start in progress_bar(starts, desc=desc, disable=not progress, unit="batch"):
        yield dataset.__getitems__(np.arange(start, min(start + batch_size, len(dataset))))
