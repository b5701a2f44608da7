"""Progress bars: redrawn in place on a terminal; in a log, whole lines at most every
LOG_INTERVAL_S seconds and one at the end, no carriage returns."""

from __future__ import annotations

import io

import pytest

from sammp_ext import progress
from sammp_ext.progress import progress_bar


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_log_gets_whole_lines_and_the_final_count() -> None:
    log = io.StringIO()
    for _ in progress_bar(range(5000), desc="scenes", file=log):
        pass
    text = log.getvalue()
    assert "\r" not in text and text.endswith("\n")
    lines = text.splitlines()
    # 5000 quick steps inside one interval: the first line and the last, nothing between
    assert len(lines) <= 2 and "5000/5000" in lines[-1] and lines[-1].startswith("scenes")


def test_a_log_gets_a_line_per_interval(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(progress, "LOG_INTERVAL_S", 0.0)
    log = io.StringIO()
    with progress_bar(total=4, desc="runs", file=log, miniters=1) as bar:
        for _ in range(4):
            bar.update(1)
    lines = log.getvalue().splitlines()
    assert [line.split("|")[0].strip() for line in lines][-1] == "runs: 100%"
    assert len(lines) >= 4 and all("\r" not in line for line in lines)


def test_a_bar_that_goes_leaves_nothing_in_a_log() -> None:
    log = io.StringIO()
    for _ in progress_bar(range(3), desc="validation", leave=False, file=log):
        pass
    assert all("3/3" not in line for line in log.getvalue().splitlines())


def test_a_terminal_gets_the_redrawn_bar() -> None:
    terminal = _Terminal()
    for _ in progress_bar(range(3), desc="scenes", file=terminal):
        pass
    assert "\r" in terminal.getvalue()


def test_disabled_writes_nothing() -> None:
    log = io.StringIO()
    for _ in progress_bar(range(3), disable=True, file=log):
        pass
    assert log.getvalue() == ""


def test_no_caller_forces_a_redraw_per_update() -> None:
    """A ``set_postfix`` that refreshes would write a log line per call, whatever the
    interval: every caller in the package passes refresh=False."""
    import ast
    from pathlib import Path

    import sammp_ext

    forcing = []
    for path in Path(sammp_ext.__file__).parent.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Attribute)
                and node.func.attr in {"set_postfix", "set_postfix_str", "refresh"}
                and not any(
                    k.arg == "refresh" and isinstance(k.value, ast.Constant) and not k.value.value
                    for k in node.keywords
                )
            ):
                forcing.append(f"{path.name}:{node.lineno}")
    assert forcing == []


def test_the_package_draws_bars_only_through_progress_bar() -> None:
    from pathlib import Path

    import sammp_ext

    users = [
        p.name
        for p in Path(sammp_ext.__file__).parent.rglob("*.py")
        if "from tqdm" in p.read_text() or "import tqdm" in p.read_text()
    ]
    assert users == ["progress.py"]
