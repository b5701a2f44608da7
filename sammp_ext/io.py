"""File helpers shared by the jobs that reuse what is already done (demo, experiments)."""

from __future__ import annotations

from pathlib import Path


def up_to_date(output: Path, *sources: Path) -> bool:
    """``output`` exists and is not older than any of ``sources``."""
    return output.is_file() and all(output.stat().st_mtime >= s.stat().st_mtime for s in sources)
