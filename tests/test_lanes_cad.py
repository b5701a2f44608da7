"""NGSIM CAD lane readers: the real files (feet -> metres) and malformed files (clear errors)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lanes import FOOT_M, LaneFileError, read_boundaries, read_centerlines


def _numbers(path: Path) -> np.ndarray:
    """Every line of two numbers in a CAD file, in file order (feet): an independent parse."""
    out = []
    for line in path.read_text().splitlines():
        try:
            x, y = map(float, line.split())
        except ValueError:
            continue
        out.append((x, y))
    return np.array(out)


@pytest.mark.parametrize(
    "site, names",
    [
        ("80", {f"centerline{k}" for k in range(1, 7)} | {"onramp", "offramp"}),
        ("101", {f"centerline{k}" for k in range(1, 6)} | {"auxilliary"}),
    ],
)
def test_real_centerlines(shared_data: Path, site: str, names: set[str]) -> None:
    path = shared_data / "ngsim" / "lanes" / f"centerlines{site}.txt"
    lanes = read_centerlines(path)
    assert int(path.read_text().splitlines()[1]) == len(lanes)
    assert {c.name for c in lanes} == names
    for c in lanes:
        expected = int(c.name[len("centerline") :]) if c.name.startswith("centerline") else None
        assert c.lane_id == expected
    # all points, in file order, are the file's numbers times 0.3048
    got = np.concatenate([c.points for c in lanes])
    np.testing.assert_allclose(got, _numbers(path) * FOOT_M, rtol=0, atol=1e-9)
    # lanes are a few hundred metres to 1.6 km long (not feet)
    assert all(100 < c.length < 1700 for c in lanes)


@pytest.mark.parametrize("site, count", [("80", 11), ("101", 12)])
def test_real_boundaries(shared_data: Path, site: str, count: int) -> None:
    path = shared_data / "ngsim" / "lanes" / f"boundaries{site}.txt"
    marks = read_boundaries(path)
    assert [m.name for m in marks] == [f"boundary{k}" for k in range(1, count + 1)]
    assert all(m.lane_id is None for m in marks)
    got = np.concatenate([m.points for m in marks])
    np.testing.assert_allclose(got, _numbers(path) * FOOT_M, rtol=0, atol=1e-9)


GOOD = "CENTERLINES\n2\nCENTERLINE\ncenterline1\n2\n0 0\n10 0\nCENTERLINE\nramp\n3\n0 5\n5 5\n9 6\n"


def test_small_file_parsed(tmp_path: Path) -> None:
    path = tmp_path / "c.txt"
    path.write_text(GOOD + "\n\n")  # trailing blank lines are fine
    first, ramp = read_centerlines(path)
    assert (first.name, first.lane_id, ramp.name, ramp.lane_id) == ("centerline1", 1, "ramp", None)
    np.testing.assert_allclose(first.points, [[0, 0], [10 * FOOT_M, 0]])
    np.testing.assert_allclose(ramp.length, (5 + np.hypot(4, 1)) * FOOT_M)


@pytest.mark.parametrize(
    "text, line, words",
    [
        (GOOD.replace("CENTERLINES", "CENTRELINES"), 1, "CENTERLINES"),
        (GOOD.replace("\n2\nCENTERLINE", "\ntwo\nCENTERLINE", 1), 2, "integer"),
        (GOOD.replace("10 0", "10 abc"), 7, "two numbers"),
        (GOOD.replace("10 0", "10"), 7, "two numbers"),
        (GOOD.replace("10 0", "10 0 3"), 7, "two numbers"),
        (GOOD.replace("10 0", "nan 0"), 7, "not finite"),
        # declared 3 points, 2 given: the next header is read as a point
        (GOOD.replace("\n2\n0 0", "\n3\n0 0"), 8, "point 3 of 3"),
        # declared 1 point
        (GOOD.replace("\n2\n0 0", "\n1\n0 0"), 5, "at least 2"),
        # declared 3 lanes, 2 given
        (GOOD.replace("\n2\nCENTERLINE", "\n3\nCENTERLINE", 1), 14, "file ends"),
        # declared 1 lane, 2 given
        (GOOD.replace("\n2\nCENTERLINE", "\n1\nCENTERLINE", 1), 8, "declares 1 centerlines"),
        (GOOD.replace("CENTERLINE\nramp", "LANE\nramp"), 8, "'CENTERLINE'"),
        ("", 1, "file ends"),
    ],
)
def test_malformed_centerlines(tmp_path: Path, text: str, line: int, words: str) -> None:
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(LaneFileError) as err:
        read_centerlines(path)
    message = str(err.value)
    assert message.startswith(f"{path}:{line}: "), message
    assert words in message
    assert (err.value.path, err.value.line) == (path, line)
    assert isinstance(err.value, ValueError)


@pytest.mark.parametrize(
    "text, line, words",
    [
        ("BOUNDARIES\n1\nBOUNDRY 1\n2\n0 0\n1 1\n", 3, "BOUNDARY k"),
        ("BOUNDARIES\n1\nBOUNDARY 1\n2\n0 0\n1 x\n", 6, "two numbers"),
        ("CENTERLINES\n1\n", 1, "BOUNDARIES"),
    ],
)
def test_malformed_boundaries(tmp_path: Path, text: str, line: int, words: str) -> None:
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(LaneFileError, match=words) as err:
        read_boundaries(path)
    assert str(err.value).startswith(f"{path}:{line}: ")


def test_boundaries_small(tmp_path: Path) -> None:
    path = tmp_path / "b.txt"
    path.write_text("BOUNDARIES\n2\nBOUNDARY 1\n2\n0 0\n0 100\nBOUNDARY 7\n2\n12 0\n12 100\n")
    marks = read_boundaries(path)
    assert [m.name for m in marks] == ["boundary1", "boundary7"]
    np.testing.assert_allclose(marks[1].points, [[12 * FOOT_M, 0], [12 * FOOT_M, 100 * FOOT_M]])


@pytest.mark.parametrize("ending", ["\n", "\r\n", "\r"])
@pytest.mark.parametrize("bom", [b"", b"\xef\xbb\xbf"], ids=["", "bom"])
def test_any_line_end_and_a_bom_read_as_the_same_file(
    tmp_path: Path, ending: str, bom: bytes
) -> None:
    path = tmp_path / "c.txt"
    path.write_bytes(bom + GOOD.replace("\n", ending).encode())
    plain = tmp_path / "plain.txt"
    plain.write_text(GOOD)
    for got, want in zip(read_centerlines(path), read_centerlines(plain), strict=True):
        assert got.name == want.name
        np.testing.assert_array_equal(got.points, want.points)
    # a bad point is named by its line as an editor numbers it, a form feed inside a line
    # (which str.splitlines would split at) not counted
    bad = (
        bom + GOOD.replace("ramp", "ramp\x0c").replace("9 6", "9 x").replace("\n", ending).encode()
    )
    path.write_bytes(bad)
    with pytest.raises(LaneFileError) as err:
        read_centerlines(path)
    assert err.value.line == GOOD.splitlines().index("9 6") + 1
