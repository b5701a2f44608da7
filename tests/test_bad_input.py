"""Bad input to the source readers: each a DataError naming the file, the line (of a text
file) or row, or the column, and what was expected. Unsorted rows and gaps inside a track
are not errors."""

from __future__ import annotations

import random
import re
from pathlib import Path

import h5py
import numpy as np
import pytest
import scipy.io
from source_tables import assert_same_table

from sammp_ext.data.sources.deo_mat import read_deo_mat
from sammp_ext.data.sources.ngsim import read_ngsim
from sammp_ext.data.sources.tracks import read_tracks_file
from sammp_ext.errors import DataError

PNG = b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\x00\x00\x00\x01\x00\x00\x00\x01\x08\x06\x00\x00\x00"
JSON = '{"vehicles": [{"id": 1, "x": 2.5}]}\n'
CSV_HEADER = (
    "Vehicle_ID,Frame_ID,Total_Frames,Global_Time,Local_X,Local_Y,Global_X,Global_Y,v_Length,"
    "v_Width,v_Class,v_Vel,v_Acc,Lane_ID,O_Zone,D_Zone,Int_ID,Section_ID,Direction,Movement,"
    "Preceding,Following,Space_Headway,Time_Headway,Location"
)


def raw(vid: int, frame: int, x: str = "10.000", y: str = "200.000") -> str:
    """An NGSIM raw line (18 columns); x and y given as text, to make them bad."""
    return (
        f"  {vid:4d}  {frame:5d}   300  1113433136100   {x:>9}  {y:>9}  6042842.0  2133153.0"
        "  14.0   6.0   2  30.00   0.00   2     0     0   0.00   0.00"
    )


def write(path: Path, text: str | bytes) -> Path:
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    return path


def raises(fragments: list[str], fn, *args, **kwargs) -> str:
    """Call ``fn``, expect a DataError whose message holds every fragment (literally)."""
    with pytest.raises(DataError) as info:
        fn(*args, **kwargs)
    message = str(info.value)
    for fragment in fragments:
        assert fragment in message, f"{fragment!r} not in {message!r}"
    return message


def ngsim(path: Path) -> None:
    list(read_ngsim(path, progress=False))


def tracks(path: Path) -> None:
    list(read_tracks_file(path, hz=10.0))


def deo(path: Path) -> None:
    list(read_deo_mat(path, progress=False))


# NGSIM raw text ------------------------------------------------------------------------------


def test_ngsim_raw_row_with_a_missing_column(tmp_path: Path) -> None:
    lines = [raw(1, 1), raw(1, 2).rsplit(maxsplit=1)[0], raw(1, 3)]
    path = write(tmp_path / "ngsim.txt", "\n".join(lines))
    raises([str(path), "line 2 has 17 columns, expected 18"], ngsim, path)


def test_ngsim_raw_row_with_an_extra_column(tmp_path: Path) -> None:
    lines = [raw(1, 1), raw(1, 2), raw(1, 3) + "  7", raw(1, 4)]
    path = write(tmp_path / "ngsim.txt", "\n".join(lines))
    raises([str(path), "line 3 has 19 columns, expected 18"], ngsim, path)


def test_ngsim_raw_non_numeric_value(tmp_path: Path) -> None:
    path = write(tmp_path / "ngsim.txt", "\n".join([raw(1, 1), raw(1, 2, y="2O1.5"), raw(1, 3)]))
    raises([str(path), "line 2, column 6 ('Local_Y'): '2O1.5' is not a number"], ngsim, path)


def test_ngsim_raw_nan(tmp_path: Path) -> None:
    lines = [raw(1, f) for f in range(1, 6)]
    lines[3] = raw(1, 4, x="NaN")
    path = write(tmp_path / "ngsim.txt", "\n".join(lines))
    raises([str(path), "line 4, column 'Local_X': nan, expected a finite number"], ngsim, path)


def test_ngsim_raw_fractional_vehicle_id(tmp_path: Path) -> None:
    path = write(
        tmp_path / "ngsim.txt", raw(1, 1) + "\n" + raw(1, 2).replace("   1  ", " 1.5  ", 1)
    )
    raises([str(path), "line 2, column 'Vehicle_ID': 1.5, expected an integer"], ngsim, path)


def test_ngsim_raw_conflicting_duplicate(tmp_path: Path) -> None:
    lines = [raw(1, 4), raw(1, 5), raw(2, 5), raw(1, 5, x="11.000")]
    path = write(tmp_path / "ngsim.txt", "\n".join(lines))
    raises(
        [str(path), "lines 2 and 4", "vehicle 1 at frame 5", "differ in 'x'", "expected one row"],
        ngsim,
        path,
    )


def test_ngsim_raw_exact_duplicate_is_dropped(tmp_path: Path) -> None:
    path = write(tmp_path / "ngsim.txt", "\n".join([raw(1, 4), raw(1, 5), raw(1, 5)]))
    (rec,) = read_ngsim(path, progress=False)
    assert rec.num_rows == 2


@pytest.mark.parametrize("content", ["", "\n\n  \n"], ids=["empty", "blank"])
def test_ngsim_empty_file(tmp_path: Path, content: str) -> None:
    path = write(tmp_path / "ngsim.txt", content)
    raises([str(path), "the file is empty; expected NGSIM raw trajectory data"], ngsim, path)


def test_ngsim_given_a_png(tmp_path: Path) -> None:
    path = write(tmp_path / "trajectories-0400-0415.txt", PNG)
    raises([str(path), "binary file", "expected NGSIM raw trajectory data"], ngsim, path)


def test_ngsim_given_json(tmp_path: Path) -> None:
    path = write(tmp_path / "tracks.json.txt", JSON)
    raises([str(path), "line 1 has 5 columns, expected 18", "NGSIM raw trajectory"], ngsim, path)


def test_ngsim_missing_path(tmp_path: Path) -> None:
    raises([str(tmp_path / "nope.txt"), "no such file"], ngsim, tmp_path / "nope.txt")


# NGSIM CSV export --------------------------------------------------------------------------


def export_row(local_x: str = "10.0", location: str = "i-80") -> str:
    cells = ["1", "5", "300", "1113433136100", local_x, "200.0", "6042842.0", "2133153.0"]
    cells += ["14.0", "6.0", "2", "30.0", "0.0", "2", "", "", "", "", "", "", "0", "0", "0", "0"]
    return ",".join([*cells, location])


def test_ngsim_csv_missing_column(tmp_path: Path) -> None:
    header = CSV_HEADER.replace("Local_Y,", "")
    row = export_row().replace(",200.0", "", 1)
    path = write(tmp_path / "export.csv", f"{header}\n{row}\n")
    raises([str(path), "missing column(s) 'Local_Y'", "the header has 'Vehicle_ID'"], ngsim, path)


def test_ngsim_csv_non_numeric(tmp_path: Path) -> None:
    path = write(tmp_path / "export.csv", f"{CSV_HEADER}\n{export_row()}\n{export_row('ten')}\n")
    raises([str(path), "line 3, column 'Local_X': 'ten' is not a number"], ngsim, path)


def test_ngsim_csv_empty_cell(tmp_path: Path) -> None:
    path = write(tmp_path / "export.csv", f"{CSV_HEADER}\n{export_row('')}\n")
    raises([str(path), "line 2, column 'Local_X': empty, expected a number"], ngsim, path)


def test_ngsim_csv_short_row(tmp_path: Path) -> None:
    short = export_row().rsplit(",", 1)[0]
    path = write(tmp_path / "export.csv", f"{CSV_HEADER}\n{export_row()}\n{short}\n")
    raises([str(path), "line 3 has 24 fields, expected 25"], ngsim, path)


def test_ngsim_csv_nan(tmp_path: Path) -> None:
    path = write(tmp_path / "export.csv", f"{CSV_HEADER}\n{export_row('nan')}\n")
    raises([str(path), "line 2, column 'Local_X': nan, expected a finite number"], ngsim, path)


# generic tracks ------------------------------------------------------------------------------


def test_tracks_missing_column(tmp_path: Path) -> None:
    path = write(tmp_path / "t.csv", "frame,vehicle_id,x\n1,1,0\n")
    raises([str(path), "missing column(s) 'y'", "the header has 'frame'"], tracks, path)


def test_tracks_unexpected_column(tmp_path: Path) -> None:
    path = write(tmp_path / "t.csv", "frame,vehicle_id,x,y,speed\n1,1,0,0,3\n")
    raises([str(path), "unexpected column 'speed'", "expected columns frame"], tracks, path)


def test_tracks_non_numeric(tmp_path: Path) -> None:
    path = write(tmp_path / "t.csv", "frame,vehicle_id,x,y\n1,1,0,0\n2,1,1..5,0\n")
    raises([str(path), "line 3, column 'x': '1..5' is not a number"], tracks, path)


def test_tracks_nan(tmp_path: Path) -> None:
    path = write(tmp_path / "t.csv", "frame,vehicle_id,x,y\n1,1,0,0\n2,1,NaN,0\n")
    raises([str(path), "line 3, column 'x': nan, expected a finite number"], tracks, path)


def test_tracks_fractional_frame(tmp_path: Path) -> None:
    path = write(tmp_path / "t.csv", "frame,vehicle_id,x,y\n1,1,0,0\n2.5,1,1,0\n")
    raises([str(path), "line 3, column 'frame': 2.5, expected an integer"], tracks, path)


def test_tracks_conflicting_duplicate(tmp_path: Path) -> None:
    path = write(tmp_path / "t.csv", "frame,vehicle_id,x,y\n1,1,0,0\n2,1,1,0\n1,1,0,0.5\n")
    raises(
        [str(path), "lines 2 and 4", "vehicle 1 at frame 1", "differ in 'y'", "expected one row"],
        tracks,
        path,
    )


def test_tracks_bad_vehicle_class(tmp_path: Path) -> None:
    path = write(tmp_path / "t.csv", "frame,vehicle_id,x,y,vehicle_class\n1,1,0,0,bus\n")
    raises([str(path), "line 2, column 'vehicle_class': 'bus', expected one of car"], tracks, path)


@pytest.mark.parametrize(
    ("content", "fragment"),
    [("", "the file is empty"), ("frame,vehicle_id,x,y\n", "holds no rows")],
)
def test_tracks_empty(tmp_path: Path, content: str, fragment: str) -> None:
    path = write(tmp_path / "t.csv", content)
    raises(
        [str(path), fragment, "expected a tracks file with columns frame, vehicle_id"], tracks, path
    )


def test_tracks_given_json(tmp_path: Path) -> None:
    path = write(tmp_path / "t.json", JSON)
    raises([str(path), "unknown file type '.json'", "expected a .csv or .parquet"], tracks, path)


def test_tracks_given_a_png(tmp_path: Path) -> None:
    path = write(tmp_path / "t.csv", PNG)
    raises([str(path), "binary file", "expected a tracks file"], tracks, path)
    path = write(tmp_path / "t.parquet", PNG)
    raises([str(path), "not a readable parquet file"], tracks, path)


def test_tracks_short_row(tmp_path: Path) -> None:
    path = write(tmp_path / "t.csv", "frame,vehicle_id,x,y\n1,1,0,0\n2,1,0\n")
    raises([str(path), "line 3 has 3 fields, expected 4"], tracks, path)


# Deo & Trivedi .mat ------------------------------------------------------------------------


def test_mat_without_traj_v5(tmp_path: Path) -> None:
    path = tmp_path / "TrainSet.mat"
    cells = np.empty((6, 1), dtype=object)
    cells[:, 0] = [np.zeros((0, 0))] * 6
    scipy.io.savemat(path, {"tracks": cells, "other": np.ones(3)})
    raises([str(path), "no variable 'traj'", "'other'", "expected Deo & Trivedi's traj"], deo, path)


def test_mat_without_traj_v73(tmp_path: Path) -> None:
    path = tmp_path / "ValSet.mat"
    with h5py.File(path, "w", userblock_size=512) as f:
        f.create_dataset("other", data=np.ones((3, 2)))
    raises([str(path), "no variable 'traj'", "'other'"], deo, path)


@pytest.mark.parametrize("content", [b"", PNG], ids=["empty", "png"])
def test_mat_not_a_mat_file(tmp_path: Path, content: bytes) -> None:
    path = write(tmp_path / "TestSet.mat", content)
    raises([str(path), "not a MATLAB .mat file"], deo, path)


def test_mat_nan_in_traj(tmp_path: Path) -> None:
    traj = np.ones((3, 47))
    traj[:, 2] = [1, 2, 3]
    traj[1, 3] = np.nan
    path = tmp_path / "TrainSet.mat"
    scipy.io.savemat(path, {"traj": traj})
    raises([str(path), "(traj): row 2, column 'local x': nan, expected a finite number"], deo, path)


def test_mat_traj_too_narrow(tmp_path: Path) -> None:
    path = tmp_path / "TrainSet.mat"
    scipy.io.savemat(path, {"traj": np.ones((3, 5))})
    raises([str(path), "traj has shape (3, 5), expected N x 47"], deo, path)


def test_mat_conflicting_duplicate_in_traj(tmp_path: Path) -> None:
    traj = np.ones((3, 47))
    traj[:, 2] = [1, 2, 1]
    traj[2, 4] = 5.0  # row 3 repeats row 1's (dataset, vehicle, frame) with another y
    path = tmp_path / "TrainSet.mat"
    scipy.io.savemat(path, {"traj": traj})
    raises([str(path), "rows 1 and 3", "differ in 'y'"], deo, path)


# not errors ----------------------------------------------------------------------------------


def test_unsorted_rows_are_sorted(tmp_path: Path) -> None:
    rows = [f"{f},{v},{f * 0.5 + v},{f * 2.0}" for v in (3, 1, 2) for f in range(1, 30)]
    write(tmp_path / "a.csv", "frame,vehicle_id,x,y\n" + "\n".join(rows) + "\n")
    random.Random(0).shuffle(rows)
    write(tmp_path / "b.csv", "frame,vehicle_id,x,y\n" + "\n".join(rows) + "\n")
    (a,) = read_tracks_file(tmp_path / "a.csv")
    (b,) = read_tracks_file(tmp_path / "b.csv")
    assert_same_table(a.tracks.drop_columns(["recording"]), b.tracks.drop_columns(["recording"]))
    key = list(zip(a.tracks["vehicle_id"].to_pylist(), a.tracks["frame"].to_pylist(), strict=True))
    assert key == sorted(key)


def test_gap_inside_a_track_is_kept(tmp_path: Path) -> None:
    frames = [1, 2, 3, 7, 8]
    lines = [raw(4, f, y=f"{f * 3.0:.3f}") for f in frames]
    (rec,) = read_ngsim(write(tmp_path / "ngsim.txt", "\n".join(lines)), progress=False)
    assert rec.tracks["frame"].to_pylist() == frames
    assert rec.tracks["y"].to_pylist() == [f * 3.0 * 0.3048 for f in frames]


def test_error_messages_name_the_file_first(tmp_path: Path) -> None:
    """Every reader's message starts with the file (the CLI prints it as is)."""
    path = write(tmp_path / "t.csv", "frame,vehicle_id,x,y,speed\n")
    message = raises([], tracks, path)
    assert re.match(re.escape(str(path)) + ": ", message)
