"""Checked, vectorised parsing shared by the source readers.

Every failure is a ``DataError`` naming the file, the row and the column. In a text file
(NGSIM raw, a CSV file) a row is named by its line as an editor numbers it: 1-based, the
header line and blank lines counted (``Numbering``, ``CsvLines``); in a parquet file or a
``.mat`` matrix by its row. Every text file is opened by ``open_text``, which drops a UTF-8
byte-order mark.
"""

from __future__ import annotations

import csv
import io
import os
import re
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pcsv

from sammp_ext.data.schema import make_tracks_table
from sammp_ext.errors import DataError
from sammp_ext.progress import progress_bar

BLOCK_BYTES = 8 << 20  # text parsed per thread task: large enough to amortise, small for cache
_SNIFF_BYTES = 1 << 16


def first_uncastable(strings: pa.Array, to: pa.DataType) -> int:
    """Index of the first element of ``strings`` that does not cast to ``to`` (bisection).

    Only called once a cast of the whole array failed, so the answer exists; O(n) casts.
    """
    lo, hi = 0, len(strings)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        try:
            pc.cast(strings.slice(lo, mid - lo), to)
        except pa.ArrowInvalid:
            hi = mid
        else:
            lo = mid
    return lo


UTF8_BOM = b"\xef\xbb\xbf"


def open_text(path: Path) -> BinaryIO:
    """``path`` opened to read bytes, past the UTF-8 byte-order mark it may start with.

    Every reader of a text file opens it here, so that a BOM (as Windows tools write) is
    never taken for part of the first line. Close it (``with open_text(path) as f``).
    """
    f = open(path, "rb")  # the caller closes it
    if f.read(len(UTF8_BOM)) != UTF8_BOM:
        f.seek(0)
    return f


def read_text(path: Path) -> bytes:
    """The bytes of the text file ``path`` (``open_text``: a byte-order mark dropped)."""
    with open_text(path) as f:
        return f.read()


def decode_text(path: Path, *, expected: str) -> str:
    """The text of ``path`` as UTF-8 (a byte-order mark dropped); ``DataError`` otherwise."""
    try:
        return read_text(path).decode("utf-8")
    except UnicodeDecodeError:
        raise DataError(f"{path}: not UTF-8 text; expected {expected}") from None


def split_lines(text: str) -> list[str]:
    """The lines of ``text`` as editors split them: at LF, CRLF or a lone CR (unlike
    ``str.splitlines``, not at form feeds and other separators), so that the index + 1 of a
    line is its number in an editor."""
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    return lines[:-1] if lines and lines[-1] == "" else lines


def sniff(path: Path, *, expected: str) -> bytes:
    """The first bytes of ``path`` (a byte-order mark dropped); ``DataError`` when it is empty
    or binary (a PNG, a zip ...)."""
    with open_text(path) as f:
        head = f.read(_SNIFF_BYTES)
    if not head.strip():
        raise DataError(f"{path}: the file is empty; expected {expected}")
    if b"\x00" in head:
        raise DataError(f"{path}: this is a binary file, not text; expected {expected}")
    return head


class Numbering:
    """How messages name a file's rows by their numbers: ``row 5`` (a parquet file, a matrix)
    or ``line 5`` (a text file whose row numbers are its lines, as NGSIM raw files' are)."""

    def __init__(self, word: str) -> None:
        self.word = word

    def number(self, row: int) -> int:
        """The number a message gives row ``row`` (as the reader numbers it)."""
        return row

    def numbers(self, rows: np.ndarray) -> np.ndarray:
        """``number`` of each of ``rows`` (N,)."""
        return rows

    def name(self, row: int) -> str:
        """``row 5`` / ``line 5``."""
        return f"{self.word} {self.number(int(row))}"


ROWS = Numbering("row")
LINES = Numbering("line")


class CsvLines(Numbering):
    """The line, as an editor numbers it, of each data row of a CSV file (row 1 = the first
    after the header; the header is line 1).

    The CSV parser skips blank lines and ends lines at LF, CRLF or a lone CR, so data row k
    is the k-th line after the header that holds something. The lines are found by a scan of
    the file when first asked for: only a message needs them. ``source``: the file, or its
    bytes as parsed. (A quoted value holding a line break would shift the lines after it.)
    """

    def __init__(self, source: Path | bytes | memoryview) -> None:
        super().__init__("line")
        self._source = source
        self._lines: np.ndarray | None = None

    def _filled(self) -> np.ndarray:
        if self._lines is None:
            if isinstance(self._source, Path):
                with open_text(self._source) as f:
                    self._lines = _filled_lines(iter(lambda: f.read(BLOCK_BYTES), b""))
            else:
                self._lines = _filled_lines(iter([bytes(self._source)]))
        return self._lines

    def number(self, row: int) -> int:
        lines = self._filled()
        return int(lines[row]) if 0 <= row < len(lines) else row + 1

    def numbers(self, rows: np.ndarray) -> np.ndarray:
        lines = self._filled()
        rows = np.asarray(rows, dtype=np.int64)
        inside = (rows >= 0) & (rows < len(lines))
        return np.where(inside, lines[np.clip(rows, 0, max(len(lines) - 1, 0))], rows + 1)


def _filled_lines(chunks: Iterator[bytes]) -> np.ndarray:
    """1-based numbers (M,) of the lines that are not empty, over consecutive ``chunks`` of a
    text; a line ends at LF, CRLF or a lone CR."""
    found: list[np.ndarray] = []
    first = 1  # the number of the next block's first line
    carry = b""
    for chunk in [*chunks, b""]:
        data = carry + chunk
        # cut after the last LF: a CR before it is then known to be CRLF or not
        cut = data.rfind(b"\n") + 1 if chunk else len(data)
        block, carry = data[:cut], data[cut:]
        if not block:
            continue
        raw = np.frombuffer(block, dtype=np.uint8)
        lf, cr = raw == 10, raw == 13
        end = lf.copy()
        end[:-1] |= cr[:-1] & ~lf[1:]  # a lone CR
        end[-1] |= cr[-1]
        ends = np.flatnonzero(end)
        if not len(ends) or ends[-1] != len(raw) - 1:
            ends = np.append(ends, len(raw))  # a last line without an end (end of file)
        starts = np.r_[0, ends[:-1] + 1]
        crlf = lf[np.minimum(ends, len(raw) - 1)] & (ends > starts)
        crlf &= cr[np.maximum(ends - 1, 0)]
        filled = ends - crlf > starts
        found.append(first + np.flatnonzero(filled))
        first += len(ends)
    return np.concatenate(found) if found else np.zeros(0, dtype=np.int64)


def tracks_table(numbering: Numbering, rows: np.ndarray, **columns: Any) -> pa.Table:
    """``make_tracks_table(**columns)`` whose messages number the rows as ``numbering`` does.

    ``rows`` (N,): the rows' numbers as the reader keeps them. Where those are not the
    numbers a message gives (``CsvLines``: data rows, whose lines take a scan of the file),
    the table is built with ``rows`` and, only if it refuses a row, built again with the
    lines, to raise the same error naming them.
    """
    word = numbering.word
    try:
        return make_tracks_table(row_numbers=rows, row_word=word, **columns)
    except DataError:
        numbers = numbering.numbers(rows)
        if numbers is rows:
            raise
    return make_tracks_table(row_numbers=numbers, row_word=word, **columns)


def check_numbers(
    path: str | Path,
    column: str,
    values: np.ndarray,
    rows: np.ndarray,
    *,
    integer: bool = False,
    mask: np.ndarray | None = None,
    numbering: Numbering = ROWS,
) -> None:
    """``DataError`` at the first value that is not finite (or not an integer), outside ``mask``.

    ``values`` (N,) float64, ``rows`` (N,) the rows' numbers, named in the message as
    ``numbering`` names them, ``mask`` (N,) bool: True where a value is absent and allowed
    to be.
    """
    bad = ~np.isfinite(values)
    if integer:
        bad |= np.abs(values) > 2.0**53
        with np.errstate(invalid="ignore"):
            bad |= np.floor(values) != values
    if mask is not None:
        bad &= ~mask
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        kind = "an integer" if integer else "a finite number"
        raise DataError(
            f"{path}: {numbering.name(int(rows[i]))}, column {column!r}: {float(values[i])!r}, "
            f"expected {kind}"
        )


class _BlockError(Exception):
    """A fault at a block's line ``index`` (0-based); the caller knows the block's first line.

    ``message`` follows "line N" in the final message (" has ...", ", column ...").
    """

    def __init__(self, index: int, message: str) -> None:
        super().__init__(message)
        self.index = index
        self.message = message


def _whitespace_block(
    buf: memoryview, names: Sequence[str], keep: Sequence[int], hint: str
) -> tuple[np.ndarray, np.ndarray, int]:
    """Parse one block of whole lines: (values, 0-based indices of non-blank lines, lines)."""
    ncols = len(names)
    raw = np.frombuffer(buf, dtype=np.uint8)
    ends = np.flatnonzero(raw == 10) + 1
    if len(raw) and raw[-1] != 10:
        ends = np.append(ends, len(raw))
    offsets = np.zeros(len(ends) + 1, dtype=np.int32)
    offsets[1:] = ends
    lines = pa.StringArray.from_buffers(len(ends), pa.py_buffer(offsets), pa.py_buffer(buf))
    # trim first: splitting untrimmed lines yields empty tokens at both ends
    trimmed = pc.ascii_trim_whitespace(lines)
    tokens = pc.ascii_split_whitespace(trimmed)
    counts = pc.list_value_length(tokens).to_numpy()
    if (counts == 1).any():  # a blank line splits into one empty token: no column
        blank = (counts == 1) & (pc.binary_length(trimmed).to_numpy() == 0)
        if blank.any():
            counts = np.where(blank, 0, counts)
            tokens = tokens.filter(pa.array(~blank))
    wrong = (counts != ncols) & (counts != 0)
    if wrong.any():
        i = int(np.flatnonzero(wrong)[0])
        raise _BlockError(i, f" has {counts[i]} columns, expected {ncols} ({hint})")
    present = np.flatnonzero(counts)
    flat = pc.list_flatten(tokens)
    try:
        values = pc.cast(flat, pa.float64()).to_numpy().reshape(len(present), ncols)
    except pa.ArrowInvalid:
        k = first_uncastable(flat, pa.float64())
        row, col = divmod(k, ncols)
        raise _BlockError(
            int(present[row]),
            f", column {col + 1} ({names[col]!r}): {flat[k].as_py()!r} is not a number ({hint})",
        ) from None
    return values[:, keep], present, len(ends)


def read_whitespace_rows(
    path: Path,
    names: Sequence[str],
    keep: Sequence[int],
    *,
    hint: str,
    progress: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """The rows of a headerless text file of ``len(names)`` whitespace-separated numbers.

    Returns ``values`` (N, len(keep)) float64, the columns ``keep`` (0-based) of every
    non-blank line, and ``rows`` (N,) int64, their lines as an editor numbers them (1-based,
    blank lines counted; ``LINES`` names them). A line with another column count or a token
    that is not a number is a ``DataError`` naming the line and column; ``hint`` says what
    the file should be. A byte-order mark is dropped (``open_text``). Blocks of lines are
    parsed on threads (pyarrow compute releases the GIL), at most ``os.cpu_count()`` at a
    time.
    """
    sniff(path, expected=hint)
    workers = max(1, min(8, os.cpu_count() or 1))
    pending: deque[Future[tuple[np.ndarray, np.ndarray, int]]] = deque()
    values: list[np.ndarray] = []
    rows: list[np.ndarray] = []
    line = 1  # the first line of the next block to collect

    def collect() -> None:
        nonlocal line
        try:
            block_values, present, count = pending.popleft().result()
        except _BlockError as error:
            raise DataError(f"{path}: {LINES.name(line + error.index)}{error.message}") from None
        values.append(block_values)
        rows.append(line + present)
        line += count

    carry = b""
    with (
        ThreadPoolExecutor(workers) as pool,
        open_text(path) as f,
        progress_bar(
            total=path.stat().st_size - f.tell(),  # a BOM is not read as text
            unit="B",
            unit_scale=True,
            desc=path.name,
            disable=not progress,
        ) as bar,
    ):
        while True:
            chunk = f.read(BLOCK_BYTES)
            bar.update(len(chunk))
            data = carry + chunk
            cut = data.rfind(b"\n") + 1 if chunk else len(data)
            if cut:
                block = memoryview(data)[:cut]
                pending.append(pool.submit(_whitespace_block, block, names, keep, hint))
            carry = data[cut:]
            while pending and (len(pending) > workers or not chunk):
                collect()
            if not chunk:
                break
    if not values or not sum(len(v) for v in values):
        raise DataError(f"{path}: the file holds no rows; expected {hint}")
    return np.concatenate(values), np.concatenate(rows)


def csv_header(path: Path, *, expected: str) -> list[str]:
    """The column names on the first line of a CSV file (a UTF-8 byte-order mark dropped)."""
    head = sniff(path, expected=expected)
    try:
        first = re.split(rb"\r\n|\r|\n", head, maxsplit=1)[0].decode("utf-8")
    except UnicodeDecodeError:
        raise DataError(f"{path}: the first line is not UTF-8 text; expected {expected}") from None
    return [name.strip() for name in next(csv.reader(io.StringIO(first)))]


def read_csv_columns(
    path: Path, columns: Mapping[str, pa.DataType], *, expected: str
) -> tuple[pa.Table, CsvLines]:
    """The named columns (header names as in the file) of a CSV file, with these types, and
    the lines of its rows (``CsvLines``: the table's row k - 1 is data row k).

    A row with another field count or a value of the wrong type is a ``DataError`` naming
    its line and the column. Empty cells (only those, text ones included) are nulls. A
    byte-order mark is dropped (``open_text``).
    """
    lines = CsvLines(path)
    convert = pcsv.ConvertOptions(
        include_columns=list(columns),
        column_types=dict(columns),
        null_values=[""],  # not arrow's default "NaN", "NA" ...: a NaN is an error, not a gap
        strings_can_be_null=True,
    )
    try:
        with open_text(path) as f:
            return pcsv.read_csv(f, convert_options=convert), lines
    except pa.ArrowInvalid as error:
        raise _locate_csv_error(path, columns, expected, lines) or DataError(
            f"{path}: not a readable CSV file ({error}); expected {expected}"
        ) from None


def _locate_csv_error(
    path: Path, columns: Mapping[str, pa.DataType], expected: str, lines: CsvLines
) -> DataError | None:
    """Re-read slowly to find the line and column of a CSV read failure."""
    bad_rows: list[pcsv.InvalidRow] = []

    def record(row: pcsv.InvalidRow) -> str:
        bad_rows.append(row)
        return "error"

    strings = pcsv.ConvertOptions(
        include_columns=list(columns), column_types=dict.fromkeys(columns, pa.string())
    )
    try:
        with open_text(path) as f:
            table = pcsv.read_csv(
                f,
                read_options=pcsv.ReadOptions(use_threads=False),
                parse_options=pcsv.ParseOptions(invalid_row_handler=record),
                convert_options=strings,
            )
    except pa.ArrowInvalid:
        if not bad_rows:
            return None
        row = bad_rows[0]
        # arrow's number counts the rows read, the header included: data row number - 1
        where = lines.name(row.number - 1) if row.number is not None else "a row"
        return DataError(
            f"{path}: {where} has {row.actual_columns} fields, expected "
            f"{row.expected_columns} like the header ({row.text[:80]!r}); expected {expected}"
        )
    for name, to in columns.items():
        column = table[name].combine_chunks()
        try:
            pc.cast(column, to)
        except pa.ArrowInvalid:
            k = first_uncastable(column, to)
            return DataError(
                f"{path}: {lines.name(k + 1)}, column {name!r}: {column[k].as_py()!r} is not "
                f"{'an integer' if pa.types.is_integer(to) else 'a number'}"
            )
    return None


def numeric_column(
    path: Path,
    table: pa.Table,
    name: str,
    rows: np.ndarray,
    *,
    integer: bool = False,
    nullable: bool = False,
    numbering: Numbering = ROWS,
) -> tuple[np.ndarray, np.ndarray]:
    """Column ``name`` of ``table`` as float64 (N,) and its null mask (N,), checked.

    Nulls (empty cells) are an error unless ``nullable``; NaN, infinities and, when
    ``integer``, fractions are errors everywhere. ``rows`` (N,): the rows' numbers, named
    in messages as ``numbering`` names them.
    """
    try:
        column = pc.cast(table[name], pa.float64())
    except pa.ArrowNotImplementedError:
        raise DataError(
            f"{path}: column {name!r} holds {table[name].type} values, expected numbers"
        ) from None
    except pa.ArrowInvalid:
        strings = table[name].combine_chunks()
        k = first_uncastable(strings, pa.float64())
        raise DataError(
            f"{path}: {numbering.name(int(rows[k]))}, column {name!r}: {strings[k].as_py()!r} "
            "is not a number"
        ) from None
    nulls = column.is_null().to_numpy(zero_copy_only=False)
    values = column.to_numpy(zero_copy_only=False)
    if nulls.any() and not nullable:
        i = int(np.flatnonzero(nulls)[0])
        raise DataError(
            f"{path}: {numbering.name(int(rows[i]))}, column {name!r}: empty, expected a number"
        )
    check_numbers(path, name, values, rows, integer=integer, mask=nulls, numbering=numbering)
    return values, nulls


def match_columns(
    path: Path, header: Sequence[str], wanted: Sequence[str], *, fold: Callable[[str], str]
) -> dict[str, str]:
    """Map each wanted column name to the header's spelling of it (compared by ``fold``)."""
    found = {fold(name): name for name in header}
    missing = [name for name in wanted if fold(name) not in found]
    if missing:
        raise DataError(
            f"{path}: missing column(s) {', '.join(map(repr, missing))}; "
            f"the header has {', '.join(map(repr, header))}"
        )
    return {name: found[fold(name)] for name in wanted}
