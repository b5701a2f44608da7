"""Thinning: keep one vehicle in K of each recording, drawn uniformly with a seed.

A sampled dataset (the shared NGSIM subset kept about one vehicle in 11) lacks most of each
vehicle's neighbours; statistics and training data from a full simulation are compared with
it, or trained for it, like for like after the same thinning. The draw depends on the seed
and the recording's name only, so it is the same in ``stats`` and ``prepare``.
"""

from __future__ import annotations

import zlib
from typing import cast

import numpy as np
import pyarrow as pa

from sammp_ext.data.schema import Recording


def thinned_rows(
    vehicle_id: np.ndarray, keep_one_in: int, seed: int, name: str
) -> np.ndarray | None:
    """(N,) bool row mask keeping ``round(V / keep_one_in)`` (>= 1) of the V vehicles of
    rows grouped by vehicle (each vehicle's rows contiguous); None to keep all."""
    if keep_one_in == 1 or len(vehicle_id) == 0:
        return None
    first = np.ones(len(vehicle_id), dtype=bool)
    first[1:] = vehicle_id[1:] != vehicle_id[:-1]
    vehicle = np.cumsum(first) - 1
    count = int(vehicle[-1]) + 1
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, zlib.crc32(name.encode())])
    keep = np.zeros(count, dtype=bool)
    keep[rng.choice(count, max(1, round(count / keep_one_in)), replace=False)] = True
    return cast(np.ndarray, keep[vehicle])


def thin_recording(recording: Recording, keep_one_in: int, seed: int = 0) -> Recording:
    """The recording with one vehicle in ``keep_one_in`` (its tracks are sorted by vehicle)."""
    keep = thinned_rows(
        recording.tracks["vehicle_id"].to_numpy(), keep_one_in, seed, recording.name
    )
    if keep is None:
        return recording
    tracks = recording.tracks.filter(pa.array(keep))
    return Recording(
        recording.name,
        recording.hz,
        tracks,
        centerlines=recording.centerlines,
        reference_line=recording.reference_line,
        sources=recording.sources,
    )
