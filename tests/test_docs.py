"""Docs that are generated stay in step with the code."""

from __future__ import annotations

from pathlib import Path

import pytest

from sammp_ext.config import config_reference

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_config_reference_is_current() -> None:
    written = (REPO / "docs" / "config.md").read_text()
    assert written == config_reference() + "\n", (
        "docs/config.md is stale: run `.venv/bin/sammp-ext config-reference --out docs/config.md`"
    )


def test_readme_links_resolve() -> None:
    import re

    text = (REPO / "README.md").read_text()
    for target in re.findall(r"\]\(((?:docs|configs|benchmarks)/[^)#]+)", text):
        assert (REPO / target).exists(), f"README links to missing {target}"
