"""Every module of the library imports on its own: no import cycle that only bites when a
module is imported first (each is imported into a fresh set of ``sammp_ext`` / ``lanes``
modules; torch and the other third-party modules stay loaded, so this is quick)."""

from __future__ import annotations

import importlib
import pkgutil
import subprocess
import sys

import pytest

import lanes
import sammp_ext

MODULES = sorted(
    info.name
    for package in (sammp_ext, lanes)
    for info in pkgutil.walk_packages(package.__path__, f"{package.__name__}.")
    if info.name.rsplit(".", 1)[-1] != "__main__"
)


def _ours() -> dict[str, object]:
    return {k: v for k, v in sys.modules.items() if k.split(".")[0] in ("sammp_ext", "lanes")}


@pytest.mark.slow
@pytest.mark.parametrize("name", MODULES)
def test_the_module_imports_first(name: str) -> None:
    saved = _ours()
    for key in saved:
        del sys.modules[key]
    try:
        importlib.import_module(name)
    finally:
        for key in _ours():
            del sys.modules[key]
        sys.modules.update(saved)  # type: ignore[arg-type]


def test_the_inference_package_exports_what_it_lists_and_training_stays_light() -> None:
    code = (
        "import sys, sammp_ext.training\n"
        "assert 'numba' not in sys.modules and 'sammp_ext.trajectories' not in sys.modules\n"
        "import sammp_ext.inference as inf\n"
        "assert all(getattr(inf, n) for n in inf.__all__)\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
