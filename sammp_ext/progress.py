"""Progress bars that suit where they are written.

On a terminal a bar is tqdm's, redrawn in place. Off a terminal (a log file, CI, a pipe)
tqdm would write every redraw, carriage return and all, into the log; there a bar is one
whole line every ``LOG_INTERVAL_S`` seconds and one at its end, and a bar that does not
stay (``leave=False``) leaves nothing behind. Every progress bar of the library is made here.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable
from typing import IO, Any, TypeVar

from tqdm import tqdm

LOG_INTERVAL_S = 10.0  # seconds between two lines of one bar in a log

T = TypeVar("T")


class _Lines:
    """A text stream seen through tqdm: each redraw becomes one line; the carriage returns,
    the padding and the clearing of a bar that goes are dropped."""

    def __init__(self, stream: IO[str]) -> None:
        self.stream = stream

    def write(self, text: str) -> int:
        line = text.replace("\r", "").strip()
        if line:
            self.stream.write(line + "\n")
        return len(text)

    def flush(self) -> None:
        self.stream.flush()


def on_terminal(stream: IO[str]) -> bool:
    isatty = getattr(stream, "isatty", None)
    return bool(isatty and isatty())


def progress_bar(iterable: Iterable[T] | None = None, **options: Any) -> tqdm[T]:
    """``tqdm(iterable, **options)`` on a terminal; in a log, whole lines at most every
    ``LOG_INTERVAL_S`` s (``options`` as tqdm takes them; ``file`` defaults to stderr)."""
    stream: IO[str] = options.pop("file", None) or sys.stderr
    if options.get("disable") or on_terminal(stream):
        return tqdm(iterable, file=stream, **options)
    options.setdefault("mininterval", LOG_INTERVAL_S)
    options.setdefault("maxinterval", LOG_INTERVAL_S)  # a slow loop still gets its line
    return tqdm(iterable, file=_Lines(stream), ascii=True, **options)
