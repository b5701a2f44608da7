"""What the benchmark scripts share: the report file, headed by the command that made it."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path


def write_report(script: str, body: str, out: Path) -> None:
    """Write ``out`` (the command line of ``benchmarks/SCRIPT`` with this run's arguments,
    then ``body``) and print it."""
    command = " ".join(
        [".venv/bin/python", f"benchmarks/{script}", *map(shlex.quote, sys.argv[1:])]
    )
    text = f"Command: `{command}`\n\n{body}\n"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(text)
    print(f"(written to {out})")
