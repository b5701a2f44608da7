"""Helpers shared by the source-adapter tests: comparing canonical tables, writing text files
line by line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa


def assert_same_table(a: pa.Table, b: pa.Table) -> None:
    """Equal schema and values column by column; NaN equals NaN, null equals null."""
    assert a.schema.equals(b.schema)
    assert a.num_rows == b.num_rows
    for name in a.column_names:
        left = a[name].to_numpy(zero_copy_only=False)
        right = b[name].to_numpy(zero_copy_only=False)
        np.testing.assert_array_equal(left, right, err_msg=name)


BOM = b"\xef\xbb\xbf"  # the UTF-8 byte-order mark


def write_text_lines(
    path: Path, lines: list[str], *, ending: str = "\n", bom: bool = False
) -> Path:
    """``lines`` as a text file, each ended by ``ending`` (LF, CRLF or a lone CR), after a
    UTF-8 byte-order mark if ``bom``: line k of the file (as an editor numbers it) is
    ``lines[k - 1]``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes((BOM if bom else b"") + "".join(s + ending for s in lines).encode())
    return path


def line_of(lines: list[str], text: str) -> int:
    """The number (1-based, as an editor shows it) of the line ``text`` in ``lines``."""
    return lines.index(text) + 1
