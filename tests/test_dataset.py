"""SceneDataset and SceneBatch: padded, ego-centred batches against a per-scene reference."""

from __future__ import annotations

import dataclasses
import json
import pickle
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from synthetic_tracks import driving, lane_x
from torch.utils.data import DataLoader

from sammp_ext.config import LanesConfig, ScenesConfig
from sammp_ext.data.batch import SceneBatch, collate_scenes
from sammp_ext.data.cache import SCENES_SCHEMA, describe_files, read_scenes
from sammp_ext.data.dataset import SceneDataset
from sammp_ext.data.prepare import prepare
from sammp_ext.data.schema import Recording
from sammp_ext.errors import CacheError

SCENES = ScenesConfig()
LANES = LanesConfig()
H, F = SCENES.history, SCENES.future


@pytest.fixture(scope="module")
def recs() -> list[Recording]:
    return [
        driving("a", vehicles=40, seed=1, drop=0.05, centerlines=True),
        driving("b", vehicles=30, seed=2, lanes=4),
    ]


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory, recs: list[Recording]) -> Path:
    out = tmp_path_factory.mktemp("data") / "cache"
    prepare(recs, out, SCENES, LANES, sources=[], progress=False)
    return out


def reference(scenes: pa.Table, recs: list[Recording], i: int) -> dict[str, np.ndarray]:
    """Scene ``i`` of a split's scenes table, slowly, from the recording itself: a dictionary
    of (vehicle, frame) -> position."""
    row = scenes.slice(i, 1).to_pylist()[0]
    rec = recs[row["recording"]]
    step = round(rec.hz / SCENES.rate_hz)
    t = rec.tracks
    # the cache keeps float32 positions relative to the middle of the recording's, rounded
    x, y = t["x"].to_numpy(), t["y"].to_numpy()
    middle = np.round([(x.min() + x.max()) / 2, (y.min() + y.max()) / 2])
    pos = {
        (v, f): (px, py)
        for v, f, px, py in zip(
            t["vehicle_id"].to_pylist(),
            t["frame"].to_pylist(),
            np.float32(x - middle[0]).tolist(),
            np.float32(y - middle[1]).tolist(),
            strict=True,
        )
    }
    t0, ego = row["frame"], row["ego_id"]
    vehicles = [ego, *row["neighbour_ids"]]
    local = np.array(pos[(ego, t0)], dtype=np.float64)
    traj = np.zeros((len(vehicles), H + F, 2), dtype=np.float32)
    mask = np.zeros((len(vehicles), H + F), dtype=bool)
    for a, v in enumerate(vehicles):
        for k, k_step in enumerate(range(-(H - 1), F + 1)):
            p = pos.get((v, t0 + step * k_step))
            if p is not None:
                traj[a, k] = np.float32(p) - np.float32(local)
                mask[a, k] = True
    origin = local + middle  # back in the recording's frame, in float64
    return {"vehicles": np.array(vehicles), "origin": origin, "traj": traj, "mask": mask}


@pytest.mark.slow
@pytest.mark.parametrize("hz", [10.0, 25.0])
def test_batch_equals_a_per_scene_reference(
    cache: Path, recs: list[Recording], hz: float, tmp_path: Path
) -> None:
    if hz != 10.0:  # one step is 5 frames at 25 Hz
        recs = [driving("fast", vehicles=30, seed=8, hz=hz, drop=0.05), *recs]
        cache = tmp_path / "c"
        prepare(recs, cache, SCENES, LANES, sources=[], progress=False)
    ds = SceneDataset(cache, "train")
    scenes = read_scenes(cache, "train")
    idx = np.random.default_rng(0).choice(len(ds), 64, replace=False)
    b = ds.__getitems__(idx)
    v = int(b.agent_mask.sum(1).max())
    assert b.hist.shape == (64, v, H, 2) and b.fut.shape == (64, v, F, 2)
    assert b.hist_mask.shape == (64, v, H) and b.fut_mask.shape == (64, v, F)
    assert b.hist.dtype == torch.float32 and b.origin.dtype == torch.float64
    assert b.hist_mask.dtype == torch.bool and b.scene_id.dtype == torch.long
    assert torch.equal(b.ego_index, torch.zeros(64, dtype=torch.long))
    assert b.lanes is None and b.lane_mask is None
    for row, i in enumerate(idx):
        ref = reference(scenes, recs, int(i))
        n = len(ref["vehicles"])
        assert b.agent_mask[row].tolist() == [True] * n + [False] * (v - n)
        assert b.vehicle_id[row].tolist() == [*ref["vehicles"].tolist(), *[-1] * (v - n)]
        assert b.origin[row].tolist() == ref["origin"].tolist()
        traj = torch.cat([b.hist[row], b.fut[row]], dim=1).numpy()
        mask = torch.cat([b.hist_mask[row], b.fut_mask[row]], dim=1).numpy()
        np.testing.assert_allclose(traj[:n], ref["traj"], atol=1e-5)
        assert np.array_equal(mask[:n], ref["mask"])
        assert not mask[n:].any() and not traj[n:].any()
        assert b.scene_id[row] == scenes["scene_id"][int(i)].as_py()
    # the ego is at the origin at t0; dropped rows (5 %) leave masked, zero gaps
    assert torch.all(b.hist[:, 0, H - 1] == 0) and torch.all(b.hist_mask[:, 0, H - 1])
    holes = ~b.hist_mask & b.agent_mask[:, :, None]
    assert holes.any() and torch.all(b.hist[holes] == 0)


def test_missing_frame_is_masked(tmp_path: Path) -> None:
    rec = driving("gap", vehicles=1, seed=3)
    frames = rec.tracks["frame"].to_numpy()
    t0 = int(frames[0]) + 40
    keep = frames != t0 - 6  # three scene steps before t0
    gappy = Recording(name="gap", hz=10.0, tracks=rec.tracks.filter(pa.array(keep)))
    out = tmp_path / "c"
    prepare([gappy], out, SCENES, LANES, sources=[], progress=False)
    ds = SceneDataset(out, "train")
    (i,) = np.flatnonzero(ds.t0 == t0)
    b = ds[int(i)]
    assert b.hist_mask[0, 0].tolist() == [True] * (H - 4) + [False] + [True] * 3
    assert b.hist[0, 0, H - 4].tolist() == [0.0, 0.0]


def test_dataloader_batches_through_getitems(cache: Path) -> None:
    ds = SceneDataset(cache, "train")
    loader = DataLoader(ds, batch_size=16, shuffle=False, collate_fn=collate_scenes)
    first = next(iter(loader))
    direct = ds.__getitems__(np.arange(16))
    assert isinstance(first, SceneBatch) and len(first) == 16
    for name in ("hist", "hist_mask", "fut", "fut_mask", "agent_mask", "vehicle_id", "origin"):
        assert torch.equal(getattr(first, name), getattr(direct, name)), name


@pytest.mark.parametrize("lanes", [True, False])
def test_a_batch_crosses_processes_as_one_buffer_and_arrives_unchanged(
    cache: Path, lanes: bool
) -> None:
    ds = SceneDataset(cache, "train", lanes=lanes)
    batch = ds.__getitems__([5, 1, 9, 2, 30])
    batch.fut[0, 0, 0] = torch.tensor([1e-30, -3.5])  # values no cast would keep
    batch.origin[1] = torch.tensor([4.5e6 + 0.123456789, -1e-300], dtype=torch.float64)
    arrived = pickle.loads(pickle.dumps(batch))
    for f in dataclasses.fields(SceneBatch):
        sent, got = getattr(batch, f.name), getattr(arrived, f.name)
        if sent is None:
            assert got is None, f.name
            continue
        assert got.dtype == sent.dtype and got.shape == sent.shape, f.name
        assert torch.equal(got, sent), f.name
    # one storage behind every field: a worker shares one block of memory per batch
    storages = {
        getattr(arrived, f.name).untyped_storage().data_ptr()
        for f in dataclasses.fields(SceneBatch)
        if getattr(arrived, f.name) is not None
    }
    assert len(storages) == 1
    # and through a real worker process
    loader = DataLoader(
        ds, batch_sampler=[[5, 1, 9, 2, 30]], collate_fn=collate_scenes, num_workers=1
    )
    (from_worker,) = list(loader)
    assert torch.equal(from_worker.hist, ds.__getitems__([5, 1, 9, 2, 30]).hist)


def test_collate_of_single_scenes_equals_the_batch(cache: Path) -> None:
    ds = SceneDataset(cache, "val", lanes=True)
    idx = [3, 0, 7, 5]
    joined = collate_scenes([ds[i] for i in idx])
    batch = ds.__getitems__(idx)
    for name in (
        "hist",
        "hist_mask",
        "fut",
        "fut_mask",
        "agent_mask",
        "vehicle_id",
        "origin",
        "scene_id",
        "lanes",
        "lane_mask",
    ):
        assert torch.equal(getattr(joined, name), getattr(batch, name)), name
    moved = batch.to("cpu")
    assert torch.equal(moved.hist, batch.hist) and moved.lanes is not None


def check_straight_lane_windows(b: SceneBatch, cfg: LanesConfig, lanes: int) -> int:
    """Closed form of the windows on ``straight_centerlines(lanes)`` (x = lane_x(i), y from
    -50 to 400): lane i gives (lane_x(i) - x0, -behind + k (behind + ahead) / (P - 1)) where
    y0 + that is on the line; lanes within max_distance_m, nearest first. Returns the most
    lanes a scene got."""
    offsets = np.linspace(-cfg.behind_m, cfg.ahead_m, cfg.points)
    centres = lane_x(np.arange(1, lanes + 1))
    most = 0
    for row, (x0, y0) in enumerate(b.origin.numpy()):
        near = np.argsort(np.abs(centres - x0), kind="stable")
        near = near[np.abs(centres[near] - x0) <= cfg.max_distance_m][: cfg.max_lanes]
        most = max(most, len(near))
        for j, lane in enumerate(near):
            inside = (y0 + offsets >= -50) & (y0 + offsets <= 400)
            assert b.lane_mask[row, j].tolist() == inside.tolist()
            pts = b.lanes[row, j].numpy()
            np.testing.assert_allclose(pts[inside, 0], centres[lane] - x0, atol=1e-4)
            np.testing.assert_allclose(pts[inside, 1], offsets[inside], atol=1e-4)
        assert not b.lane_mask[row, len(near) :].any()
    return most


def test_lane_windows_in_the_batch(cache: Path) -> None:
    ds = SceneDataset(cache, "train", lanes=True)
    b = ds.__getitems__(np.flatnonzero(ds.recording == 0)[:50])
    cfg = ds.lanes_config
    most = check_straight_lane_windows(b, cfg, 3)
    assert b.lanes.shape == (50, most, cfg.points, 2) and most == 3

    no_lines = np.flatnonzero(ds.recording == 1)[:8]
    empty = ds.__getitems__(no_lines)
    assert empty.lanes.shape == (8, 0, cfg.points, 2)
    assert empty.lane_mask.shape == (8, 0, cfg.points)


def test_recordings_of_one_road_share_lane_windows(tmp_path: Path) -> None:
    # two runs on one road (equal centerlines): a batch mixing them needs one LaneWindows
    # and still gets each scene's own windows
    recs = [driving(n, vehicles=25, seed=s, centerlines=True) for n, s in (("r1", 6), ("r2", 7))]
    out = tmp_path / "c"
    prepare(recs, out, SCENES, LANES, sources=[], progress=False)
    ds = SceneDataset(out, "train", lanes=True)
    assert len(ds._lane_windows) == 1
    idx = np.concatenate([np.flatnonzero(ds.recording == r)[:20] for r in (0, 1)])
    assert check_straight_lane_windows(ds.__getitems__(idx), ds.lanes_config, 3) == 3


def test_lanes_config_override(cache: Path) -> None:
    narrow = LanesConfig(max_lanes=1, points=5)
    ds = SceneDataset(cache, "train", lanes=True, lanes_config=narrow)
    b = ds.__getitems__(np.flatnonzero(ds.recording == 0)[:10])
    assert b.lanes.shape == (10, 1, 5, 2)


def test_errors(cache: Path, tmp_path: Path) -> None:
    with pytest.raises(CacheError, match="no scene cache"):
        SceneDataset(tmp_path / "nothing", "train")
    with pytest.raises(CacheError, match="expected one of train, val, test"):
        SceneDataset(cache, "dev")
    ds = SceneDataset(cache, "test")
    with pytest.raises(IndexError):
        ds.__getitems__([len(ds)])

    broken = tmp_path / "broken"
    shutil.copytree(cache, broken)
    table = read_scenes(broken, "train")
    field = SCENES_SCHEMA.field("neighbour_ids")
    ids = pa.array([[999_999]] * table.num_rows, field.type)
    table = table.set_column(table.schema.get_field_index(field.name), field, ids)
    pq.write_table(table, broken / "train" / "scenes.parquet")
    with pytest.raises(CacheError, match=r"train/scenes.parquet: \d+ bytes, the manifest records"):
        SceneDataset(broken, "train")
    # the same edit with a manifest that records it: the scenes' own consistency check
    manifest = json.loads((broken / "manifest.json").read_text())
    manifest["files"] = describe_files(broken)
    (broken / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(CacheError, match="vehicle 999999 of recording 'a', which has no track"):
        SceneDataset(broken, "train")
    manifest = json.loads((broken / "manifest.json").read_text())
    manifest["schema_version"] = 0
    (broken / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(CacheError, match="schema version 0.*--force"):
        SceneDataset(broken, "val")
