"""Lanes of a SUMO network file (``*.net.xml``): road lane ids and joined centerlines.

Road lane ids are consistent along the road (1 = leftmost), whatever SUMO's per-edge lane
index (0 = rightmost) is. A normal lane takes its id from its generic parameter
``sammp_lane_id`` (written by ``sammp_ext.simulation``); a network without these
parameters gets ``lanes on the edge - index`` (1 = leftmost of its edge). An internal
(junction) lane takes the id of the lane that leads into it, so a vehicle keeps the lane id
it had until it enters the next edge.

Two kinds of lane tokens. ``sumo_centerlines``: one road lane, the lane segments of one id
that connect, edge after edge (internal lanes included), joined into one polyline, so that
a lane window can run across edge boundaries (the highway scenarios, whose lanes keep their
ids along the road). ``sumo_route_centerlines``: every path a vehicle can drive from an
entry lane to an exit lane through the junctions' internal lanes, as the routes of a
lanelet2 map (``lanes.lanelet2.lanelet_routes``), so that a token follows the lane through a
roundabout or an intersection, one token per way out (the generated roads). Coordinates are
the network's (the frame of SUMO's FCD ``x``, ``y``).
"""

from __future__ import annotations

import xml.parsers.expat
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np
import shapely

from lanes.centerline import Centerline
from lanes.errors import LaneFileError
from lanes.routes import simple_routes

LANE_ID_PARAM = "sammp_lane_id"


@dataclass(frozen=True)
class SumoLane:
    """One SUMO lane: ``shape`` (P, 2) in metres, in the direction of travel."""

    id: str
    edge: str
    index: int
    internal: bool
    width: float
    shape: np.ndarray


@dataclass(frozen=True)
class SumoNet:
    """The lanes of a network, the road lane id of each and what follows each lane.

    ``lane_ids`` maps a SUMO lane id (``edge_index``, internal ``:node_k_i`` included) to
    its road lane id; ``successors`` a SUMO lane id to the lanes a vehicle can drive into.
    """

    path: Path
    lanes: dict[str, SumoLane]
    lane_ids: dict[str, int]
    successors: dict[str, tuple[str, ...]]


class _NetParser:
    """Streams the net file with expat, so that every error names its line."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.parser = xml.parsers.expat.ParserCreate()
        self.parser.StartElementHandler = self._start
        self.parser.EndElementHandler = self._end
        self.lanes: dict[str, SumoLane] = {}
        self.params: dict[str, int] = {}
        self.lane_lines: dict[str, int] = {}
        self.links: list[tuple[str, str]] = []
        self._edge: tuple[str, bool] | None = None
        self._lane: str | None = None

    def error(self, message: str) -> LaneFileError:
        return LaneFileError(self.path, self.parser.CurrentLineNumber, message)

    def _attr(self, attrs: dict[str, str], tag: str, key: str) -> str:
        if key not in attrs:
            raise self.error(f"<{tag}> has no attribute {key!r}")
        return attrs[key]

    def _number(self, attrs: dict[str, str], tag: str, key: str, kind: type) -> float | int:
        text = self._attr(attrs, tag, key)
        try:
            return cast(float | int, kind(text))
        except ValueError:
            raise self.error(
                f"<{tag}> attribute {key}={text!r}: expected {kind.__name__}"
            ) from None

    def _shape(self, text: str) -> np.ndarray:
        try:
            points = np.array([p.split(",")[:2] for p in text.split()], dtype=np.float64)
        except ValueError:
            raise self.error(f"lane shape {text[:60]!r}: expected 'x,y x,y ...'") from None
        if points.ndim != 2 or len(points) < 2 or points.shape[1] != 2:
            raise self.error(f"lane shape {text[:60]!r}: expected at least 2 points 'x,y'")
        return points

    def _start(self, tag: str, attrs: dict[str, str]) -> None:
        if tag == "edge":
            self._edge = (self._attr(attrs, tag, "id"), attrs.get("function") == "internal")
        elif tag == "lane" and self._edge is not None:
            lane_id = self._attr(attrs, tag, "id")
            self.lanes[lane_id] = SumoLane(
                id=lane_id,
                edge=self._edge[0],
                index=int(self._number(attrs, tag, "index", int)),
                internal=self._edge[1],
                width=float(attrs.get("width", "3.2")),  # SUMO's default lane width
                shape=self._shape(self._attr(attrs, tag, "shape")),
            )
            self.lane_lines[lane_id] = self.parser.CurrentLineNumber
            self._lane = lane_id
        elif tag == "param" and self._lane is not None and attrs.get("key") == LANE_ID_PARAM:
            value = self._attr(attrs, tag, "value")
            if not value.lstrip("-").isdigit():
                raise self.error(f"lane {self._lane!r}: {LANE_ID_PARAM}={value!r}: expected int")
            self.params[self._lane] = int(value)
        elif tag == "connection":
            src = f"{self._attr(attrs, tag, 'from')}_{self._attr(attrs, tag, 'fromLane')}"
            via = attrs.get("via")
            dst = via or f"{self._attr(attrs, tag, 'to')}_{self._attr(attrs, tag, 'toLane')}"
            self.links.append((src, dst))

    def _end(self, tag: str) -> None:
        if tag == "edge":
            self._edge = None
        elif tag == "lane":
            self._lane = None

    def parse(self) -> None:
        try:
            with self.path.open("rb") as fh:
                self.parser.ParseFile(fh)
        except OSError as exc:
            raise LaneFileError(self.path, 0, f"cannot read SUMO network: {exc}") from exc
        except xml.parsers.expat.ExpatError as exc:
            raise LaneFileError(self.path, exc.lineno, f"not valid XML: {exc}") from exc


def read_sumo_net(path: str | Path) -> SumoNet:
    """Parse a SUMO ``.net.xml``: its lanes, their road lane ids and their successors."""
    p = _NetParser(Path(path))
    p.parse()
    if not p.lanes:
        raise LaneFileError(p.path, 1, "no <edge>/<lane> elements: expected a SUMO network")
    normal = [lane for lane in p.lanes.values() if not lane.internal]
    missing = [lane.id for lane in normal if lane.id not in p.params]
    if p.params and missing:
        raise LaneFileError(
            p.path,
            p.lane_lines[missing[0]],
            f"lane {missing[0]!r} has no {LANE_ID_PARAM} parameter while other lanes have one",
        )
    lane_counts: dict[str, int] = {}
    for lane in normal:
        lane_counts[lane.edge] = lane_counts.get(lane.edge, 0) + 1
    lane_ids = {
        lane.id: p.params[lane.id] if p.params else lane_counts[lane.edge] - lane.index
        for lane in normal
    }
    successors: dict[str, list[str]] = {}
    predecessor: dict[str, str] = {}
    for src, dst in p.links:
        if src in p.lanes and dst in p.lanes:
            successors.setdefault(src, []).append(dst)
            predecessor.setdefault(dst, src)
    for lane in p.lanes.values():
        if lane.internal:
            _inherit_id(lane.id, predecessor, lane_ids)
    return SumoNet(
        path=p.path,
        lanes=p.lanes,
        lane_ids=lane_ids,
        successors={k: tuple(v) for k, v in successors.items()},
    )


def _inherit_id(lane: str, predecessor: dict[str, str], lane_ids: dict[str, int]) -> None:
    """Give an internal lane the id of the first lane with an id up its predecessor chain."""
    chain = [lane]
    while chain[-1] not in lane_ids and predecessor.get(chain[-1], lane) not in chain:
        chain.append(predecessor[chain[-1]])
    if chain[-1] in lane_ids:
        for k in chain[:-1]:
            lane_ids[k] = lane_ids[chain[-1]]


def sumo_centerlines(net: SumoNet) -> list[Centerline]:
    """One centerline per chain of connected lane segments of one road lane id.

    Sorted by lane id; the name lists the SUMO lanes joined, ``in_2+:B_1_2+weave_3``.
    """
    ids = net.lane_ids
    same = {
        lane: [s for s in net.successors.get(lane, ()) if ids.get(s) == ids[lane]] for lane in ids
    }
    has_pred = {s for succ in same.values() for s in succ}
    # Chains start where no lane of the same id leads in; what remains (a ring, a branch)
    # starts at its first lane in sorted order.
    order = sorted(ids, key=lambda k: (k in has_pred, net.lanes[k].internal, k))
    seen: set[str] = set()
    chains: list[list[str]] = []
    for start in order:
        if start in seen:
            continue
        chain = [start]
        seen.add(start)
        while nxt := [s for s in same[chain[-1]] if s not in seen]:
            chain.append(nxt[0])
            seen.add(nxt[0])
        chains.append(chain)
    lines = [_join(net, chain) for chain in chains]
    return sorted(
        (c for c in lines if c is not None), key=lambda c: (c.lane_id, c.points[0].tolist())
    )


def _join(net: SumoNet, chain: Iterable[str]) -> Centerline | None:
    """The chain's shapes end to end, repeated joint points dropped; None if degenerate."""
    chain = list(chain)
    points = np.concatenate([net.lanes[k].shape for k in chain])
    keep = np.ones(len(points), dtype=bool)
    keep[1:] = np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-6
    points = points[keep]
    if len(points) < 2:
        return None
    return Centerline.from_points("+".join(chain), points, lane_id=net.lane_ids[chain[0]])


def sumo_routes(net: SumoNet, *, max_routes: int = 4096) -> list[tuple[str, ...]]:
    """Every route through the network (``lanes.routes.simple_routes``: entry lane to exit
    lane along ``successors``, internal lanes included, a ring gone round at most once),
    depth-first from the entries in sorted lane id, successors in their order in the file;
    ``ValueError`` past ``max_routes``. The lanelet2 maps' routes have the same definition."""
    return simple_routes(
        sorted(net.lanes),
        net.successors,
        max_routes=max_routes,
        too_many=f"{net.path}: more than {max_routes} routes through the network; raise max_routes",
    )


def sumo_route_centerlines(net: SumoNet, *, max_routes: int = 4096) -> list[Centerline]:
    """The joined centerline of each of ``sumo_routes`` (named by its lanes, ``a_0+:j_0_0+b_0``,
    ``lane_id`` that of its first lane), in the same order; degenerate ones left out."""
    lines = [_join(net, route) for route in sumo_routes(net, max_routes=max_routes)]
    return [c for c in lines if c is not None]


def sumo_drivable_area(net: SumoNet) -> shapely.Geometry:
    """The union of every lane (internal lanes included) as its shape widened to the lane's
    width, flat ends: the network's drivable area (a shapely (Multi)Polygon)."""
    strips = [
        shapely.buffer(shapely.LineString(lane.shape), lane.width / 2, cap_style="flat")
        for lane in net.lanes.values()
        if len(lane.shape) >= 2
    ]
    return shapely.union_all(strips)


def read_sumo_lanes(net_file: str | Path) -> list[Centerline]:
    """The road lane centerlines (metres) of a SUMO network, lane ids as ``read_sumo_net``."""
    return sumo_centerlines(read_sumo_net(net_file))
