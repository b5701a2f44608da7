"""read_sumo on hand-made simulate folders (no SUMO needed): every column is hand-computed."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from source_tables import assert_same_table

from sammp_ext.data.schema import TRACKS_SCHEMA
from sammp_ext.data.sources.sumo import read_sumo
from sammp_ext.errors import DataError

# Edge a (lanes a_1 = road lane 1 on the left, a_0 = 2) continues into b (b_2 = 1, b_1 = 2,
# b_0 = 3 added on the right) through the internal lanes of junction J.
NET = """<net version="1.20">
    <edge id=":J_0" function="internal">
        <lane id=":J_0_0" index="0" speed="30" length="2" width="3.70" shape="5.55,100 5.55,102"/>
        <lane id=":J_0_1" index="1" speed="30" length="2" width="3.70" shape="1.85,100 1.85,102"/>
    </edge>
    <edge id="a" from="S" to="J">
        <lane id="a_0" index="0" width="3.70" shape="5.55,0 5.55,100">
            <param key="sammp_lane_id" value="2"/></lane>
        <lane id="a_1" index="1" width="3.70" shape="1.85,0 1.85,100">
            <param key="sammp_lane_id" value="1"/></lane>
    </edge>
    <edge id="b" from="J" to="E">
        <lane id="b_0" index="0" width="3.70" shape="9.25,102 9.25,200">
            <param key="sammp_lane_id" value="3"/></lane>
        <lane id="b_1" index="1" width="3.70" shape="5.55,102 5.55,200">
            <param key="sammp_lane_id" value="2"/></lane>
        <lane id="b_2" index="2" width="3.70" shape="1.85,102 1.85,200">
            <param key="sammp_lane_id" value="1"/></lane>
    </edge>
    <connection from="a" to="b" fromLane="0" toLane="1" via=":J_0_0"/>
    <connection from="a" to="b" fromLane="1" toLane="2" via=":J_0_1"/>
    <connection from=":J_0" to="b" fromLane="0" toLane="1"/>
    <connection from=":J_0" to="b" fromLane="1" toLane="2"/>
</net>
"""


def _folder(path: Path, rows: list[tuple], *, noise: float = 0.0, seed: int = 7) -> Path:
    """A simulate output folder with FCD ``rows`` = (time, id, x, y, type, lane)."""
    path.mkdir(parents=True, exist_ok=True)
    (path / "network.net.xml").write_text(NET)
    columns = list(zip(*rows, strict=True))
    table = pa.table(
        {
            "time": pa.array(columns[0], pa.float64()),
            "id": pa.array(columns[1], pa.string()),
            "x": pa.array(columns[2], pa.float64()),
            "y": pa.array(columns[3], pa.float64()),
            "type": pa.array(columns[4], pa.string()),
            "lane": pa.array(columns[5], pa.string()),
        }
    )
    pq.write_table(table, path / "fcd.parquet")
    info = {
        "format": "sammp-ext-sumo/1",
        "config": {"scenario": "merge", "seed": seed, "warmup_s": 5.0},
        "hz": 10,
        "files": {"net": "network.net.xml", "fcd": "fcd.parquet"},
        "scenario": {"reference_lane": 2},
        "vehicle_types": {
            "car": {"vehicle_class": "car", "length": 4.0, "width": 1.5},
            "truck": {"vehicle_class": "truck", "length": 15.0, "width": 2.5},
        },
        "position_noise": {"std_m": noise, "correlation_s": 0.2, "seed": seed},
    }
    (path / "simulation.json").write_text(json.dumps(info))
    return path


# SUMO writes time-major: f.1 and e.9 appear at 5.0 s (frame 0), f.0 at 5.1 s.
ROWS = [
    (5.0, "f.1", 1.85, 10.0, "car", "a_1"),
    (5.0, "e.9", 5.55, 20.0, "car", "a_0"),
    (5.1, "f.1", 1.85, 11.0, "car", "a_1"),
    (5.1, "e.9", 5.55, 21.0, "car", "a_0"),
    (5.1, "f.0", 5.55, 101.0, "truck", ":J_0_0"),
    (5.2, "f.0", 5.55, 103.0, "truck", "b_1"),
    (5.2, "e.9", 4.0, 22.0, "car", "a_0"),
]


def test_columns_are_hand_computed(tmp_path: Path) -> None:
    (rec,) = read_sumo(_folder(tmp_path / "s", ROWS))
    assert rec.tracks.schema.equals(TRACKS_SCHEMA)
    assert rec.name == "sumo-merge-seed7" and rec.hz == 10.0
    t = rec.tracks.to_pydict()
    # ids by first frame, ties by SUMO id: e.9 = 1, f.1 = 2 (both frame 0), f.0 = 3.
    assert t["vehicle_id"] == [1, 1, 1, 2, 2, 3, 3]
    assert t["frame"] == [0, 1, 2, 0, 1, 1, 2]  # time * 10 - 50 warm-up frames
    assert t["t"] == pytest.approx([0.0, 0.1, 0.2, 0.0, 0.1, 0.1, 0.2])
    assert t["x"] == [5.55, 5.55, 4.0, 1.85, 1.85, 5.55, 5.55]
    assert t["y"] == [20.0, 21.0, 22.0, 10.0, 11.0, 101.0, 103.0]
    assert t["lane_id"] == [2, 2, 2, 1, 1, 2, 2]  # the internal lane :J_0_0 keeps a_0's id
    assert t["vehicle_class"] == ["car"] * 5 + ["truck"] * 2
    assert t["length"] == [4.0] * 5 + [15.0] * 2
    assert t["width"] == [1.5] * 5 + [2.5] * 2
    assert rec.reference_line is not None and rec.reference_line.lane_id == 2
    assert rec.reference_line.name == "a_0+:J_0_0+b_1"
    assert rec.reference_line.length == pytest.approx(200.0)
    assert [c.lane_id for c in rec.centerlines] == [1, 2, 3]
    assert {p.name for p in rec.sources} == {"simulation.json", "fcd.parquet", "network.net.xml"}


def _straight_rows(vehicles: int, frames: int) -> list[tuple]:
    return [
        (5.0 + (v + f) / 10, f"v{v}", 1.85, float(f), "car", "a_1")
        for f in range(frames)
        for v in range(vehicles)
    ]


@pytest.mark.slow
def test_position_noise_has_the_configured_std(tmp_path: Path) -> None:
    rows = _straight_rows(60, 300)

    def tracks(folder: Path) -> pa.Table:
        (rec,) = read_sumo(folder)
        return rec.tracks

    clean = tracks(_folder(tmp_path / "clean", rows))
    noisy = tracks(_folder(tmp_path / "noisy", rows, noise=0.4))
    again = tracks(_folder(tmp_path / "again", rows, noise=0.4))
    other = tracks(_folder(tmp_path / "other", rows, noise=0.4, seed=8))
    dx = noisy["x"].to_numpy() - clean["x"].to_numpy()
    dy = noisy["y"].to_numpy() - clean["y"].to_numpy()
    assert dx.std() == pytest.approx(0.4, rel=0.05) and dy.std() == pytest.approx(0.4, rel=0.05)
    assert_same_table(noisy, again)  # deterministic for the seed
    assert not noisy["x"].equals(other["x"])
    # Only positions are noisy; lanes come from the true positions.
    assert noisy["lane_id"].equals(clean["lane_id"]) and noisy["frame"].equals(clean["frame"])


def test_errors_name_the_file_and_the_value(tmp_path: Path) -> None:
    with pytest.raises(DataError, match=r"no simulation\.json"):
        read_sumo(tmp_path)
    folder = _folder(tmp_path / "bad", [*ROWS, (5.3, "f.0", 5.0, 105.0, "truck", "zz_0")])
    with pytest.raises(DataError, match=r"fcd\.parquet: column 'lane' has value 'zz_0'"):
        list(read_sumo(folder))
    folder = _folder(tmp_path / "bad2", [*ROWS, (5.3, "f.0", 5.0, 105.0, "bus", "b_1")])
    with pytest.raises(DataError, match=r"column 'type' has value 'bus'"):
        list(read_sumo(folder))
    info = json.loads((folder / "simulation.json").read_text())
    del info["hz"]
    (folder / "simulation.json").write_text(json.dumps(info))
    with pytest.raises(DataError, match=r"simulation\.json: missing key 'hz'"):
        list(read_sumo(folder))


def test_steps_without_vehicles_are_skipped_but_an_empty_value_is_an_error(tmp_path: Path) -> None:
    """SUMO writes a step before the first vehicle (a zero warm-up) as a row of its time alone."""
    empty_steps = [(t, None, None, None, None, None) for t in (0.0, 0.1)]
    plain = list(read_sumo(_folder(tmp_path / "plain", ROWS)))
    early = list(read_sumo(_folder(tmp_path / "early", [*empty_steps, *ROWS])))
    assert [r.name for r in early] == [r.name for r in plain]
    for a, b in zip(early, plain, strict=True):
        assert_same_table(a.tracks, b.tracks)
    half = [(5.3, None, 5.0, 105.0, "car", "a_1")]  # a vehicle's row without its id
    folder = _folder(tmp_path / "half", [*ROWS, *half])
    with pytest.raises(DataError, match=r"fcd\.parquet: row \d+: column 'id' is empty"):
        list(read_sumo(folder))
