"""Generated roads: a road family and a seed give a geometry, compiled by netconvert.

Where the built-in scenarios (``scenarios.py``) are fixed roads along +y whose lanes the
scenario wires by hand, a generated road is drawn from documented ranges (``RANGES``) by
its seed and lets netconvert build the junctions: their connections, priorities, traffic
lights and the internal lanes through them. Every road is turned by a random angle about
the origin, so that no family runs along an axis a model could learn. Families
(``ROAD_FAMILIES``):

- ``roundabout``: a ring of radius ``radius_m`` with ``ring_lanes`` lanes, 3-5 two-way arms
  at random angles (at least ``min_arm_gap_deg`` apart), ``arm_lanes`` lanes each way;
  SUMO's roundabout rules (the ring has priority, entries yield), driven anticlockwise.
- ``intersection``: 3 or 4 arms at right angles give or take ``angle_jitter_deg``, one or
  two lanes each way, a left-turn pocket of ``pocket_m`` on every approach (when drawn),
  controlled by priority to the main road (the first and opposite arm), a traffic light
  (SUMO's static programme) or an all-way stop. Under priority the junction carries
  ``PRIORITY_DEMAND`` of a controlled one's demand and the minor arms ``MINOR_DEMAND`` of
  the main arms' (above that, left turns across two main lanes each way find no gaps and
  queue for minutes: measured).
- ``winding-road``: one direction, 2-3 lanes, ``bends`` arcs of radius ``bend_radius_m``,
  turning left or right by ``bend_deg``, with straights between; each bend's speed limit
  from a lateral acceleration of ``LATERAL_ACCEL_M_S2``.
- ``ramp-merge``: a straight road of 2-3 lanes, an on-ramp joining from the right at
  ``ramp_deg`` into an acceleration lane of ``accel_lane_m`` that drops at its end, and
  (when drawn) the right main lane dropping ``drop_after_m`` further on.

Demand: every entry lane gets ``simulation.demand_veh_h_lane`` times a factor of
``entry_demand``, spread over the ways out (roundabout: equal; intersection: straight 0.5,
left and right 0.25 each; the ramp's share is ``simulation.ramp_demand_veh_h``), as one
Poisson flow per origin and destination that SUMO routes itself.

``roads`` cycles the families by seed (seed k: ``ROAD_FAMILIES[k % 4]``), so that any four
consecutive seeds give one road of each. A road's name is ``<family>-<seed>``.
"""

from __future__ import annotations

import dataclasses
import math
import typing
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sammp_ext.config import RoadFamily, SimulationConfig

LANE_WIDTH_M = 3.5
URBAN_SPEED_M_S = 13.89  # 50 km/h
LATERAL_ACCEL_M_S2 = 2.0  # a bend's speed limit: sqrt(LATERAL_ACCEL * radius) ...
MAX_BEND_SPEED_M_S = 25.0  # ... at most this
MINOR_DEMAND = 0.5  # a priority intersection's minor arms: this share of the main arms'
PRIORITY_DEMAND = 0.6  # a priority intersection's demand: this share of a controlled one's
_POINT_STEP_M = 2.0  # arc points this far apart
_SALT = 24  # seeds of the geometry apart from SUMO's seeds of the traffic


@dataclass(frozen=True)
class Choice:
    """A discrete draw: one of ``options``, each equally likely (a repeated option weighs
    more)."""

    options: tuple[Any, ...]


# Each family's drawn parameters: name -> (low, high) of a uniform draw, or a Choice.
# docs/sumo.md lists them.
RANGES: dict[str, dict[str, tuple[float, float] | Choice]] = {
    "roundabout": {
        "radius_m": (14.0, 35.0),
        "ring_lanes": Choice((1, 1, 2)),
        "arms": Choice((3, 4, 4, 5)),
        "arm_lanes": Choice((1, 1, 2)),  # at most ring_lanes
        "arm_length_m": (120.0, 180.0),
        "min_arm_gap_deg": (50.0, 50.0),
        "entry_demand": (0.6, 1.4),
    },
    "intersection": {
        "arms": Choice((3, 4, 4)),
        "angle_jitter_deg": (-20.0, 20.0),
        "main_lanes": Choice((1, 2)),
        "minor_lanes": Choice((1, 1, 2)),
        "pocket": Choice((False, True)),
        "pocket_m": (30.0, 60.0),
        "control": Choice(("priority", "traffic_light", "allway_stop")),
        "arm_length_m": (120.0, 180.0),
        "entry_demand": (0.6, 1.4),
    },
    "winding-road": {
        "lanes": Choice((2, 3)),
        "bends": Choice((3, 4, 5)),
        "bend_radius_m": (60.0, 400.0),
        "bend_deg": (15.0, 70.0),
        "straight_m": (30.0, 120.0),
        "entry_demand": (0.6, 1.4),
    },
    "ramp-merge": {
        "lanes": Choice((2, 3)),
        "approach_m": (150.0, 250.0),
        "ramp_deg": (8.0, 20.0),
        "ramp_length_m": (100.0, 160.0),
        "accel_lane_m": (80.0, 220.0),
        "second_drop": Choice((False, True)),
        "drop_after_m": (150.0, 250.0),
        "exit_m": (150.0, 250.0),
        "entry_demand": (0.6, 1.4),
    },
}
ROAD_FAMILIES: tuple[str, ...] = typing.get_args(RoadFamily)


@dataclass(frozen=True)
class RoadEdge:
    """A plain-XML edge: ``shape`` (P, 2) its centre line for a two-way road or its centre
    for a one-way one (netconvert spreads the lanes about it), metres."""

    id: str
    start: str
    end: str
    lanes: int
    shape: tuple[tuple[float, float], ...]
    speed: float  # [m/s]
    priority: int = 1
    spread: str = "right"  # SUMO's spreadType: "right" for a two-way road, "center" one-way


@dataclass(frozen=True)
class Road:
    """A generated road: nodes (id -> (x, y, SUMO node type)), edges, the demand (``trips``:
    (from edge, to edge, share of the entry's flow); ``entries``: entry edge -> veh/h per
    lane as a factor of the config's demand, or a negative factor: the ramp, whose total is
    ``ramp_demand_veh_h``), roundabouts (ring node ids, ring edge ids), the drawn
    ``parameters``; ``name`` ``<family>-<seed>`` (set by ``generate_road``)."""

    nodes: dict[str, tuple[float, float, str]]
    edges: tuple[RoadEdge, ...]
    entries: dict[str, float]
    trips: tuple[tuple[str, str, float], ...]
    parameters: dict[str, Any]
    roundabouts: tuple[tuple[tuple[str, ...], tuple[str, ...]], ...] = field(default=())
    name: str = ""
    family: str = ""
    seed: int = 0

    bottleneck_edge = None  # as a fixed Scenario's: a generated road has no bottleneck

    def edge(self, edge_id: str) -> RoadEdge:
        return next(e for e in self.edges if e.id == edge_id)

    @property
    def has_ramp(self) -> bool:
        """Some entry takes the ramp demand (``simulation.ramp_demand_veh_h``)."""
        return any(factor < 0 for factor in self.entries.values())


def _draw(rng: np.random.Generator, family: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, spec in RANGES[family].items():
        if isinstance(spec, Choice):
            out[name] = spec.options[int(rng.integers(len(spec.options)))]
        else:
            out[name] = float(rng.uniform(spec[0], spec[1]))
    return out


def _range(family: str, name: str) -> tuple[float, float]:
    """The uniform range of a parameter drawn more than once (per arm, per bend)."""
    spec = RANGES[family][name]
    assert not isinstance(spec, Choice), name
    return spec


def _turn(points: np.ndarray, angle: float) -> tuple[tuple[float, float], ...]:
    c, s = math.cos(angle), math.sin(angle)
    turned = points @ np.array([[c, s], [-s, c]])
    return tuple((round(float(x), 3), round(float(y), 3)) for x, y in turned)


def _point(radius: float, angle: float) -> np.ndarray:
    return np.array([radius * math.cos(angle), radius * math.sin(angle)])


def _segment(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.stack([a, b])


def roundabout(rng: np.random.Generator) -> Road:
    p = _draw(rng, "roundabout")
    p["arm_lanes"] = min(p["arm_lanes"], p["ring_lanes"])
    n, radius = int(p["arms"]), p["radius_m"]
    gap = math.radians(p["min_arm_gap_deg"])
    # arm angles: equal spacing, each moved by up to half the room the minimum gap leaves
    slack = max(0.0, 2 * math.pi / n - gap) / 2
    angles = np.sort(2 * math.pi * np.arange(n) / n + rng.uniform(-slack, slack, n))
    p["arm_angles_deg"] = [round(math.degrees(a) % 360, 1) for a in angles]
    turn = float(rng.uniform(0, 2 * math.pi))
    ring_speed = round(math.sqrt(LATERAL_ACCEL_M_S2 * radius), 2)
    nodes: dict[str, tuple[float, float, str]] = {}
    edges = []
    for k, a in enumerate(angles):
        ring_xy = _turn(_point(radius, a)[None], turn)[0]
        far = _turn(_point(radius + p["arm_length_m"], a)[None], turn)[0]
        nodes[f"c{k}"] = (*ring_xy, "priority")
        nodes[f"o{k}"] = (*far, "dead_end")
        arm = np.stack([_point(radius + p["arm_length_m"], a), _point(radius, a)])
        lanes = int(p["arm_lanes"])
        edges.append(RoadEdge(f"in{k}", f"o{k}", f"c{k}", lanes, _turn(arm, turn), URBAN_SPEED_M_S))
        edges.append(
            RoadEdge(f"out{k}", f"c{k}", f"o{k}", lanes, _turn(arm[::-1], turn), URBAN_SPEED_M_S)
        )
        a1 = angles[(k + 1) % n] + (2 * math.pi if k == n - 1 else 0.0)
        steps = max(3, math.ceil((a1 - a) * radius / _POINT_STEP_M) + 1)
        arc = np.stack([_point(radius, t) for t in np.linspace(a, a1, steps)])
        edges.append(
            RoadEdge(
                f"ring{k}", f"c{k}", f"c{(k + 1) % n}", int(p["ring_lanes"]), _turn(arc, turn),
                ring_speed, priority=2, spread="center",
            )
        )  # fmt: skip
    factors = rng.uniform(*_range("roundabout", "entry_demand"), n)
    trips = tuple(
        (f"in{i}", f"out{j}", 1.0 / (n - 1)) for i in range(n) for j in range(n) if i != j
    )
    return Road(
        parameters=p,
        nodes=nodes,
        edges=tuple(edges),
        entries={f"in{k}": float(f) for k, f in enumerate(factors)},
        trips=trips,
        roundabouts=((tuple(f"c{k}" for k in range(n)), tuple(f"ring{k}" for k in range(n))),),
    )


def intersection(rng: np.random.Generator) -> Road:
    p = _draw(rng, "intersection")
    jitter = np.radians(rng.uniform(*_range("intersection", "angle_jitter_deg"), 4))
    jitter[0] = 0.0  # the first arm fixes the frame (the turn below moves it)
    arms = list(range(4))
    if p["arms"] == 3:  # a T or Y: one minor arm left out
        arms.remove(int(rng.choice([1, 3])))
    angles = {k: math.pi / 2 * k + jitter[k] for k in arms}
    p["arm_angles_deg"] = [round(math.degrees(angles[k]) % 360, 1) for k in arms]
    turn = float(rng.uniform(0, 2 * math.pi))
    control = str(p["control"])
    nodes: dict[str, tuple[float, float, str]] = {"J": (0.0, 0.0, control)}
    edges = []
    length = p["arm_length_m"]
    for k in arms:
        main = k in (0, 2)
        lanes = int(p["main_lanes"] if main else p["minor_lanes"])
        priority = 2 if main else 1
        a = angles[k]
        nodes[f"o{k}"] = (*_turn(_point(length, a)[None], turn)[0], "dead_end")
        far, near = _point(length, a), np.zeros(2)
        edges.append(
            RoadEdge(f"out{k}", "J", f"o{k}", lanes, _turn(_segment(near, far), turn),
                     URBAN_SPEED_M_S, priority)
        )  # fmt: skip
        if p["pocket"]:
            split = _point(p["pocket_m"], a)
            nodes[f"p{k}"] = (*_turn(split[None], turn)[0], "priority")
            edges.append(
                RoadEdge(f"in{k}", f"p{k}", "J", lanes + 1, _turn(_segment(split, near), turn),
                         URBAN_SPEED_M_S, priority)
            )  # fmt: skip
            edges.append(
                RoadEdge(f"approach{k}", f"o{k}", f"p{k}", lanes,
                         _turn(_segment(far, split), turn), URBAN_SPEED_M_S, priority)
            )  # fmt: skip
        else:
            edges.append(
                RoadEdge(f"in{k}", f"o{k}", "J", lanes, _turn(_segment(far, near), turn),
                         URBAN_SPEED_M_S, priority)
            )  # fmt: skip
    first_edge = {k: f"approach{k}" if p["pocket"] else f"in{k}" for k in arms}
    trips = []
    for k in arms:
        shares = {(k + 2) % 4: 0.5, (k + 1) % 4: 0.25, (k + 3) % 4: 0.25}  # straight, l, r
        ways = {j: s for j, s in shares.items() if j in arms}
        total = sum(ways.values())
        trips += [(first_edge[k], f"out{j}", s / total) for j, s in sorted(ways.items())]
    # under priority the minor road carries MINOR_DEMAND of the main road's demand per lane
    # and the whole junction PRIORITY_DEMAND of a controlled one's (its left turns across two
    # main lanes each way find no gaps above that: queues of minutes, measured)
    factors = rng.uniform(*_range("intersection", "entry_demand"), len(arms))
    if control == "priority":
        factors *= PRIORITY_DEMAND * np.array([1.0 if k in (0, 2) else MINOR_DEMAND for k in arms])
    return Road(
        parameters=p,
        nodes=nodes,
        edges=tuple(edges),
        entries={first_edge[k]: float(f) for k, f in zip(arms, factors, strict=True)},
        trips=tuple(trips),
    )


def _bends(
    p: dict[str, Any], rng: np.random.Generator
) -> tuple[np.ndarray, list[int], list[float]]:
    """Centre line (P, 2) from (0, 0) heading +x: straight, bend, straight, ... straight;
    the point index where each bend ends, and each bend's radius."""
    points = [np.zeros(2)]
    heading = 0.0
    ends, radii = [], []

    def straight(length: float) -> None:
        steps = max(1, math.ceil(length / 20.0))
        for _ in range(steps):
            points.append(
                points[-1] + length / steps * np.array([math.cos(heading), math.sin(heading)])
            )

    for _ in range(int(p["bends"])):
        straight(float(rng.uniform(*_range("winding-road", "straight_m"))))
        radius = float(rng.uniform(*_range("winding-road", "bend_radius_m")))
        angle = math.radians(float(rng.uniform(*_range("winding-road", "bend_deg"))))
        side = 1.0 if rng.random() < 0.5 else -1.0
        steps = max(2, math.ceil(radius * angle / _POINT_STEP_M))
        for _ in range(steps):
            # an exact chord step along the circle: turn half, advance, turn half
            d = angle / steps
            heading += side * d / 2
            points.append(
                points[-1]
                + 2 * radius * math.sin(d / 2) * np.array([math.cos(heading), math.sin(heading)])
            )
            heading += side * d / 2
        ends.append(len(points) - 1)
        radii.append(radius)
        p.setdefault("bend_list", []).append(
            {"radius_m": round(radius, 1), "deg": round(math.degrees(angle) * side, 1)}
        )
    straight(float(rng.uniform(*_range("winding-road", "straight_m"))))
    return np.stack(points), ends, radii


def winding_road(rng: np.random.Generator) -> Road:
    p = _draw(rng, "winding-road")
    del p["bend_radius_m"], p["bend_deg"], p["straight_m"]  # drawn per bend below
    line, ends, radii = _bends(p, rng)
    turn = float(rng.uniform(0, 2 * math.pi))
    # two edges, joined at the end of the middle bend (3 bends at least: both get one)
    half = len(ends) // 2
    cut = ends[half - 1]
    pieces = (line[: cut + 1], line[cut:])
    speed_first, speed_second = (
        min(MAX_BEND_SPEED_M_S, math.sqrt(LATERAL_ACCEL_M_S2 * min(part)))
        for part in (radii[:half], radii[half:])
    )
    nodes = {
        "A": (*_turn(line[:1], turn)[0], "dead_end"),
        "M": (*_turn(line[cut : cut + 1], turn)[0], "priority"),
        "B": (*_turn(line[-1:], turn)[0], "dead_end"),
    }
    lanes = int(p["lanes"])
    edges = (
        RoadEdge("first", "A", "M", lanes, _turn(pieces[0], turn), round(speed_first, 2),
                 spread="center"),
        RoadEdge("second", "M", "B", lanes, _turn(pieces[1], turn), round(speed_second, 2),
                 spread="center"),
    )  # fmt: skip
    factor = float(rng.uniform(*_range("winding-road", "entry_demand")))
    return Road(
        parameters=p,
        nodes=nodes,
        edges=edges,
        entries={"first": factor},
        trips=(("first", "second", 1.0),),
    )


def ramp_merge(rng: np.random.Generator) -> Road:
    p = _draw(rng, "ramp-merge")
    lanes = int(p["lanes"])
    w = LANE_WIDTH_M
    x_merge = p["approach_m"]
    x_drop = x_merge + p["accel_lane_m"]
    x_second = x_drop + p["drop_after_m"]
    x_end = (x_second if p["second_drop"] else x_drop) + p["exit_m"]

    # centre lines of one-way edges (spread "center"): a road of n lanes is centred n w / 2
    # right of the left border y = 0
    def centre(n: int) -> float:
        return -n * w / 2

    ramp_angle = math.radians(p["ramp_deg"])
    ramp_end = np.array([x_merge, -(lanes + 0.5) * w])
    ramp_start = ramp_end - p["ramp_length_m"] * np.array(
        [math.cos(ramp_angle), math.sin(ramp_angle)]
    )
    turn = float(rng.uniform(0, 2 * math.pi))
    xs = {"A": 0.0, "B": x_merge, "C": x_drop, "D": x_second, "E": x_end}
    nodes: dict[str, tuple[float, float, str]] = {
        "A": (*_turn(np.array([[0.0, centre(lanes)]]), turn)[0], "dead_end"),
        "R": (*_turn(ramp_start[None], turn)[0], "dead_end"),
    }
    spans = [("main_in", "A", "B", lanes), ("accel", "B", "C", lanes + 1)]
    if p["second_drop"]:
        spans += [("drop", "C", "D", lanes), ("main_out", "D", "E", lanes - 1)]
    else:
        spans += [("main_out", "C", "E", lanes)]
    edges = []
    for edge_id, a, b, n in spans:
        y = centre(n)
        if b not in nodes:
            nodes[b] = (
                *_turn(np.array([[xs[b], y]]), turn)[0],
                "dead_end" if b == "E" else "priority",
            )
        start = np.array([xs[a], y])
        end = np.array([xs[b], y])
        edges.append(
            RoadEdge(edge_id, a, b, n, _turn(_segment(start, end), turn), 25.0, spread="center")
        )
    edges.append(
        RoadEdge("onramp", "R", "B", 1, _turn(_segment(ramp_start, ramp_end), turn), 20.0,
                 spread="center")
    )  # fmt: skip
    factor = float(rng.uniform(*_range("ramp-merge", "entry_demand")))
    return Road(
        parameters=p,
        nodes=nodes,
        edges=tuple(edges),
        entries={"main_in": factor, "onramp": -1.0},
        trips=(("main_in", "main_out", 1.0), ("onramp", "main_out", 1.0)),
    )


# each family's generator: the function of its name ("-" as "_"), drawing from its RANGES
_GENERATORS: dict[str, Callable[[np.random.Generator], Road]] = {
    family: globals()[family.replace("-", "_")] for family in ROAD_FAMILIES
}


def road_family(scenario: str, seed: int) -> str:
    """The family of the road ``seed`` of scenario ``scenario`` (``roads`` cycles them)."""
    return ROAD_FAMILIES[seed % len(ROAD_FAMILIES)] if scenario == "roads" else scenario


def generate_road(scenario: str, seed: int) -> Road:
    """The road of ``seed`` in family ``scenario`` (or ``roads``: the family by seed)."""
    family = road_family(scenario, seed)
    rng = np.random.default_rng([_SALT, ROAD_FAMILIES.index(family), seed])
    road = _GENERATORS[family](rng)
    rounded = {k: round(v, 2) if isinstance(v, float) else v for k, v in road.parameters.items()}
    return dataclasses.replace(
        road, name=f"{family}-{seed}", family=family, seed=seed, parameters=rounded
    )


def _fmt(v: float) -> str:
    return f"{v:.3f}"


def road_plain_xml(road: Road) -> dict[str, ET.Element]:
    """The ``nod`` and ``edg`` plain-XML documents (netconvert makes the connections)."""
    nodes = ET.Element("nodes")
    for node_id, (x, y, kind) in road.nodes.items():
        ET.SubElement(nodes, "node", id=node_id, x=_fmt(x), y=_fmt(y), type=kind)
    edges = ET.Element("edges")
    for e in road.edges:
        ET.SubElement(
            edges,
            "edge",
            id=e.id,
            attrib={
                "from": e.start,
                "to": e.end,
                "numLanes": str(e.lanes),
                "speed": _fmt(e.speed),
                "priority": str(e.priority),
                "width": _fmt(LANE_WIDTH_M),
                "spreadType": e.spread,
                "shape": " ".join(f"{_fmt(x)},{_fmt(y)}" for x, y in e.shape),
            },
        )
    for ring_nodes, ring_edges in road.roundabouts:
        ET.SubElement(edges, "roundabout", nodes=" ".join(ring_nodes), edges=" ".join(ring_edges))
    return {"nod": nodes, "edg": edges}


def road_flows(road: Road, config: SimulationConfig, end: float) -> list[ET.Element]:
    """One Poisson flow per (entry, way out) of the road, ``type="traffic"``, SUMO-routed."""
    flows = []
    for src, dst, share in road.trips:
        factor = road.entries[src]  # every trip starts at an entry
        if factor < 0:
            veh_h = config.ramp_demand_veh_h * share
        else:
            veh_h = config.demand_veh_h_lane * factor * road.edge(src).lanes * share
        if veh_h <= 0:
            continue
        flows.append(
            ET.Element(
                "flow",
                id=f"{src}.{dst}",
                type="traffic",
                attrib={"from": src, "to": dst},
                begin="0",
                end=f"{end:.6g}",
                period=f"exp({veh_h / 3600.0:.6g})",
                departLane="best",
                departSpeed="max",
            )
        )
    return flows
