"""Each registry of names is spelled once: the config's Literal types are the registry, and
the readers' and scenarios' tables and the command line's choices equal them."""

from __future__ import annotations

import argparse
import typing
from pathlib import Path

import pytest

from sammp_ext.cli import build_parser
from sammp_ext.config import SECTIONS
from sammp_ext.data import sources as sources_package
from sammp_ext.data.sources import SOURCES, reader
from sammp_ext.plots.run import SCENE_FIGURES
from sammp_ext.simulation.roads import ROAD_FAMILIES
from sammp_ext.simulation.scenarios import SCENARIOS


def literal(key: str) -> set[str]:
    section, _, name = key.partition(".")
    return set(typing.get_args(typing.get_type_hints(SECTIONS[section])[name]))


def choices(command: str, option: str) -> set[str]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    action = next(
        a for a in sub.choices[command]._actions if option in (a.option_strings or [a.dest])
    )
    return set(action.choices or ())


def test_the_readers_are_the_configs_source_kinds() -> None:
    assert set(SOURCES) == literal("data.source")
    # every module of the sources folder that defines a READER is a kind, and each kind's
    # module has one
    folder = Path(sources_package.__file__).parent
    with_reader = {
        p.stem for p in folder.glob("*.py")
        if "\nREADER = " in p.read_text()
    }  # fmt: skip
    assert with_reader == {kind.replace("-", "_") for kind in literal("data.source")}
    for kind in SOURCES:
        assert callable(reader(kind))


def test_the_scenarios_are_the_configs_scenario_names() -> None:
    """Each name is a fixed road of scenarios.py or a family of roads.py, or ``roads`` (the
    families in turn); no name is both, none is missing."""
    fixed, families = set(SCENARIOS), set(ROAD_FAMILIES)
    assert not fixed & families and "roads" not in fixed | families
    assert fixed | families | {"roads"} == literal("simulation.scenario")


@pytest.mark.parametrize(
    ("command", "option", "key"),
    [
        ("prepare", "--source", "data.source"),
        ("stats", "--source", "data.source"),
        ("stats", "--against-source", "data.source"),
        ("calibrate", "--real-source", "data.source"),
        ("simulate", "--scenario", "simulation.scenario"),
        ("calibrate", "--scenario", "simulation.scenario"),
        ("prepare", "--units", "data.units"),
        ("predict", "--units", "data.units"),
    ],
)
def test_the_command_lines_choices_follow_the_config(command: str, option: str, key: str) -> None:
    assert choices(command, option) == literal(key)


def test_the_plot_kinds_are_the_scene_figures_the_curves_and_the_roads() -> None:
    assert choices("plot", "kind") == {*SCENE_FIGURES, "curves", "roads"}
