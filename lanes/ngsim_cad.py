"""Readers for the NGSIM CAD lane files (``centerlines*.txt``, ``boundaries*.txt``).

Layout: a keyword line (``CENTERLINES`` / ``BOUNDARIES``), the number of polylines, then
per polyline a header (``CENTERLINE`` and its name on the next line, or ``BOUNDARY k``),
a point count and that many ``X Y`` lines. Coordinates are NGSIM Global_X / Global_Y
(California State Plane, feet); the readers return metres.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from lanes.centerline import Centerline
from lanes.errors import LaneFileError

FOOT_M = 0.3048

_CENTERLINE_NAME = re.compile(r"centerline(\d+)")
_BOUNDARY_HEADER = re.compile(r"BOUNDARY\s+(\d+)")
# str.splitlines also ends lines at form feeds and other separators editors do not count
_LINE_END = re.compile(r"\r\n|\r|\n")


class _Lines:
    """The file's lines with 1-based numbers as an editor numbers them (lines end at LF,
    CRLF or CR; a UTF-8 byte-order mark is dropped); trailing blank lines dropped."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.lines = _LINE_END.split(path.read_bytes().decode("utf-8-sig"))
        while self.lines and not self.lines[-1].strip():
            self.lines.pop()
        self.pos = 0  # index of the next line

    def next(self, expected: str) -> str:
        if self.pos >= len(self.lines):
            raise LaneFileError(self.path, self.pos + 1, f"file ends; expected {expected}")
        self.pos += 1
        return self.lines[self.pos - 1].strip()

    def error(self, message: str) -> LaneFileError:
        """An error about the line read last."""
        return LaneFileError(self.path, self.pos, message)

    def count(self, what: str) -> int:
        text = self.next(what)
        if not text.isdigit():
            raise self.error(f"expected {what} (a non-negative integer), got {text!r}")
        return int(text)

    def points(self, n: int, owner: str) -> np.ndarray:
        """(n, 2) points in metres."""
        if n < 2:
            raise self.error(f"{owner} has {n} point(s); a polyline needs at least 2")
        out = np.empty((n, 2))
        for i in range(n):
            fields = self.next(f"point {i + 1} of {n} of {owner}").split()
            try:
                if len(fields) != 2:
                    raise ValueError
                out[i] = float(fields[0]), float(fields[1])
            except ValueError:
                raise self.error(
                    f"expected point {i + 1} of {n} of {owner} as two numbers 'X Y', "
                    f"got {' '.join(fields)!r}"
                ) from None
            if not np.isfinite(out[i]).all():
                raise self.error(f"point {i + 1} of {owner} is not finite: {' '.join(fields)!r}")
        return out * FOOT_M

    def expect_end(self, declared: int, what: str) -> None:
        if self.pos < len(self.lines):
            self.pos += 1
            raise self.error(
                f"the file declares {declared} {what} but goes on: {self.lines[self.pos - 1]!r}"
            )


def _header(lines: _Lines, keyword: str) -> int:
    first = lines.next(keyword)
    if first != keyword:
        raise lines.error(f"expected the header {keyword!r}, got {first!r}")
    return lines.count(f"the number of {keyword.lower()}")


def read_centerlines(path: str | Path) -> list[Centerline]:
    """Read a ``centerlines*.txt`` file: one Centerline per lane, in the file's order.

    ``lane_id`` is k for a lane named ``centerline<k>`` and None for the others (``onramp``,
    ``offramp``, ``auxilliary``: their lane ids depend on the site).
    """
    lines = _Lines(Path(path))
    n = _header(lines, "CENTERLINES")
    out = []
    for i in range(n):
        tag = lines.next(f"'CENTERLINE' (lane {i + 1} of {n})")
        if tag != "CENTERLINE":
            raise lines.error(f"expected 'CENTERLINE' (lane {i + 1} of {n}), got {tag!r}")
        name = lines.next(f"the name of lane {i + 1}")
        if not name:
            raise lines.error(f"expected the name of lane {i + 1}, got an empty line")
        pts = lines.points(lines.count(f"the point count of {name}"), name)
        match = _CENTERLINE_NAME.fullmatch(name)
        out.append(Centerline.from_points(name, pts, int(match.group(1)) if match else None))
    lines.expect_end(n, "centerlines")
    return out


def read_boundaries(path: str | Path) -> list[Centerline]:
    """Read a ``boundaries*.txt`` file: lane markings named ``boundary<k>``, in file order."""
    lines = _Lines(Path(path))
    n = _header(lines, "BOUNDARIES")
    out = []
    for i in range(n):
        tag = lines.next(f"'BOUNDARY k' (marking {i + 1} of {n})")
        match = _BOUNDARY_HEADER.fullmatch(tag)
        if match is None:
            raise lines.error(f"expected 'BOUNDARY k' (marking {i + 1} of {n}), got {tag!r}")
        name = f"boundary{match.group(1)}"
        pts = lines.points(lines.count(f"the point count of {name}"), name)
        out.append(Centerline.from_points(name, pts))
    lines.expect_end(n, "boundaries")
    return out
