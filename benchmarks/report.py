"""What the benchmark scripts share: the report file, headed by the command that made it."""

from __future__ import annotations

import shlex
import sys
from collections.abc import Sequence
from pathlib import Path


def command_line(script: str, argv: Sequence[str] | None = None) -> str:
    """The command that runs ``benchmarks/SCRIPT`` with ``argv`` (default: this process's
    arguments, ``sys.argv[1:]``; a test calling ``main(argv)`` passes its own)."""
    args = sys.argv[1:] if argv is None else argv
    return " ".join([".venv/bin/python", f"benchmarks/{script}", *map(shlex.quote, args)])


def write_report(script: str, body: str, out: Path, argv: Sequence[str] | None = None) -> None:
    """Write ``out`` (``command_line(script, argv)``, then ``body``) and print it."""
    command = command_line(script, argv)
    text = f"Command: `{command}`\n\n{body}\n"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(text)
    print(f"(written to {out})")
