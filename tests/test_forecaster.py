"""Forecaster: world-coordinate predictions equal the model run on the dataset's own batch of the
same scene, translate with their inputs, read tracks files as the dataset reads the cache,
and refuse malformed input with a clear message."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pcsv
import pyarrow.parquet as pq
import pytest
import torch

from lanes import Centerline
from sammp_ext.data.dataset import SceneDataset
from sammp_ext.errors import DataError
from sammp_ext.inference.forecaster import Forecaster, predict_file, write_forecast
from sammp_ext.inference.track import TRAJECTORY_SCHEMA, track_batch
from sammp_ext.models import build_model
from tests.small_run import recording, small_run
from tests.synthetic_tracks import straight_centerlines

pytestmark = pytest.mark.usefixtures("one_thread")

LANES = list(straight_centerlines(3))


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return small_run(tmp_path_factory.mktemp("forecaster"))


@pytest.fixture(scope="module")
def forecaster(run: tuple[Path, Path]) -> Forecaster:
    return Forecaster.from_checkpoint(run[0])


def _world_scene(dataset: SceneDataset, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Scene k's histories back in world coordinates (V, H, 2), mask (V, H), ids (V,)."""
    b = dataset[k]
    hist = b.hist[0].double().numpy() + b.origin[0].numpy()
    return hist, b.hist_mask[0].numpy(), b.vehicle_id[0].numpy()


def _crowded_scenes(dataset: SceneDataset, n: int) -> list[int]:
    batch = dataset.__getitems__(np.arange(len(dataset)))
    counts = batch.agent_mask.sum(1).numpy()
    return [int(k) for k in np.argsort(-counts, kind="stable")[:n]]


@pytest.mark.slow
def test_array_equals_model_on_dataset_batch(
    run: tuple[Path, Path], forecaster: Forecaster
) -> None:
    _, cache = run
    config = forecaster.config
    dataset = SceneDataset(cache, "test", lanes=True, lanes_config=config.lanes)
    scenes = _crowded_scenes(dataset, 3)
    for k in scenes:
        batch = dataset[k]
        assert batch.lanes is not None and batch.lanes.shape[1] > 0
        with torch.no_grad():
            expected = forecaster.model(batch)[0].double()
        hist, mask, ids = _world_scene(dataset, k)
        forecast = forecaster.predict(hist, mask=mask, vehicle_ids=ids, lanes=LANES)
        assert len(forecast) == len(ids) > 1
        np.testing.assert_array_equal(forecast.vehicle_ids, ids)
        np.testing.assert_allclose(forecast.origin, batch.origin[0].numpy(), atol=1e-9)
        world = expected.numpy().copy()
        world[..., :2] += batch.origin[0].numpy()
        np.testing.assert_allclose(forecast.mixtures, world, rtol=1e-4, atol=1e-4)
        # trajectories: the tracking of the same mixtures, shifted to the world frame
        tracked = track_batch(expected[None], batch.agent_mask).trajectories
        got = forecast.trajectories
        np.testing.assert_array_equal(got.agent, tracked.agent)
        np.testing.assert_allclose(got.probability, tracked.probability, atol=1e-4)
        np.testing.assert_allclose(
            got.positions, tracked.positions + batch.origin[0].numpy(), atol=1e-3
        )


def test_translation_moves_means_only(forecaster: Forecaster, run: tuple[Path, Path]) -> None:
    dataset = SceneDataset(run[1], "test")
    hist, mask, ids = _world_scene(dataset, _crowded_scenes(dataset, 1)[0])
    d = np.array([1234.5, -5678.25])
    moved = [Centerline.from_points(c.name, c.points + d, c.lane_id) for c in LANES]
    a = forecaster.predict(hist, mask=mask, vehicle_ids=ids, lanes=LANES)
    b = forecaster.predict(hist + d, mask=mask, vehicle_ids=ids, lanes=moved)
    np.testing.assert_allclose(b.mixtures[..., :2], a.mixtures[..., :2] + d, rtol=0, atol=1e-4)
    np.testing.assert_allclose(b.mixtures[..., 2:], a.mixtures[..., 2:], rtol=0, atol=1e-5)
    np.testing.assert_allclose(b.trajectories.positions, a.trajectories.positions + d, atol=1e-3)
    np.testing.assert_allclose(b.origin, a.origin + d)


def _histories_by_hand(table: pa.Table, t0: int, step: int, h: int) -> tuple[np.ndarray, ...]:
    """The positions of the vehicles present at t0 at frames t0 - k step, one row at a time."""
    rows = table.select(["vehicle_id", "frame", "x", "y"]).to_pylist()
    at = {(r["vehicle_id"], r["frame"]): (r["x"], r["y"]) for r in rows}
    ids = sorted({r["vehicle_id"] for r in rows if r["frame"] == t0})
    points, mask = np.zeros((len(ids), h, 2)), np.zeros((len(ids), h), dtype=bool)
    for i, vid in enumerate(ids):
        for k in range(h):
            frame = t0 - (h - 1 - k) * step
            if (vid, frame) in at:
                points[i, k], mask[i, k] = at[(vid, frame)], True
    return points, mask, np.array(ids)


def test_tracks_file_equals_array(forecaster: Forecaster, tmp_path: Path) -> None:
    table = recording().tracks.select(["frame", "vehicle_id", "x", "y", "lane_id"])
    frames = table["frame"].to_numpy()
    t0 = int(np.median(frames)) + 1  # odd: the 5 Hz grid is t0's, not frame 0's
    points, mask, ids = _histories_by_hand(table, t0, 2, forecaster.history)
    assert len(ids) > 3 and not mask.all() and mask[:, -1].all()
    expected = forecaster.predict(points, mask=mask, vehicle_ids=ids, lanes=LANES, t0=t0)
    csv = tmp_path / "tracks.csv"
    pcsv.write_csv(table, csv)
    parquet = tmp_path / "tracks.parquet"
    pq.write_table(table, parquet)
    for source in (csv, parquet, table.drop_columns(["lane_id"])):
        got = forecaster.predict(source, t0=t0, hz=10.0, lanes=LANES)
        np.testing.assert_array_equal(got.vehicle_ids, ids)
        np.testing.assert_allclose(got.mixtures, expected.mixtures, rtol=0, atol=1e-9)
        assert got.t0 == t0
    # feet: the same positions, converted once at the reader
    feet = table.set_column(3, "y", pa.array(table["y"].to_numpy() / 0.3048))
    feet = feet.set_column(2, "x", pa.array(table["x"].to_numpy() / 0.3048))
    pcsv.write_csv(feet, tmp_path / "feet.csv")
    got = forecaster.predict(tmp_path / "feet.csv", t0=t0, units="ft", lanes=LANES)
    np.testing.assert_allclose(got.mixtures, expected.mixtures, atol=1e-4)
    # default t0: the last frame
    last = forecaster.predict(table)
    assert last.t0 == int(frames.max())


def test_history_is_cropped_or_padded(forecaster: Forecaster, run: tuple[Path, Path]) -> None:
    dataset = SceneDataset(run[1], "test")
    hist, mask, ids = _world_scene(dataset, _crowded_scenes(dataset, 1)[0])
    full = forecaster.predict(hist, mask=mask, vehicle_ids=ids)
    longer = np.concatenate([np.full((len(ids), 4, 2), 7.0), hist], axis=1)
    long_mask = np.concatenate([np.ones((len(ids), 4), bool), mask], axis=1)
    cropped = forecaster.predict(longer, mask=long_mask, vehicle_ids=ids)
    np.testing.assert_array_equal(cropped.mixtures, full.mixtures)
    short = forecaster.predict(hist[:, -5:], mask=mask[:, -5:], vehicle_ids=ids)
    cut = mask.copy()
    cut[:, :-5] = False
    np.testing.assert_array_equal(
        short.mixtures, forecaster.predict(hist, mask=cut, vehicle_ids=ids).mixtures
    )


def test_forecast_file_rows(forecaster: Forecaster, run: tuple[Path, Path], tmp_path: Path) -> None:
    table = recording().tracks.select(["frame", "vehicle_id", "x", "y"])
    csv = tmp_path / "tracks.csv"
    pcsv.write_csv(table, csv)
    t0 = int(np.median(table["frame"].to_numpy()))
    out = predict_file(run[0], csv, tmp_path / "out" / "forecast.parquet", t0=t0)
    rows = pq.read_table(out)
    assert rows.schema.equals(TRAJECTORY_SCHEMA)
    forecast = forecaster.predict(csv, t0=t0)
    traj = forecast.trajectories
    steps = traj.positions.shape[1]
    assert rows.num_rows == len(traj.probability) * steps
    np.testing.assert_allclose(rows["x"].to_numpy(), traj.positions[..., 0].ravel(), atol=1e-4)
    np.testing.assert_allclose(rows["y"].to_numpy(), traj.positions[..., 1].ravel(), atol=1e-4)
    assert set(rows["vehicle_id"].to_numpy()) == set(forecast.vehicle_ids)
    assert (rows["scene_id"].to_numpy() == t0).all()
    np.testing.assert_allclose(rows["t"].to_numpy()[:steps], np.arange(1, steps + 1) / 5.0)
    first = rows.filter(pc.equal(rows["step"], 0))
    vid, inverse = np.unique(first["vehicle_id"].to_numpy(), return_inverse=True)
    total = np.bincount(inverse, weights=first["probability"].to_numpy())
    np.testing.assert_allclose(total, 1.0, atol=1e-6)
    assert len(vid) == len(forecast)
    assert write_forecast(forecast, tmp_path / "again.parquet").is_file()


def test_checkpoint_file_and_base_model(run: tuple[Path, Path], forecaster: Forecaster) -> None:
    dataset = SceneDataset(run[1], "test")
    hist, mask, ids = _world_scene(dataset, 0)
    from_file = Forecaster.from_checkpoint(run[0] / "best.pt")
    np.testing.assert_array_equal(
        from_file.predict(hist, mask=mask, vehicle_ids=ids).mixtures,
        forecaster.predict(hist, mask=mask, vehicle_ids=ids).mixtures,
    )
    config = forecaster.config.replace(**{"model.lanes": False})
    base = Forecaster(build_model(config.model, n_pred=config.scenes.future), config)
    with pytest.warns(UserWarning, match="lanes are ignored"):
        with_lanes = base.predict(hist, mask=mask, vehicle_ids=ids, lanes=LANES)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        plain = base.predict(hist, mask=mask, vehicle_ids=ids)
    np.testing.assert_array_equal(with_lanes.mixtures, plain.mixtures)


def test_ego_centring(forecaster: Forecaster, run: tuple[Path, Path]) -> None:
    dataset = SceneDataset(run[1], "test")
    hist, mask, ids = _world_scene(dataset, _crowded_scenes(dataset, 1)[0])
    other = int(ids[1])
    a = forecaster.predict(hist, mask=mask, vehicle_ids=ids)
    b = forecaster.predict(hist, mask=mask, vehicle_ids=ids, ego=other)
    assert a.ego == 0 and b.ego == 1
    np.testing.assert_allclose(b.origin, hist[1, -1])
    np.testing.assert_allclose(b.batch.hist[0, 1, -1].numpy(), 0.0)
    np.testing.assert_allclose(
        b.batch.hist[0].numpy(), np.where(mask[..., None], hist - hist[1, -1], 0.0), atol=1e-5
    )
    assert b.trajectories_of(other).positions.shape[1:] == (forecaster.config.scenes.future, 2)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"tracks": np.zeros((3, 16, 3))}, r"expected an array \(V, H, 2\)"),
        ({"tracks": np.zeros((16, 2))}, r"expected an array \(V, H, 2\)"),
        ({"tracks": np.zeros((0, 16, 2))}, r"V >= 1"),
        ({"tracks": np.zeros((2, 16, 2)), "mask": np.ones((2, 15), bool)}, r"mask: expected"),
        ({"tracks": np.zeros((2, 16, 2)), "vehicle_ids": [4, 4]}, r"id 4 appears twice"),
        ({"tracks": np.zeros((2, 16, 2)), "vehicle_ids": [1, 2, 3]}, r"expected 2 integers"),
        ({"tracks": np.zeros((2, 16, 2)), "ego": 9}, r"ego 9 is not among"),
        ({"tracks": np.zeros((2, 16, 2)), "lanes": [1.0]}, r"lanes.Centerline"),
    ],
)
def test_bad_arrays(forecaster: Forecaster, kwargs: dict, message: str) -> None:
    with pytest.raises(DataError, match=message):
        forecaster.predict(**kwargs)


def test_bad_values(forecaster: Forecaster, tmp_path: Path) -> None:
    points = np.cumsum(np.ones((2, 16, 2)), axis=1)
    nan = points.copy()
    nan[1, 3] = np.nan
    with pytest.raises(DataError, match=r"vehicle 1 \(row 1\), history point 3: .* not finite"):
        forecaster.predict(nan)
    mask = np.ones((2, 16), bool)
    mask[1, 3] = False
    assert np.isfinite(forecaster.predict(nan, mask=mask).mixtures).all()  # masked NaN: fine
    mask = np.ones((2, 16), bool)
    mask[1, -1] = False
    with pytest.raises(DataError, match="vehicle 1 .* no current position"):
        forecaster.predict(points, mask=mask)
    mask = np.zeros((2, 16), bool)
    mask[:, -1] = True
    with pytest.raises(DataError, match="the ego, vehicle 0, has 1 known history point"):
        forecaster.predict(points, mask=mask)
    with pytest.raises(DataError, match="the ego, vehicle 0, has 1 known"):
        forecaster.predict(points[:, -1:])
    table = recording().tracks.select(["frame", "vehicle_id", "x", "y"])
    with pytest.raises(DataError, match="no vehicle at frame t0 = 999999"):
        forecaster.predict(table, t0=999999)
    with pytest.raises(DataError, match="missing column"):
        forecaster.predict(table.drop_columns(["x"]))
    with pytest.raises(DataError, match="go with an array"):
        forecaster.predict(table, mask=np.ones((1, 1), bool))
    with pytest.raises(DataError, match="not a whole multiple"):
        forecaster.predict(table, hz=7.0)
    two = pa.concat_tables(
        [
            table.append_column("recording", pa.array(["a"] * table.num_rows)),
            table.append_column("recording", pa.array(["b"] * table.num_rows)),
        ]
    )
    pcsv.write_csv(two, tmp_path / "two.csv")
    with pytest.raises(DataError, match=r"holds recordings \['a', 'b'\]; pass recording="):
        forecaster.predict(tmp_path / "two.csv")
    assert len(forecaster.predict(tmp_path / "two.csv", recording="b")) > 0
    with pytest.raises(DataError, match="no recording 'c'"):
        forecaster.predict(two, recording="c")
    with pytest.raises(DataError, match="no such file"):
        forecaster.predict(tmp_path / "missing.csv")
