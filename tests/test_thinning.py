"""Thinning one vehicle in K: the fraction kept, determinism, whole tracks, and the same draw
in ``stats`` and ``prepare``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from synthetic_tracks import driving

from sammp_ext.config import LanesConfig, ScenesConfig
from sammp_ext.data.cache import read_cache_tracks
from sammp_ext.data.prepare import prepare
from sammp_ext.data.thinning import thin_recording, thinned_rows
from sammp_ext.errors import ConfigError


def test_keeps_one_vehicle_in_k_whole_and_deterministically() -> None:
    rec = driving(vehicles=60)
    thinned = thin_recording(rec, 4, seed=3)
    ids = np.unique(thinned.tracks["vehicle_id"].to_numpy())
    assert len(ids) == 15  # round(60 / 4)
    for vid in ids:  # every kept vehicle keeps every row
        mine = rec.tracks["vehicle_id"].to_numpy() == vid
        kept = thinned.tracks["vehicle_id"].to_numpy() == vid
        assert mine.sum() == kept.sum()
    again = thin_recording(rec, 4, seed=3)
    assert np.array_equal(again.tracks["vehicle_id"].to_numpy(), thinned.tracks["vehicle_id"])
    other = thin_recording(rec, 4, seed=4)
    assert not np.array_equal(np.unique(other.tracks["vehicle_id"].to_numpy()), ids)
    assert thin_recording(rec, 1) is rec
    assert thinned_rows(np.array([7, 7, 9]), 50, 0, "x").sum() >= 1  # never empty


def test_prepare_thins_as_stats_does(tmp_path: Path) -> None:
    rec = driving(vehicles=40)
    scenes = ScenesConfig(keep_one_in=5, sample_stride=10)
    prepare([rec], tmp_path / "cache", scenes, LanesConfig(), sources=[], progress=False)
    cached = np.unique(read_cache_tracks(tmp_path / "cache")["vehicle_id"].to_numpy())
    mask = thinned_rows(rec.tracks["vehicle_id"].to_numpy(), 5, 0, rec.name)
    assert mask is not None
    assert np.array_equal(cached, np.unique(rec.tracks["vehicle_id"].to_numpy()[mask]))
    with pytest.raises(ConfigError, match="scenes.keep_one_in"):
        prepare(
            [rec],
            tmp_path / "bad",
            ScenesConfig(keep_one_in=0),
            LanesConfig(),
            sources=[],
            progress=False,
        )
