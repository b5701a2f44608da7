"""The built-in road scenarios as plain data: nodes, edges with road lane ids, links, demand.

Every edge lists its road lane ids leftmost first (1 = leftmost main lane); lanes are added
and dropped on the right. Ramps and auxiliary lanes have their own ids (NGSIM US-101
style). Straight roads run along +y with the left road edge at x = 0, so x is lateral
(increasing to the right) and y longitudinal, as NGSIM's Local_X / Local_Y.

Edge shapes are left road borders (SUMO's ``spreadType="right"``: lanes lie to the right of
the shape), in metres, in the network frame (netconvert keeps it: no offset).
"""

from __future__ import annotations

import typing
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sammp_ext.config import FixedScenario

LANE_WIDTH_M = 3.7  # 12 ft, as NGSIM's freeways


@dataclass(frozen=True)
class Edge:
    """A road section: ``lanes`` road lane ids leftmost first; ``shape`` (P, 2) left border."""

    id: str
    start: str
    end: str
    lanes: tuple[int, ...]
    shape: tuple[tuple[float, float], ...]
    speed: float  # speed limit [m/s]


@dataclass(frozen=True)
class Link:
    """Edge ``src`` continues into ``dst``; ``lanes``: (road lane id in src, id in dst)."""

    src: str
    dst: str
    lanes: tuple[tuple[int, int], ...]


@dataclass(frozen=True)
class Entry:
    """Where traffic enters: ``routes`` are (edge ids, probability); ``main`` entries get the
    main-road demand per lane, the others the ramp demand spread over their lanes."""

    edge: str
    main: bool
    routes: tuple[tuple[tuple[str, ...], float], ...]


@dataclass(frozen=True)
class Scenario:
    name: str
    nodes: dict[str, tuple[float, float]]
    edges: tuple[Edge, ...]
    links: tuple[Link, ...]
    entries: tuple[Entry, ...]
    reference_lane: int  # road lane id whose centerline is the reference line
    lane_roles: dict[int, str]  # road lane id -> what it is (documentation, simulation.json)
    lane_width_m: float = LANE_WIDTH_M
    # y range recorded (as NGSIM's study area); None: the whole network
    study_area: tuple[float, float] | None = None
    # the edge whose speed limit is `simulation.bottleneck_speed_m_s` (a downstream queue)
    bottleneck_edge: str | None = None

    def edge(self, edge_id: str) -> Edge:
        return next(e for e in self.edges if e.id == edge_id)

    @property
    def has_ramp(self) -> bool:
        """Some entry takes the ramp demand (``simulation.ramp_demand_veh_h``)."""
        return any(not entry.main for entry in self.entries)


def _straight(y0: float, y1: float, x: float = 0.0) -> tuple[tuple[float, float], ...]:
    return ((x, y0), (x, y1))


def _ramp(
    x_far: float, x_near: float, y_far: float, y_near: float, y_parallel: float, step: float = 5.0
) -> tuple[tuple[float, float], ...]:
    """A ramp border from (x_far, y_far) to (x_near, y_near), smooth (C1, smoothstep in x) and
    parallel to the road over the part between ``y_parallel`` and ``y_near``."""
    y_bend = np.linspace(y_far, y_parallel, max(2, round(abs(y_parallel - y_far) / step) + 1))
    u = (y_bend - y_far) / (y_parallel - y_far)
    x_bend = x_far + (x_near - x_far) * (3 * u**2 - 2 * u**3)
    points = [*zip(x_bend.tolist(), y_bend.tolist(), strict=True), (x_near, y_near)]
    return tuple((float(x), float(y)) for x, y in points)


def _same(lanes: tuple[int, ...]) -> tuple[tuple[int, int], ...]:
    return tuple((k, k) for k in lanes)


def ngsim_like() -> Scenario:
    """US-101-like: 640 m straight, 5 main lanes; an on-ramp (7) becomes an auxiliary lane (6)
    that becomes the off-ramp (8): a weaving section between y = 120 and y = 520 m."""
    w = LANE_WIDTH_M
    main, weave = (1, 2, 3, 4, 5), (1, 2, 3, 4, 5, 6)
    x_aux = 5 * w  # left border of the auxiliary lane and of both ramps where they join
    edges = (
        Edge("main_in", "A", "B", main, _straight(0.0, 120.0), 29.0),
        Edge("onramp", "R", "B", (7,), _ramp(x_aux + 8.0, x_aux, 0.0, 120.0, 90.0), 25.0),
        Edge("weave", "B", "C", weave, _straight(120.0, 520.0), 29.0),
        Edge("main_out", "C", "D", main, _straight(520.0, 640.0), 29.0),
        Edge(
            "offramp",
            "C",
            "F",
            (8,),
            tuple(reversed(_ramp(x_aux + 8.0, x_aux, 640.0, 520.0, 550.0))),
            25.0,
        ),
    )
    return Scenario(
        name="ngsim-like",
        nodes={
            "A": (0.0, 0.0),
            "R": (x_aux + 8.0, 0.0),
            "B": (0.0, 120.0),
            "C": (0.0, 520.0),
            "D": (0.0, 640.0),
            "F": (x_aux + 8.0, 640.0),
        },
        edges=edges,
        links=(
            Link("main_in", "weave", _same(main)),
            Link("onramp", "weave", ((7, 6),)),
            Link("weave", "main_out", _same(main)),
            Link("weave", "offramp", ((6, 8),)),
        ),
        entries=(
            Entry(
                "main_in",
                True,
                ((("main_in", "weave", "main_out"), 0.9), (("main_in", "weave", "offramp"), 0.1)),
            ),
            Entry(
                "onramp",
                False,
                ((("onramp", "weave", "main_out"), 0.7), (("onramp", "weave", "offramp"), 0.3)),
            ),
        ),
        reference_lane=3,
        lane_roles={
            **{k: "main" for k in main},
            6: "auxiliary (on-ramp to off-ramp)",
            7: "on-ramp",
            8: "off-ramp",
        },
    )


def merge() -> Scenario:
    """3 main lanes; an on-ramp (5) joins as an acceleration lane (4) that ends at y = 450 m
    (forced merge), then the right main lane (3) ends at y = 650 m (lane drop to 2 lanes)."""
    w = LANE_WIDTH_M
    edges = (
        Edge("main_in", "A", "B", (1, 2, 3), _straight(0.0, 200.0), 29.0),
        Edge("onramp", "R", "B", (5,), _ramp(3 * w + 8.0, 3 * w, 50.0, 200.0, 170.0), 25.0),
        Edge("accel", "B", "C", (1, 2, 3, 4), _straight(200.0, 450.0), 29.0),
        Edge("drop", "C", "D", (1, 2, 3), _straight(450.0, 650.0), 29.0),
        Edge("main_out", "D", "E", (1, 2), _straight(650.0, 850.0), 29.0),
    )
    route = ("accel", "drop", "main_out")
    return Scenario(
        name="merge",
        nodes={
            "A": (0.0, 0.0),
            "R": (3 * w + 8.0, 50.0),
            "B": (0.0, 200.0),
            "C": (0.0, 450.0),
            "D": (0.0, 650.0),
            "E": (0.0, 850.0),
        },
        edges=edges,
        links=(
            Link("main_in", "accel", _same((1, 2, 3))),
            Link("onramp", "accel", ((5, 4),)),
            Link("accel", "drop", _same((1, 2, 3))),
            Link("drop", "main_out", _same((1, 2))),
        ),
        entries=(
            Entry("main_in", True, ((("main_in", *route), 1.0),)),
            Entry("onramp", False, ((("onramp", *route), 1.0),)),
        ),
        reference_lane=2,
        lane_roles={
            1: "main",
            2: "main",
            3: "main, ends at the lane drop",
            4: "acceleration lane (ends)",
            5: "on-ramp",
        },
    )


def _s_curve(
    straight: float, radius: float, angle: float, step: float = 2.0
) -> tuple[np.ndarray, int]:
    """Left border of straight, left arc, right arc, straight, starting at (0, 0) heading +y.

    Returns (P, 2) points and the index of the inflection point.
    """
    arc = radius * angle
    s = np.arange(0.0, 2 * straight + 2 * arc + step / 2, step)
    kappa = np.select(  # curvature [1/m], left positive
        [s < straight, s < straight + arc, s < straight + 2 * arc], [0.0, 1 / radius, -1 / radius]
    )
    heading = np.pi / 2 + np.concatenate([[0.0], np.cumsum(kappa[:-1] * step)])
    steps = np.stack([np.cos(heading[1:]), np.sin(heading[1:])], axis=1) * step
    points = np.concatenate([[[0.0, 0.0]], np.cumsum(steps, axis=0)])
    return points, int(np.argmin(np.abs(s - straight - arc)))


def curve() -> Scenario:
    """3 lanes on an S-curve: 150 m straight, a left arc and a right arc (R = 300 m, 240 m
    each: the curvature changes sign at the joint of the two edges), 150 m straight."""
    points, mid = _s_curve(straight=150.0, radius=300.0, angle=0.8)
    pts = [(float(x), float(y)) for x, y in np.round(points, 3)]
    lanes = (1, 2, 3)
    return Scenario(
        name="curve",
        nodes={"A": pts[0], "M": pts[mid], "B": pts[-1]},
        edges=(
            Edge("s_left", "A", "M", lanes, tuple(pts[: mid + 1]), 25.0),
            Edge("s_right", "M", "B", lanes, tuple(pts[mid:]), 25.0),
        ),
        links=(Link("s_left", "s_right", _same(lanes)),),
        entries=(Entry("s_left", True, ((("s_left", "s_right"), 1.0),)),),
        reference_lane=2,
        lane_roles={k: "main" for k in lanes},
    )


# US-101 study area (NGSIM, Hollywood Freeway): lanes 3.5 m apart, the left border 0.45 m
# right of Local_X = 0 (both measured on the lateral peaks of the shared real tracks:
# lane centres at 2.2, 5.7, 9.2, 12.65, 16.1 m). The auxiliary lane is 442 m long and starts
# 101 m after the main lanes begin in the CAD drawing (centerlines101.txt, 741 m long),
# taken as the 640 m study area centred in it: the Ventura on-ramp joins at y = 50 m, the
# Cahuenga off-ramp leaves at y = 492 m.
US101_LANE_WIDTH_M = 3.5
US101_LEFT_BORDER_M = 0.45
US101_LENGTH_M = 640.0
US101_AUX_START_M = 50.0
US101_AUX_END_M = 492.0
US101_APPROACH_M = 150.0  # unrecorded road upstream: vehicles enter the study area moving
US101_EXIT_M = 250.0  # unrecorded road downstream, with the bottleneck's speed limit


def us101() -> Scenario:
    """The NGSIM US-101 study area: 640 m, 5 main lanes, the auxiliary lane (6) from the
    Ventura on-ramp (7) to the Cahuenga off-ramp (8); an unrecorded approach upstream and a
    downstream exit whose speed limit (the bottleneck) backs congestion up into the area."""
    w, x0 = US101_LANE_WIDTH_M, US101_LEFT_BORDER_M
    main, weave = (1, 2, 3, 4, 5), (1, 2, 3, 4, 5, 6)
    x_aux = x0 + 5 * w
    y_in, y_a, y_b = -US101_APPROACH_M, US101_AUX_START_M, US101_AUX_END_M
    y_end, y_exit = US101_LENGTH_M, US101_LENGTH_M + US101_EXIT_M
    ramp_x = x_aux + 10.0
    edges = (
        Edge("main_in", "A", "B", main, _straight(y_in, y_a, x0), 29.0),
        Edge("onramp", "R", "B", (7,), _ramp(ramp_x, x_aux, y_in, y_a, y_a - 40.0), 20.0),
        Edge("weave", "B", "C", weave, _straight(y_a, y_b, x0), 29.0),
        Edge("main_out", "C", "D", main, _straight(y_b, y_end, x0), 29.0),
        Edge("exit", "D", "E", main, _straight(y_end, y_exit, x0), 29.0),
        Edge(
            "offramp",
            "C",
            "F",
            (8,),
            tuple(reversed(_ramp(ramp_x, x_aux, y_b + 150.0, y_b, y_b + 40.0))),
            20.0,
        ),
    )
    through = ("main_in", "weave", "main_out", "exit")
    return Scenario(
        name="us101",
        nodes={
            "A": (x0, y_in),
            "R": (ramp_x, y_in),
            "B": (x0, y_a),
            "C": (x0, y_b),
            "D": (x0, y_end),
            "E": (x0, y_exit),
            "F": (ramp_x, y_b + 150.0),
        },
        edges=edges,
        links=(
            Link("main_in", "weave", _same(main)),
            Link("onramp", "weave", ((7, 6),)),
            Link("weave", "main_out", _same(main)),
            Link("weave", "offramp", ((6, 8),)),
            Link("main_out", "exit", _same(main)),
        ),
        entries=(
            Entry(
                "main_in",
                True,
                ((through, 0.9), (("main_in", "weave", "offramp"), 0.1)),
            ),
            Entry(
                "onramp",
                False,
                ((("onramp", *through[1:]), 0.7), (("onramp", "weave", "offramp"), 0.3)),
            ),
        ),
        reference_lane=3,
        lane_roles={
            **{k: "main" for k in main},
            6: "auxiliary (Ventura on-ramp to Cahuenga off-ramp)",
            7: "on-ramp (Ventura Boulevard)",
            8: "off-ramp (Cahuenga Boulevard)",
        },
        lane_width_m=w,
        study_area=(0.0, US101_LENGTH_M),
        bottleneck_edge="exit",
    )


# Each name of the config's FixedScenario is the function of that name here ("-" as "_"): its
# road. The rest of what the name gives (drivers, demand, a grid of traffic states: us101's
# calibration) is sammp_ext.config.SCENARIO_DEFAULTS, which every SimulationConfig of that
# scenario takes for the keys it is not given, so simulate, calibrate, build_cache and the
# ablations all get the same scenario from the same name.
SCENARIOS: dict[str, Callable[..., Scenario]] = {
    name: globals()[name.replace("-", "_")] for name in typing.get_args(FixedScenario)
}
