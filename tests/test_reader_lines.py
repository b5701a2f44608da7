"""Every reader of text files names a bad row by its line as an editor numbers it (1-based,
the header and blank lines counted, lines ending at LF, CRLF or, in CSV files, a lone CR),
and a file that starts with a UTF-8 byte-order mark reads as the same file without it.

The oracle is the line the test wrote the bad row on: its index + 1 in the list of lines
written (``source_tables.line_of``). Files are small and synthetic, in each reader's format.
"""

from __future__ import annotations

import json
import random
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from source_tables import BOM, assert_same_table, line_of, write_text_lines
from test_bad_input import CSV_HEADER, raw
from test_source_sumo import ROWS as SUMO_ROWS
from test_source_sumo import _folder as sumo_folder

from sammp_ext.data.schema import Recording
from sammp_ext.data.sources import _parse
from sammp_ext.data.sources._parse import CsvLines
from sammp_ext.data.sources.interaction import (
    COLUMNS,
    official_validation_files,
    read_interaction_file,
)
from sammp_ext.data.sources.ngsim import read_ngsim
from sammp_ext.data.sources.sumo import read_sumo
from sammp_ext.data.sources.tracks import read_tracks_file
from sammp_ext.errors import DataError

ENDINGS = {"lf": "\n", "crlf": "\r\n", "cr": "\r"}


def message_of(read: Callable[[], object]) -> str:
    with pytest.raises(DataError) as info:
        read()
    return str(info.value)


# The one place: CsvLines against lines written one by one --------------------------------


def _random_text(rng: random.Random) -> tuple[bytes, list[int]]:
    """A text of random lines (some empty) with random line ends, and the numbers of its
    non-empty lines, counted as they were written."""
    chunks, filled = [], []
    ending = "\n"
    for number in range(1, rng.randrange(1, 60)):
        text = rng.choice(["", "", "a,b", " ", "1,2,3", "x"])
        choices = ["\n", "\r\n", "\r"]
        if ending == "\r" and not text:
            choices = ["\r\n", "\r"]  # "\r" then "\n" would be one CRLF, not an empty line
        ending = rng.choice(choices)
        chunks.append(text + ending)
        if text:
            filled.append(number)
    if rng.random() < 0.5 and chunks:  # a last line without its end
        chunks[-1] = chunks[-1].rstrip("\r\n") or "z"
        if filled[-1:] != [len(chunks)]:
            filled.append(len(chunks))
    return "".join(chunks).encode(), filled


@pytest.mark.parametrize("block_bytes", [7, 1 << 20])
def test_csv_lines_are_the_lines_written(tmp_path: Path, monkeypatch, block_bytes: int) -> None:
    """Data row k is the k-th non-empty line after the header (the first non-empty line),
    from bytes or from the file read in blocks (``BLOCK_BYTES``), with a BOM or not."""
    monkeypatch.setattr(_parse, "BLOCK_BYTES", block_bytes)
    rng = random.Random(5)
    for case in range(200):
        data, filled = _random_text(rng)
        if len(filled) < 2:
            continue
        rows = np.arange(1, len(filled))
        expected = np.asarray(filled[1:])
        np.testing.assert_array_equal(CsvLines(data).numbers(rows), expected)
        path = tmp_path / f"{case}.csv"
        path.write_bytes(BOM + data if case % 2 else data)
        lines = CsvLines(path)
        np.testing.assert_array_equal(lines.numbers(rows), expected)
        k = rng.randrange(1, len(filled))
        assert lines.name(k) == f"line {filled[k]}"


# NGSIM raw text ----------------------------------------------------------------------------

RAW_BAD = {
    "not a number": (
        raw(1, 4, y="2O1.5"),
        "line {n}, column 6 ('Local_Y'): '2O1.5' is not a number",
    ),
    "column count": (raw(1, 4) + "  7", "line {n} has 19 columns, expected 18"),
    "nan": (raw(1, 4, x="NaN"), "line {n}, column 'Local_X': nan, expected a finite number"),
    # the canonical table's check, which says "rows"
    "duplicate": (raw(1, 3, x="11.000"), "lines {first} and {n} are both vehicle 1 at frame 3"),
}


def _raw_lines(bad: str) -> list[str]:
    return ["", raw(1, 1), "   ", raw(1, 2), "", "", raw(1, 3), "", bad, raw(1, 5)]


@pytest.mark.parametrize("case", list(RAW_BAD))
@pytest.mark.parametrize("ending", ["lf", "crlf"])
@pytest.mark.parametrize("bom", [False, True], ids=["", "bom"])
@pytest.mark.parametrize("block_bytes", [120, 8 << 20], ids=["blocks", "whole"])
def test_ngsim_raw_names_the_line(
    tmp_path: Path, monkeypatch, case: str, ending: str, bom: bool, block_bytes: int
) -> None:
    monkeypatch.setattr(_parse, "BLOCK_BYTES", block_bytes)
    bad, expected = RAW_BAD[case]
    lines = _raw_lines(bad)
    path = write_text_lines(tmp_path / "t.txt", lines, ending=ENDINGS[ending], bom=bom)
    message = message_of(lambda: list(read_ngsim(path, progress=False)))
    n, first = line_of(lines, bad), line_of(lines, raw(1, 3))
    assert f"{path}: {expected.format(n=n, first=first)}" in message


# NGSIM CSV export --------------------------------------------------------------------------


def export(vid: int, frame: int, x: str = "10.0", location: str = "i-80") -> str:
    """A row of the CSV export, Global_Time following the frame (one recording)."""
    cells = [str(vid), str(frame), "300", str(1113433136100 + 100 * frame), x, "200.0"]
    cells += ["6042842.0", "2133153.0", "14.0", "6.0", "2", "30.0", "0.0", "2", *[""] * 6]
    return ",".join([*cells, "0", "0", "0", "0", location])


EXPORT_BAD = {
    "not a number": (export(1, 5, "ten"), "line {n}, column 'Local_X': 'ten' is not a number"),
    "field count": (export(1, 5).rsplit(",", 1)[0], "line {n} has 24 fields, expected 25"),
    "nan": (export(1, 5, "nan"), "line {n}, column 'Local_X': nan, expected a finite number"),
    "empty": (export(1, 5, ""), "line {n}, column 'Local_X': empty, expected a number"),
    "fraction": (export(1, 5).replace("1,5,", "1.5,5,", 1), "line {n}, column 'Vehicle_ID': 1.5"),
    "duplicate": (export(1, 3, "11.0"), "lines {first} and {n} are both vehicle 1 at frame 3"),
}


def _export_lines(bad: str) -> list[str]:
    # a Lankershim row (dropped) before the bad one: its line still counts
    return [
        CSV_HEADER,
        export(1, 1),
        "",
        export(2, 1, location="lankershim"),
        export(1, 3),
        "",
        bad,
        export(1, 6),
    ]


@pytest.mark.parametrize("case", list(EXPORT_BAD))
@pytest.mark.parametrize("ending", list(ENDINGS))
@pytest.mark.parametrize("bom", [False, True], ids=["", "bom"])
def test_ngsim_csv_export_names_the_line(tmp_path: Path, case: str, ending: str, bom: bool) -> None:
    bad, expected = EXPORT_BAD[case]
    lines = _export_lines(bad)
    path = write_text_lines(tmp_path / "export.csv", lines, ending=ENDINGS[ending], bom=bom)
    message = message_of(lambda: list(read_ngsim(path, progress=False)))
    n, first = line_of(lines, bad), line_of(lines, export(1, 3))
    assert f"{path}: {expected.format(n=n, first=first)}" in message


# generic tracks CSV ------------------------------------------------------------------------

TRACKS_HEADER = "recording,frame,vehicle_id,x,y,vehicle_class"
TRACKS_BAD = {
    "not a number": ("a,3,1,1..5,0,car", "line {n}, column 'x': '1..5' is not a number"),
    "nan": ("a,3,1,NaN,0,car", "line {n}, column 'x': nan, expected a finite number"),
    "fraction": ("a,2.5,1,1,0,car", "line {n}, column 'frame': 2.5, expected an integer"),
    "empty number": ("a,3,1,,0,car", "line {n}, column 'x': empty, expected a number"),
    "empty text": (",3,1,1,0,car", "line {n}, column 'recording': empty, expected text"),
    "class": ("a,3,1,1,0,bus", "line {n}, column 'vehicle_class': 'bus', expected one of"),
    "field count": ("a,3,1,1,0", "line {n} has 5 fields, expected 6"),
    # the canonical table's checks, named by line too
    "duplicate": ("a,2,1,0.5,0,car", "lines {first} and {n} are both vehicle 1 at frame 2"),
    "negative id": ("a,3,-1,1,0,car", "line {n}: column 'vehicle_id' is -1"),
    "far away": ("a,3,1,1e12,0,car", "line {n}: column 'x' is 1000000000000.0 m"),
}


def _tracks_lines(bad: str) -> list[str]:
    return [TRACKS_HEADER, "a,1,1,0,0,car", "", "", "a,2,1,1,0,car", "b,1,7,0,0,", "", bad]


@pytest.mark.parametrize("case", list(TRACKS_BAD))
@pytest.mark.parametrize("ending", list(ENDINGS))
@pytest.mark.parametrize("bom", [False, True], ids=["", "bom"])
def test_tracks_csv_names_the_line(tmp_path: Path, case: str, ending: str, bom: bool) -> None:
    bad, expected = TRACKS_BAD[case]
    lines = _tracks_lines(bad)
    path = write_text_lines(tmp_path / "t.csv", lines, ending=ENDINGS[ending], bom=bom)
    message = message_of(lambda: list(read_tracks_file(path)))
    n, first = line_of(lines, bad), line_of(lines, "a,2,1,1,0,car")
    assert f"{path}: {expected.format(n=n, first=first)}" in message


# INTERACTION CSV ---------------------------------------------------------------------------


def track_row(frame: int, x: str = "1.0", *, ts: int | None = None, agent: str = "car") -> str:
    stamp = 100 * frame if ts is None else ts
    return f"1,{frame},{stamp},{agent},{x},2.0,1.5,-0.5,0.1,4.5,1.8"


INTERACTION_BAD = {
    "not a number": (track_row(4, "ten"), "line {n}, column 'x': 'ten' is not a number"),
    "field count": ("1,4,400,car,1,2", "line {n} has 6 fields, expected 11"),
    "empty": (track_row(4, ""), "line {n}, column 'x': empty, expected a value"),
    "timestamp": (track_row(4, ts=450), "line {n}, column 'timestamp_ms': 450 with frame_id 4"),
    "agent type": (track_row(4, agent="bus"), "line {n}, column 'agent_type': 'bus'"),
    "duplicate": (track_row(2, "9.0"), "lines {first} and {n} are both track_id 1 at frame_id 2"),
}


def _interaction_lines(bad: str) -> list[str]:
    return [",".join(COLUMNS), track_row(1), "", track_row(2), track_row(3), "", "", bad]


@pytest.mark.parametrize("case", list(INTERACTION_BAD))
@pytest.mark.parametrize("ending", list(ENDINGS))
@pytest.mark.parametrize("bom", [False, True], ids=["", "bom"])
def test_interaction_csv_names_the_line(tmp_path: Path, case: str, ending: str, bom: bool) -> None:
    bad, expected = INTERACTION_BAD[case]
    lines = _interaction_lines(bad)
    path = tmp_path / "L" / "vehicle_tracks_000.csv"
    write_text_lines(path, lines, ending=ENDINGS[ending], bom=bom)
    message = message_of(lambda: read_interaction_file(path))
    n, first = line_of(lines, bad), line_of(lines, track_row(2))
    assert f"{path}: {expected.format(n=n, first=first)}" in message


# the INTERACTION validation list -----------------------------------------------------------


@pytest.mark.parametrize("ending", list(ENDINGS))
@pytest.mark.parametrize("bom", [False, True], ids=["", "bom"])
def test_validation_list_names_the_line(tmp_path: Path, ending: str, bom: bool) -> None:
    """A form feed is no line end to an editor (``str.splitlines`` would count one more)."""
    bad = "not a stem!"
    lines = ["DR_A", "vehicle_tracks_000", "\x0c", "", bad, "vehicle_tracks_001"]
    path = write_text_lines(tmp_path / "list.txt", lines, ending=ENDINGS[ending], bom=bom)
    message = message_of(lambda: official_validation_files(path))
    assert f"{path}: line {line_of(lines, bad)}: 'not a stem!' is neither" in message


# a byte-order mark changes nothing ---------------------------------------------------------


def _with_bom(path: Path, base: Path, into: Path) -> Path:
    """A copy of ``path`` (at the same place under ``into`` as under ``base``) with a BOM
    before its bytes."""
    copy = into / path.relative_to(base)
    copy.parent.mkdir(parents=True, exist_ok=True)
    copy.write_bytes(BOM + path.read_bytes())
    return copy


def _same_recordings(a: list[Recording], b: list[Recording]) -> None:
    assert [r.name for r in a] == [r.name for r in b] and a
    for left, right in zip(a, b, strict=True):
        assert_same_table(left.tracks, right.tracks)


def _ngsim_raw(folder: Path) -> Path:
    lines = [raw(v, f) for v in (1, 2) for f in range(1, 5)]
    return write_text_lines(folder / "trajectories-0400-0415.txt", lines)


def _ngsim_export(folder: Path) -> Path:
    lines = [CSV_HEADER, *[export(1, f) for f in range(1, 5)], export(2, 3, location="us-101")]
    return write_text_lines(folder / "export.csv", lines)


def _tracks(folder: Path) -> Path:
    return write_text_lines(folder / "t.csv", _tracks_lines("a,3,1,2,0,car"))


def _interaction(folder: Path) -> Path:
    return write_text_lines(folder / "L" / "vehicle_tracks_000.csv", _interaction_lines(""))


READERS: dict[str, tuple[Callable[[Path], Path], Callable[[Path], list[Recording]]]] = {
    "ngsim raw": (_ngsim_raw, lambda p: list(read_ngsim(p, progress=False))),
    "ngsim csv export": (_ngsim_export, lambda p: list(read_ngsim(p, progress=False))),
    "tracks csv": (_tracks, lambda p: list(read_tracks_file(p))),
    "interaction csv": (_interaction, lambda p: [r for r in [read_interaction_file(p)[0]] if r]),
}


@pytest.mark.parametrize("reader", list(READERS))
def test_a_bom_reads_as_the_same_file(tmp_path: Path, reader: str) -> None:
    write, read = READERS[reader]
    path = write(tmp_path / "plain")
    _same_recordings(read(path), read(_with_bom(path, tmp_path / "plain", tmp_path / "bom")))


def test_a_bom_in_the_validation_list_and_simulation_json(tmp_path: Path) -> None:
    listed = write_text_lines(tmp_path / "list.txt", ["DR_A", "vehicle_tracks_000"])
    with_bom = _with_bom(listed, tmp_path, tmp_path / "bom")
    assert official_validation_files(listed) == official_validation_files(with_bom)
    folder = sumo_folder(tmp_path / "sim", SUMO_ROWS)
    (plain,) = read_sumo(folder)
    info = folder / "simulation.json"
    info.write_bytes(BOM + json.dumps(json.loads(info.read_text())).encode())
    (with_bom,) = read_sumo(folder)
    _same_recordings([plain], [with_bom])


def test_a_bom_in_every_toml_file_reads_as_the_same_file(tmp_path: Path) -> None:
    """Configs, ablation and experiment files go through config.read_toml, which drops a BOM
    (tomllib itself refuses one: 'Invalid statement (at line 1, column 1)')."""
    from sammp_ext.ablation.spec import load_ablation
    from sammp_ext.config import load_config
    from sammp_ext.experiments.interaction import load_interaction

    folder = tmp_path / "configs" / "interaction"
    folder.mkdir(parents=True)
    config = (
        'name = "tiny"\n[data]\nsource = "interaction"\nlocations = ["A"]\n[model]\nheads = 2\n'
    )
    experiment = (
        'config = "configs/interaction/tiny.toml"\nout = "out"\nheld_out = ["B"]\n'
        "seeds = [0, 1, 2]\n[variants.base.model]\nlanes = false\n"
    )
    ablation = 'base = "tiny.toml"\nseeds = [0]\n[grid]\nmodel.heads = [1, 2]\n'
    files = {"tiny.toml": config, "exp.toml": experiment, "abl.toml": ablation}
    for bom in (b"", BOM):
        for name, text in files.items():
            (folder / name).write_bytes(bom + text.encode())
        assert load_config(folder / "tiny.toml").model.heads == 2
        assert load_interaction(folder / "exp.toml").held_out == {"B": ("B",)}
        assert len(load_ablation(folder / "abl.toml").variants) == 2
