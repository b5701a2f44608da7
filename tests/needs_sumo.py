"""Test modules that run SUMO call ``skip_without_sumo()`` at import: without the SUMO
programs (``pip install 'sammp-ext[sumo]'``) the whole module is skipped, saying why."""

from __future__ import annotations

import pytest

from sammp_ext.simulation import SumoError
from sammp_ext.simulation.binaries import find_binary


def skip_without_sumo() -> None:
    try:
        find_binary("sumo")
    except SumoError as exc:
        pytest.skip(f"SUMO is not installed: {exc}", allow_module_level=True)
