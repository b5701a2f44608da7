"""lanes.routes.simple_routes on hand-worked graphs: branches, a ring entered once, a ring
without an entry, and the cap."""

from __future__ import annotations

import pytest

from lanes.routes import simple_routes


def test_branches_rings_and_lanes_on_no_route_from_an_entry() -> None:
    successors = {
        "a": ["b"], "b": ["c", "d"],  # a branch: two routes from a
        "e": ["r1"], "r1": ["r2", "out"], "r2": ["r1"],  # a ring entered from e
        "x": ["y"], "y": ["x"],  # a ring nothing enters
    }  # fmt: skip
    lanes = ["a", "b", "c", "d", "e", "out", "r1", "r2", "x", "y"]
    routes = simple_routes(lanes, successors, max_routes=10, too_many="too many")
    assert routes == [
        ("a", "b", "c"),
        ("a", "b", "d"),
        ("e", "r1", "r2"),  # once round the ring: r1 is already on the path
        ("e", "r1", "out"),
        ("x", "y"),  # the entry-less ring starts at its first lane in order
    ]
    assert {lane for r in routes for lane in r} == set(lanes)


def test_more_routes_than_the_cap_is_an_error() -> None:
    successors = {"s": ["a", "b", "c"]}
    with pytest.raises(ValueError, match="over the cap"):
        simple_routes(["s", "a", "b", "c"], successors, max_routes=2, too_many="over the cap")
