"""Checked, vectorised parsing shared by the source readers.

Every failure is a ``DataError`` naming the file, the row and the column. Rows are numbered
as the readers document: the lines of a headerless text file, the data rows (1 = the first
after the header) of a CSV file, the rows of a parquet file.
"""

from __future__ import annotations

import csv
import io
import os
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pcsv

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


def sniff(path: Path, *, expected: str) -> bytes:
    """The first bytes of ``path``; ``DataError`` when it is empty or binary (a PNG, a zip ...)."""
    with open(path, "rb") as f:
        head = f.read(_SNIFF_BYTES)
    if not head.strip():
        raise DataError(f"{path}: the file is empty; expected {expected}")
    if b"\x00" in head:
        raise DataError(f"{path}: this is a binary file, not text; expected {expected}")
    return head


def check_numbers(
    path: str | Path,
    column: str,
    values: np.ndarray,
    rows: np.ndarray,
    *,
    integer: bool = False,
    mask: np.ndarray | None = None,
) -> None:
    """``DataError`` at the first value that is not finite (or not an integer), outside ``mask``.

    ``values`` (N,) float64, ``rows`` (N,) the rows' numbers for the message, ``mask`` (N,)
    bool: True where a value is absent and allowed to be.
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
            f"{path}: row {int(rows[i])}, column {column!r}: {float(values[i])!r}, expected {kind}"
        )


class _BlockError(Exception):
    """A fault at a block's line ``index`` (0-based); the caller knows the block's first line.

    ``message`` follows "row N" in the final message (" has ...", ", column ...").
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
    tokens = pc.ascii_split_whitespace(pc.ascii_trim_whitespace(lines))
    counts = pc.list_value_length(tokens).to_numpy()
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
    non-blank line, and ``rows`` (N,) int64, their 1-based line numbers. A line with another
    column count or a token that is not a number is a ``DataError`` naming the line and
    column; ``hint`` says what the file should be. Blocks of lines are parsed on threads
    (pyarrow compute releases the GIL), at most ``os.cpu_count()`` at a time.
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
            raise DataError(f"{path}: row {line + error.index}{error.message}") from None
        values.append(block_values)
        rows.append(line + present)
        line += count

    carry = b""
    with (
        ThreadPoolExecutor(workers) as pool,
        open(path, "rb") as f,
        progress_bar(
            total=path.stat().st_size,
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
        first = head.split(b"\n", 1)[0].decode("utf-8-sig")
    except UnicodeDecodeError:
        raise DataError(f"{path}: the first line is not UTF-8 text; expected {expected}") from None
    return [name.strip() for name in next(csv.reader(io.StringIO(first)))]


def read_csv_columns(path: Path, columns: Mapping[str, pa.DataType], *, expected: str) -> pa.Table:
    """The named columns (header names as in the file) of a CSV file, with these types.

    A row with another field count or a value of the wrong type is a ``DataError`` naming
    the data row (1 = the first after the header) and the column. Empty cells (only those,
    text ones included) are nulls.
    """
    convert = pcsv.ConvertOptions(
        include_columns=list(columns),
        column_types=dict(columns),
        null_values=[""],  # not arrow's default "NaN", "NA" ...: a NaN is an error, not a gap
        strings_can_be_null=True,
    )
    try:
        return pcsv.read_csv(path, convert_options=convert)
    except pa.ArrowInvalid as error:
        raise _locate_csv_error(path, columns, expected) or DataError(
            f"{path}: not a readable CSV file ({error}); expected {expected}"
        ) from None


def _locate_csv_error(
    path: Path, columns: Mapping[str, pa.DataType], expected: str
) -> DataError | None:
    """Re-read slowly to find the row and column of a CSV read failure."""
    bad_rows: list[pcsv.InvalidRow] = []

    def record(row: pcsv.InvalidRow) -> str:
        bad_rows.append(row)
        return "error"

    strings = pcsv.ConvertOptions(
        include_columns=list(columns), column_types=dict.fromkeys(columns, pa.string())
    )
    try:
        table = pcsv.read_csv(
            path,
            read_options=pcsv.ReadOptions(use_threads=False),
            parse_options=pcsv.ParseOptions(invalid_row_handler=record),
            convert_options=strings,
        )
    except pa.ArrowInvalid:
        if not bad_rows:
            return None
        row = bad_rows[0]
        where = f"row {row.number - 1}" if row.number is not None else "a row"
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
                f"{path}: row {k + 1}, column {name!r}: {column[k].as_py()!r} is not "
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
) -> tuple[np.ndarray, np.ndarray]:
    """Column ``name`` of ``table`` as float64 (N,) and its null mask (N,), checked.

    Nulls (empty cells) are an error unless ``nullable``; NaN, infinities and, when
    ``integer``, fractions are errors everywhere.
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
            f"{path}: row {int(rows[k])}, column {name!r}: {strings[k].as_py()!r} is not a number"
        ) from None
    nulls = column.is_null().to_numpy(zero_copy_only=False)
    values = column.to_numpy(zero_copy_only=False)
    if nulls.any() and not nullable:
        i = int(np.flatnonzero(nulls)[0])
        raise DataError(f"{path}: row {int(rows[i])}, column {name!r}: empty, expected a number")
    check_numbers(path, name, values, rows, integer=integer, mask=nulls)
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
