"""NGSIM reader: the real sample, synthetic raw files and CSV exports, lanes, the writer."""

from __future__ import annotations

import math
import random
from datetime import datetime
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np
import pyarrow as pa
import pytest
from source_tables import assert_same_table

from sammp_ext.data.schema import TRACKS_SCHEMA, make_tracks_table
from sammp_ext.data.sources import SOURCES, read_source
from sammp_ext.data.sources.ngsim import DEO_NAMES, read_ngsim, write_ngsim_raw
from sammp_ext.errors import ConfigError, DataError

FT = 0.3048
SAMPLE = "ngsim/raw-sample/i80-0515-0530-first100rows.txt"
CSV_HEADER = (
    "Vehicle_ID,Frame_ID,Total_Frames,Global_Time,Local_X,Local_Y,Global_X,Global_Y,v_length,"
    "v_Width,v_Class,v_Vel,v_Acc,Lane_ID,O_Zone,D_Zone,Int_ID,Section_ID,Direction,Movement,"
    "Preceding,Following,Space_Headway,Time_Headway,Location"
)


def raw_line(
    vid: int,
    frame: int,
    x_ft: float,
    y_ft: float,
    lane: int,
    *,
    cls: int = 2,
    gx: float | None = None,
    gy: float | None = None,
    gtime: int = 0,
) -> str:
    """One NGSIM raw line, with NGSIM's ragged multiple-space layout."""
    gx = x_ft if gx is None else gx
    gy = y_ft if gy is None else gy
    return (
        f"{vid:5d} {frame:5d}  500  {gtime:13d}  {x_ft:9.3f} {y_ft:10.3f}  {gx:12.3f} "
        f"{gy:12.3f}  14.5  6.0   {cls}  30.00   0.00  {lane:2d}     0     0   0.00      0.00 "
    )


def write_lines(path: Path, lines: list[str]) -> Path:
    path.write_text("\n".join(lines) + "\n")
    return path


def sample_tokens(shared_data: Path) -> list[list[str]]:
    return [line.split() for line in (shared_data / SAMPLE).read_text().splitlines() if line]


def test_real_sample_parses_into_the_canonical_table(shared_data: Path) -> None:
    (rec,) = read_ngsim(shared_data / SAMPLE, progress=False)
    t = rec.tracks
    tokens = sample_tokens(shared_data)
    assert rec.name == "i80-0515"
    assert rec.hz == 10.0
    assert t.schema.equals(TRACKS_SCHEMA)
    assert t.num_rows == 100
    assert set(t["vehicle_id"].to_pylist()) == {3}
    assert t["frame"].to_pylist() == list(range(613, 713))
    assert set(t["lane_id"].to_pylist()) == {3}
    assert t["x"].to_pylist() == [float(r[4]) * 0.3048 for r in tokens]
    assert t["y"].to_pylist() == [float(r[5]) * 0.3048 for r in tokens]
    assert t["t"].to_pylist() == [f / 10 for f in range(613, 713)]
    assert set(t["vehicle_class"].to_pylist()) == {"car"}
    assert t["length"].to_pylist()[0] == pytest.approx(12.8 * FT, rel=1e-6)
    assert t["width"].to_pylist()[0] == pytest.approx(6.8 * FT, rel=1e-6)
    assert rec.sources == (shared_data / SAMPLE,)


def test_real_sample_lanes_land_on_their_lane(shared_data: Path) -> None:
    """With the CAD drawings, the vehicle in lane 3 drives within a metre of centerline 3,
    and lanes 1..6 lie left to right (about one lane width apart) at its position."""
    lanes_dir = shared_data / "ngsim" / "lanes"
    (rec,) = read_ngsim(shared_data / SAMPLE, lanes_dir=lanes_dir, progress=False)
    assert rec.sources == (shared_data / SAMPLE, lanes_dir / "centerlines80.txt")
    by_lane = {c.lane_id: c for c in rec.centerlines}
    assert set(by_lane) == {1, 2, 3, 4, 5, 6, 7, 8}
    assert by_lane[7].name == "onramp" and by_lane[8].name == "offramp"
    xy = np.column_stack([rec.tracks["x"].to_numpy(), rec.tracks["y"].to_numpy()])
    _, d3 = by_lane[3].project(xy, search_m=50.0)
    assert np.all(np.abs(d3) < 1.0)
    offsets = [float(np.median(by_lane[k].project(xy, search_m=50.0)[1])) for k in range(1, 7)]
    gaps = np.diff(offsets)
    assert np.all((gaps > 3.0) & (gaps < 4.5))  # d > 0 left of the line: lanes go rightwards


def test_lanes_placed_by_the_fitted_global_to_local_transform(tmp_path: Path) -> None:
    """Global = R(30 deg) local + t (feet): CAD lines given in global come back in local."""
    angle, shift = math.radians(30.0), np.array([6_000_000.0, 2_000_000.0])
    rot = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    rng = np.random.default_rng(1)
    local = np.column_stack([rng.uniform(0, 60, 50), rng.uniform(0, 1500, 50)])
    world = local @ rot.T + shift
    lines = [
        raw_line(1 + i // 10, 1 + i % 10, *local[i], 7, gx=world[i, 0], gy=world[i, 1])
        for i in range(50)
    ]
    write_lines(tmp_path / "trajectories-0750am-0805am.txt", lines)
    lane_local = {
        "centerline1": [(6.0, 0.0), (6.0, 1500.0)],
        "auxilliary": [(66.0, 0.0), (66.0, 900.0)],
    }
    text = ["CENTERLINES", str(len(lane_local))]
    for name, pts in lane_local.items():
        text += ["CENTERLINE", name, str(len(pts))]
        text += [f"{gx:.6f} {gy:.6f}" for gx, gy in np.array(pts) @ rot.T + shift]
    lanes_dir = tmp_path / "lanes"
    lanes_dir.mkdir()
    (lanes_dir / "centerlines101.txt").write_text("\n".join(text) + "\n")
    (rec,) = read_ngsim(tmp_path, lanes_dir=lanes_dir, progress=False)
    assert rec.name == "us101-0750"
    got = {c.name: c for c in rec.centerlines}
    for name, pts in lane_local.items():
        # 3-decimal feet in the raw file bound the fit's accuracy
        np.testing.assert_allclose(got[name].points, np.array(pts) * FT, atol=2e-3)
    assert got["centerline1"].lane_id == 1
    assert got["auxilliary"].lane_id == 6
    assert set(rec.tracks["lane_id"].to_pylist()) == {6}  # lane 7 merged (Deo's protocol)


def test_lanes_need_a_known_road(tmp_path: Path, shared_data: Path) -> None:
    path = write_lines(tmp_path / "mystery.txt", [raw_line(1, 1, 1.0, 2.0, 1)])
    with pytest.raises(DataError, match=r"mystery\.txt.*road='us-101'"):
        list(read_ngsim(path, lanes_dir=shared_data / "ngsim" / "lanes", progress=False))


def test_folder_of_six_raw_files_in_deo_order(tmp_path: Path) -> None:
    files = {
        "TRAJECTORIES-0750AM-0805AM.TXT": "us101-0750",
        "trajectories-0805am-0820am.txt": "us101-0805",
        "trajectories-0820am-0835am.txt": "us101-0820",
        "trajectories-0400-0415.txt": "i80-0400",
        "i80-1700-1715.txt": "i80-0500",  # the 24-hour name Deo's preprocessing uses
        "i80-0515-0530-first100rows.txt": "i80-0515",
        "my-tracker-run.txt": "my-tracker-run",
    }
    # written in an order unlike Deo's; each file's vehicle id says which file it is
    for k, name in enumerate(sorted(files, reverse=True)):
        write_lines(tmp_path / name, [raw_line(k + 1, f, 10.0, f * 3.0, 8) for f in (1, 2)])
    recordings = list(read_ngsim(tmp_path, progress=False))
    assert [r.name for r in recordings] == [*DEO_NAMES, "my-tracker-run"]
    for rec in recordings:
        (path,) = rec.sources
        assert files[path.name] == rec.name
        lane = rec.tracks["lane_id"].to_pylist()
        assert lane == ([6, 6] if rec.name.startswith("us101") else [8, 8])
    (kept,) = read_ngsim(
        tmp_path / "trajectories-0805am-0820am.txt", merge_us101_aux_lanes=False, progress=False
    )
    assert kept.tracks["lane_id"].to_pylist() == [8, 8]


def test_unknown_name_takes_the_road_option(tmp_path: Path) -> None:
    path = write_lines(tmp_path / "x.txt", [raw_line(1, 1, 1.0, 2.0, 7)])
    (plain,) = read_ngsim(path, progress=False)
    assert plain.tracks["lane_id"].to_pylist() == [7]
    (merged,) = read_ngsim(path, road="us-101", progress=False)
    assert merged.name == "x" and merged.tracks["lane_id"].to_pylist() == [6]


def _pacific_ms(year: int, month: int, day: int, hh: int, mm: int, ss: float) -> int:
    when = datetime(year, month, day, hh, mm, int(ss), tzinfo=ZoneInfo("America/Los_Angeles"))
    return round((when.timestamp() + ss % 1) * 1000)


def test_csv_export_split_by_location_and_period(tmp_path: Path, shared_data: Path) -> None:
    """The sample's rows (frame 0 at 17:12:44.9 PDT) three times: as I-80 17:15, shifted to
    16:57:44.9 (-> the 17:00 recording), and as US-101 at 07:49:30 (-> 07:50); plus rows of
    Peachtree, which are dropped. Vehicle ids repeat across periods, as in the export."""
    tokens = sample_tokens(shared_data)
    origin = int(tokens[0][3]) - 100 * int(tokens[0][1])
    assert origin == _pacific_ms(2005, 4, 13, 17, 12, 44.9)
    us101 = _pacific_ms(2005, 6, 15, 7, 49, 30.0)
    lines = [CSV_HEADER]
    for shift, location, lane in (
        (0, "i-80", None),
        (-15 * 60_000, "i-80", None),
        (us101 - origin, "us-101", "7"),
        (0, "peachtree", None),
    ):
        for r in tokens:
            row = [*r[:14], "", "", "", "", "", "", *r[14:], location]
            row[3] = str(int(r[3]) + shift)
            if lane is not None:
                row[13] = lane
            lines.append(",".join(row))
    path = write_lines(tmp_path / "export.csv", lines)
    recordings = read_source("ngsim", path, progress=False)
    assert [r.name for r in recordings] == ["us101-0750", "i80-0500", "i80-0515"]
    for rec in recordings:
        assert rec.num_rows == 100
        assert rec.tracks["x"].to_pylist() == [float(r[4]) * FT for r in tokens]
    assert set(recordings[0].tracks["lane_id"].to_pylist()) == {6}
    assert set(recordings[2].tracks["lane_id"].to_pylist()) == {3}


def test_csv_export_with_a_utf8_byte_order_mark(tmp_path: Path, shared_data: Path) -> None:
    """Spreadsheets save CSV with a BOM; the export must still be read as one."""
    tokens = sample_tokens(shared_data)
    lines = [CSV_HEADER] + [",".join([*r[:14], *[""] * 6, *r[14:], "i-80"]) for r in tokens]
    plain = write_lines(tmp_path / "plain.csv", lines)
    marked = tmp_path / "marked.csv"
    marked.write_bytes(b"\xef\xbb\xbf" + plain.read_bytes())
    (want,) = read_ngsim(plain, progress=False)
    (got,) = read_ngsim(marked, progress=False)
    assert got.name == want.name
    assert_same_table(got.tracks, want.tracks)  # NaN equals NaN (heading)


def test_csv_export_with_no_highway_rows(tmp_path: Path) -> None:
    path = write_lines(
        tmp_path / "export.csv",
        [CSV_HEADER, ",".join(["1", "1", *["0"] * 12, *[""] * 6, *["0"] * 4, "lankershim"])],
    )
    with pytest.raises(DataError, match=r"export\.csv: no rows .*'lankershim'"):
        list(read_ngsim(path, progress=False))


def test_a_folder_with_an_export_comes_in_deo_order(tmp_path: Path) -> None:
    """Recordings come in Deo's order whichever file holds them: the export's us101-0750
    first, then the raw i80-0400, then the unknown raw file, though the files' names sort
    otherwise (aaa, export, i80-0400)."""
    start = _pacific_ms(2005, 6, 15, 7, 50, 0.0)
    rows = []
    for frame in (1, 2):
        tokens = raw_line(1, frame, 10.0, frame * 3.0, 2, gtime=start + 100 * frame).split()
        rows.append(",".join([*tokens[:14], *[""] * 6, *tokens[14:], "us-101"]))
    write_lines(tmp_path / "export.csv", [CSV_HEADER, *rows])
    write_lines(tmp_path / "aaa.txt", [raw_line(2, 1, 1.0, 2.0, 1)])
    write_lines(tmp_path / "i80-0400.txt", [raw_line(3, 1, 1.0, 2.0, 1)])
    recordings = list(read_ngsim(tmp_path, progress=False))
    assert [r.name for r in recordings] == ["us101-0750", "i80-0400", "aaa"]
    assert [r.tracks["vehicle_id"][0].as_py() for r in recordings] == [1, 3, 2]


def test_arguments_at_the_call_files_as_asked_for(tmp_path: Path) -> None:
    """The reader is an iterator: the road and the path are checked when it is called, a
    raw file is read when its recording is asked for (so a bad later file fails there)."""
    with pytest.raises(DataError, match=r"road 'a1'"):
        read_ngsim(tmp_path, road="a1")
    with pytest.raises(DataError, match=r"none\.txt: no such file"):
        read_ngsim(tmp_path / "none.txt")
    write_lines(tmp_path / "trajectories-0400-0415.txt", [raw_line(1, 1, 1.0, 2.0, 1)])
    write_lines(tmp_path / "trajectories-0500-0515.txt", [raw_line(1, 1, 1.0, 2.0, 1) + " 7"])
    recordings = read_ngsim(tmp_path, progress=False)
    assert next(recordings).name == "i80-0400"
    with pytest.raises(DataError, match=r"trajectories-0500-0515\.txt: line 1 has 19 columns"):
        next(recordings)


def test_same_recording_twice_in_a_folder(tmp_path: Path) -> None:
    write_lines(tmp_path / "trajectories-0400-0415.txt", [raw_line(1, 1, 1.0, 2.0, 1)])
    write_lines(tmp_path / "i80-0400.txt", [raw_line(1, 1, 1.0, 2.0, 1)])
    with pytest.raises(DataError, match=r"recording 'i80-0400' is also in"):
        list(read_ngsim(tmp_path, progress=False))


def _synthetic_table() -> pa.Table:
    rng = np.random.default_rng(0)
    vid = np.repeat([4, 9, 12], [30, 1, 20])
    frame = np.concatenate([np.arange(100, 130), [5], np.arange(1, 21)])
    lane = np.concatenate([np.full(30, 2), [-1], np.full(20, 5)])
    cls = np.array(["car"] * 30 + ["unknown"] + ["truck"] * 20, dtype=object)
    return make_tracks_table(
        source="synthetic",
        recording="i80-0400",
        vehicle_id=vid,
        frame=frame,
        hz=10.0,
        x=rng.uniform(0, 20, len(vid)),
        y=rng.uniform(0, 500, len(vid)),
        lane_id=lane,
        length=np.full(len(vid), 4.572),  # 15 ft
        width=np.full(len(vid), np.nan),
        vehicle_class=cls,
    )


def test_write_then_read_round_trip(tmp_path: Path) -> None:
    table = _synthetic_table()
    path = write_ngsim_raw(table, tmp_path / "trajectories-0400-0415.txt")
    (rec,) = read_ngsim(path, progress=False)
    got = rec.tracks
    for name in ("recording", "vehicle_id", "frame", "t", "lane_id", "vehicle_class"):
        assert got[name].to_pylist() == table[name].to_pylist(), name
    for name in ("x", "y"):  # 3 decimals in feet
        np.testing.assert_allclose(got[name].to_numpy(), table[name].to_numpy(), atol=0.0005 * FT)
    np.testing.assert_allclose(got["length"].to_numpy(), 4.572, rtol=1e-6)
    assert np.isnan(got["width"].to_numpy()).all()  # unknown written 0, read back unknown


def test_written_columns(tmp_path: Path) -> None:
    """Hand case: 1 m per frame along y at 10 Hz is 10 m/s = 32.81 ft/s; 3 rows."""
    table = make_tracks_table(
        source="hand",
        recording="r",
        vehicle_id=np.array([7, 7, 7]),
        frame=np.array([1, 2, 3]),
        hz=10.0,
        x=np.zeros(3),
        y=np.array([0.0, 1.0, 2.0]),
    )
    path = write_ngsim_raw(table, tmp_path / "r.txt")
    rows = [line.split() for line in path.read_text().splitlines()]
    assert [len(r) for r in rows] == [18, 18, 18]
    assert [r[2] for r in rows] == ["3", "3", "3"]  # Total_Frames
    assert [int(r[3]) for r in rows] == [100, 200, 300]  # Global_Time = t in ms
    assert [float(r[11]) for r in rows] == [round(1.0 / FT * 10, 2)] * 3  # v_Vel
    assert [float(r[12]) for r in rows] == [0.0] * 3  # v_Acc
    assert [float(r[5]) for r in rows] == [round(y / FT, 3) for y in (0.0, 1.0, 2.0)]
    assert not list(tmp_path.glob(".*tmp"))  # the temporary file was renamed


def test_writer_refuses_other_rates_and_several_recordings(tmp_path: Path) -> None:
    table = _synthetic_table()
    other = table.set_column(0, TRACKS_SCHEMA.field("recording"), pa.array(["b"] * len(table)))
    twice = pa.concat_tables([table, other])
    with pytest.raises(DataError, match="holds recordings"):
        write_ngsim_raw(twice, tmp_path / "x.txt")
    fast = make_tracks_table(
        source="s",
        recording="r",
        vehicle_id=np.ones(2),
        frame=np.arange(2),
        hz=25.0,
        x=np.zeros(2),
        y=np.zeros(2),
    )
    with pytest.raises(DataError, match="10 Hz"):
        write_ngsim_raw(fast, tmp_path / "x.txt")


def test_shuffled_rows_give_the_same_table(tmp_path: Path) -> None:
    lines = write_ngsim_raw(_synthetic_table(), tmp_path / "a.txt").read_text().splitlines()
    random.Random(3).shuffle(lines)
    write_lines(tmp_path / "b.txt", lines)
    (a,) = read_ngsim(tmp_path / "a.txt", progress=False)
    (b,) = read_ngsim(tmp_path / "b.txt", progress=False)
    assert_same_table(a.tracks.drop_columns(["recording"]), b.tracks.drop_columns(["recording"]))


def test_blocks_and_threads_give_the_same_rows(tmp_path: Path, monkeypatch) -> None:
    """Parsing in many small blocks (line numbers carried across blocks) changes nothing."""
    from sammp_ext.data.sources import _parse

    path = write_ngsim_raw(_synthetic_table(), tmp_path / "a.txt")
    (whole,) = read_ngsim(path, progress=False)
    monkeypatch.setattr(_parse, "BLOCK_BYTES", 200)
    (blocks,) = read_ngsim(path, progress=False)
    assert_same_table(blocks.tracks, whole.tracks)
    lines = path.read_text().splitlines()
    lines[40] += " 1"
    write_lines(path, lines)
    with pytest.raises(DataError, match=r"line 41 has 19 columns, expected 18"):
        list(read_ngsim(path, progress=False))


def test_registry() -> None:
    assert set(SOURCES) == {"ngsim", "deo-mat", "sumo", "tracks", "interaction"}
    with pytest.raises(DataError, match=r"'nope'.*sumo, ngsim, deo-mat, tracks, interaction"):
        read_source("nope", "x")
    with pytest.raises(ConfigError, match=r"'ngsim': unknown option\(s\) hz; it takes lanes_dir"):
        read_source("ngsim", "x", hz=10.0)
