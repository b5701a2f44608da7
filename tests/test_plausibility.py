"""Physically plausible data only: positions whose precision does not depend on where the
frame's origin is, coordinates that cannot be real refused with row and column, and the
plausibility report of prepare (counts, examples, --strict, the units hint)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from sammp_ext.config import LanesConfig, ScenesConfig
from sammp_ext.data.dataset import SceneDataset
from sammp_ext.data.plausibility import Limits, check_recording
from sammp_ext.data.prepare import prepare
from sammp_ext.data.schema import Recording
from sammp_ext.data.sources.tracks import read_tracks_file
from sammp_ext.errors import DataError
from tests.synthetic_tracks import driving

SCENES = ScenesConfig(sample_stride=10)


def _shifted(recording: Recording, dx: float, dy: float, scale: float = 1.0) -> Recording:
    t = recording.tracks
    for name, d in (("x", dx), ("y", dy)):
        i = t.schema.get_field_index(name)
        t = t.set_column(i, t.schema.field(name), pa.array(t[name].to_numpy() * scale + d))
    return dataclasses.replace(recording, tracks=t)


def _one_batch(cache: Path):
    dataset = SceneDataset(cache, "train")
    return dataset.__getitems__(np.arange(min(64, len(dataset))))


def test_georeferenced_positions_keep_their_precision(tmp_path: Path) -> None:
    """A pure translation by (5e5, 4.5e6) m (UTM-like) changes no relative position: float32
    positions relative to the recording's own origin keep them to 1 mm (stored relative to
    0 they were rounded to 0.25-0.5 m)."""
    base = driving(vehicles=20, seconds=15.0)
    far = _shifted(base, 5e5, 4.5e6)
    for name, rec in (("near", base), ("far", far)):
        prepare([rec], tmp_path / name, SCENES, LanesConfig(), sources=[], progress=False)
    near, away = _one_batch(tmp_path / "near"), _one_batch(tmp_path / "far")
    np.testing.assert_allclose(away.hist.numpy(), near.hist.numpy(), atol=1e-3)
    np.testing.assert_allclose(away.fut.numpy(), near.fut.numpy(), atol=1e-3)
    np.testing.assert_allclose(
        away.origin.numpy() - near.origin.numpy(), np.tile([5e5, 4.5e6], (len(near), 1)), atol=1e-3
    )


def test_a_coordinate_that_cannot_be_real_is_refused_with_row_and_column(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    path.write_text("frame,vehicle_id,x,y\n1,1,0,0\n2,1,1e39,1\n")
    with pytest.raises(
        DataError, match=r"t.csv: line 3: column 'x' is 1e\+39 m, expected a finite"
    ):
        list(read_tracks_file(path, hz=10.0))
    feet = tmp_path / "f.csv"
    feet.write_text("frame,vehicle_id,x,y\n1,1,0,0\n2,1,1e300,1\n")
    with pytest.raises(DataError, match=r"f.csv: line 3: column 'x'"):
        list(read_tracks_file(feet, hz=10.0, units="ft"))


def test_the_report_counts_and_shows_jumps_and_strict_refuses(tmp_path: Path) -> None:
    rec = driving(vehicles=20, seconds=15.0)
    t = rec.tracks
    y = t["y"].to_numpy().copy()
    jump = int(np.flatnonzero(t["vehicle_id"].to_numpy() == 3)[20])
    y[jump:] += np.where(t["vehicle_id"].to_numpy()[jump:] == 3, 3000.0, 0.0)  # 3 km in 0.1 s
    jumped = dataclasses.replace(rec, tracks=t.set_column(5, t.schema.field("y"), pa.array(y)))
    report = check_recording(jumped)
    assert report.too_fast == 10  # the ten one-second spans across the jump
    assert report.fast_examples[0][0] == 3 and report.fast_examples[0][2] == pytest.approx(
        3000, rel=0.02
    )
    assert check_recording(rec).ok
    result = prepare(
        [jumped], tmp_path / "warned", SCENES, LanesConfig(), sources=[], progress=False
    )
    (warning,) = [w for w in result.warnings if "one-second speeds" in w]
    assert "10 of" in warning and "vehicle 3 at frame" in warning
    with pytest.raises(DataError, match=r"implausible tracks \(prepare --strict\).*vehicle 3"):
        prepare([jumped], tmp_path / "strict", SCENES, LanesConfig(), sources=[], strict=True,
                progress=False)  # fmt: skip
    assert not (tmp_path / "strict").exists()
    lenient = check_recording(jumped, Limits(max_speed_m_s=1e5, max_accel_m_s2=1e5))
    assert lenient.too_fast == 0 and lenient.too_sharp == 0


def test_feet_read_as_metres_get_the_units_hint() -> None:
    rec = driving(vehicles=20, seconds=15.0)  # 12-30 m/s
    as_feet = _shifted(rec, 0.0, 0.0, scale=1 / 0.3048)
    hint = check_recording(as_feet).units_hint()
    assert hint is not None and "looks like feet" in hint and "--units ft" in hint
    assert check_recording(rec).units_hint() is None
