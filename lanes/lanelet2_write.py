"""A SUMO network as a lanelet2 map (OSM XML): one lanelet per lane, joined at shared nodes.

Why: the generated roads (roundabouts, intersections) are SUMO networks, the recorded ones
(INTERACTION) lanelet2 maps. Writing a network as a lanelet2 map lets the same lanelet2 code
path (``lanes.lanelet2.read_lanelet2``, ``route_centerlines``) run on both, and lets a test
check that the two readers give the same lane tokens (``lanes.sumo_net.sumo_routes`` and
``lanes.lanelet2.lanelet_routes`` have the same definition).

What is written:

- every lane, normal and internal (junction) lane alike, is one lanelet: a ``<relation>``
  tagged ``type=lanelet``, ``subtype=road``, ``one_way=yes``, ``sumo_lane=<lane id>``, with a
  ``role="left"`` and a ``role="right"`` way member. Lanelet ids 1, 2, ... follow the SUMO
  lane ids in sorted order (the order in which ``sumo_routes`` visits its entries);
- its boundaries are the lane's shape (metres) offset by +-width/2, ``left`` on the left of
  the direction of travel, both running in the direction of travel (lanelet2's convention).
  The offset is the vertex-normal (mitre) offset: vertex i moves along the bisector of the
  normals of the segments either side of it, by (width/2) / cos(half the turn angle) (at
  most ``_MITRE_LIMIT`` times width/2), so every boundary segment lies width/2 from its
  lane segment and the boundary has as many points as the shape (repeated points dropped);
  left and right are symmetric about the shape, point by point. Boundary ways are tagged
  ``line_thin`` / ``dashed``, ``virtual`` for internal lanes;
- topology by shared nodes: at every successor link a -> b of the network, a's boundary end
  nodes and b's boundary start nodes are the same two OSM nodes, so that the reader links
  them by node ids (not by its 5 cm coordinate fallback). The lane ends that links join
  form groups (an incoming lane's end with the starts of all its internal lanes, the ends
  of all the internal lanes into a lane with that lane's start); each group is one left and
  one right node, p +- v: p the mean of the lanes' joint points (they coincide in SUMO's
  networks), v the offset width/2 from every member's end segment line in least squares
  (for two lanes meeting at a kink, the mitre point of the joined polyline).

Read back, a lanelet's centerline is the reader's midline of its boundaries (averaged at
equal fractions of their lengths): the lane's shape where its curvature is even (straights,
ring arcs), a few centimetres off it on a coarse curved polyline, where the outer boundary
is the longer one, so the two points averaged are not opposite (SUMO's 5-point internal
lanes: up to 8 cm on a two-lane roundabout, 1 to 4 cm with
``--junctions.internal-link-detail 20``).

A lanelet2 reader links every lanelet ending at a node pair to every lanelet starting at it,
and links ends to starts within 5 cm by coordinates; a network whose links do not have that
form (a group where some end does not lead to some start, e.g. a network compiled with
``--no-internal-links``), or with an end and a start of different groups within 5 cm, would
read back with other routes: ``write_lanelet2`` refuses it (``ValueError``).

Neighbour lanes get their own boundary ways (not shared), so the map has successors but no
left/right neighbours. Coordinates: the network frame (metres) is mapped to (lat, lon) with
``lanes.lanelet2.unproject_xy`` about ``origin`` (UTM, the origin's zone), so that
``read_lanelet2(path, origin)`` gives the network frame back (to well under a millimetre:
12 decimals of a degree are 0.1 um).
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
from scipy.spatial import cKDTree

from lanes.lanelet2 import LINK_TOLERANCE_M, unproject_xy
from lanes.sumo_net import SumoNet

_SAME_POINT_M = 1e-6  # repeated shape points dropped before offsetting
_MITRE_LIMIT = 4.0  # largest offset of a vertex, in half widths (sharp turns)


@dataclass(frozen=True)
class LaneBoundaries:
    """The boundaries of one lane's lanelet, as written (network frame, metres).

    ``left`` (P, 2) and ``right`` (P, 2) run in the direction of travel, ``left`` on the
    left; their first and last points are the joint points shared with the lanes before and
    after (``start_group`` / ``end_group`` index the groups of lane ends of
    ``lanelet2_boundaries``; lanes with the same group share those two nodes).
    """

    lane: str
    left: np.ndarray
    right: np.ndarray
    start_group: int
    end_group: int


def offset_polyline(points: np.ndarray, distance: float) -> np.ndarray:
    """The vertex-normal (mitre) offset of a polyline ``points`` (P, 2) [m] by ``distance``
    [m], > 0 to the left of its direction: (P', 2), P' = P less repeated points.

    The end points move along their segment's normal; an inner vertex along the bisector of
    the two normals, by ``distance / cos(turn / 2)`` capped at ``_MITRE_LIMIT * distance``,
    so that each offset segment is parallel to its segment at ``distance``: exact but for
    turns sharper than about 150 degrees (the cap), and on the inside of a turn next to a
    segment shorter than ``distance * tan(turn / 2)``, where the offset folds back a little
    (no loops are removed). ``ValueError`` for fewer than 2 distinct points.
    """
    pts = _distinct(points)
    if len(pts) < 2:
        raise ValueError("offset_polyline: fewer than 2 distinct points")
    seg = np.diff(pts, axis=0)
    unit = seg / np.hypot(seg[:, 0], seg[:, 1])[:, None]
    normal = np.stack([-unit[:, 1], unit[:, 0]], axis=1)  # (P-1, 2), left of each segment
    before = normal[np.r_[0, 0 : len(seg)]]  # (P, 2): the normal of the segment into vertex i
    after = normal[np.r_[0 : len(seg), len(seg) - 1]]  # ... and out of it (ends: their own)
    bisector = before + after
    norm = np.hypot(bisector[:, 0], bisector[:, 1])  # 2 cos(turn / 2)
    # a full reversal (norm 0) has no bisector: the incoming normal, capped length
    direction = np.where(
        (norm > 1e-9)[:, None], bisector / np.maximum(norm, 1e-12)[:, None], before
    )
    scale = np.minimum(2.0 / np.maximum(norm, 1e-12), _MITRE_LIMIT)  # 1 / cos(turn / 2)
    return pts + distance * scale[:, None] * direction


class _Groups:
    """Union-find over lane ends: ``2 * k`` is lane k's start, ``2 * k + 1`` its end."""

    def __init__(self, n: int) -> None:
        self.parent = list(range(n))

    def find(self, i: int) -> int:
        while self.parent[i] != i:
            self.parent[i] = self.parent[self.parent[i]]
            i = self.parent[i]
        return i

    def union(self, i: int, j: int) -> None:
        self.parent[self.find(i)] = self.find(j)


def lanelet2_boundaries(net: SumoNet) -> list[LaneBoundaries]:
    """The boundaries ``write_lanelet2`` writes, one per lane in sorted lane id order.

    ``ValueError`` when the network's links cannot be written as shared nodes (see the
    module docstring) or a lane has fewer than 2 distinct shape points; the message names
    the lanes.
    """
    lanes = sorted(net.lanes)
    if not lanes:
        raise ValueError(f"{net.path}: the network has no lanes")
    index = {lane: k for k, lane in enumerate(lanes)}
    shapes = [_distinct(net.lanes[lane].shape) for lane in lanes]
    for lane, shape in zip(lanes, shapes, strict=True):
        if len(shape) < 2:
            raise ValueError(
                f"{net.path}: lane {lane!r} has fewer than 2 distinct shape points; "
                "it cannot be a lanelet"
            )
    links = [
        (index[a], index[b])
        for a, succ in net.successors.items()
        for b in succ
        if a in index and b in index
    ]
    groups = _Groups(2 * len(lanes))
    for a, b in links:
        groups.union(2 * a + 1, 2 * b)
    root = [groups.find(i) for i in range(2 * len(lanes))]
    number = {r: g for g, r in enumerate(dict.fromkeys(root))}
    group = [number[r] for r in root]
    _check_complete(net, lanes, group, links)
    # the members of each group: (end point, normal of the end segment, half width)
    members: list[list[tuple[np.ndarray, np.ndarray, float]]] = [[] for _ in number]
    for k, shape in enumerate(shapes):
        half = net.lanes[lanes[k]].width / 2.0
        members[group[2 * k]].append((shape[0], _normal(shape[1] - shape[0]), half))
        members[group[2 * k + 1]].append((shape[-1], _normal(shape[-1] - shape[-2]), half))
    joint = np.array([_joint(m) for m in members])  # (G, 4): left x, y, right x, y
    _check_apart(net, lanes, group, joint)
    out = []
    for k, shape in enumerate(shapes):
        half = net.lanes[lanes[k]].width / 2.0
        left, right = offset_polyline(shape, half), offset_polyline(shape, -half)
        gs, ge = group[2 * k], group[2 * k + 1]
        left[0], right[0] = joint[gs, :2], joint[gs, 2:]
        left[-1], right[-1] = joint[ge, :2], joint[ge, 2:]
        out.append(LaneBoundaries(lanes[k], left, right, gs, ge))
    return out


def _distinct(points: np.ndarray) -> np.ndarray:
    """``points`` (P, 2) without points repeating the one before (within 1 um)."""
    pts = np.asarray(points, dtype=np.float64)
    keep = np.ones(len(pts), dtype=bool)
    keep[1:] = np.hypot(*np.diff(pts, axis=0).T) > _SAME_POINT_M
    return pts[keep]


def _normal(direction: np.ndarray) -> np.ndarray:
    """The unit normal (2,) left of ``direction`` (2,)."""
    return np.array([-direction[1], direction[0]]) / float(np.hypot(direction[0], direction[1]))


def _joint(members: list[tuple[np.ndarray, np.ndarray, float]]) -> np.ndarray:
    """A group's left and right joint points (4,): the mean p of its members' end points,
    plus and minus the offset v at distance h_i from each member's end segment line
    (n_i . v = h_i in least squares): for two lanes meeting at a kink, the mitre point of
    the joined polyline; for parallel ends (singular values below 5 % of the largest are
    dropped), the normal times the mean half width. |v| is capped at ``_MITRE_LIMIT`` half
    widths. Left and right are symmetric about p, so the midline passes through p."""
    p = np.mean([m[0] for m in members], axis=0)
    normals = np.array([m[1] for m in members])
    halves = np.array([m[2] for m in members])
    v = np.linalg.lstsq(normals, halves, rcond=0.05)[0]
    cap = _MITRE_LIMIT * float(halves.max())
    length = float(np.hypot(v[0], v[1]))
    if length > cap:
        v = v * (cap / length)
    return np.concatenate([p + v, p - v])


def _check_complete(
    net: SumoNet, lanes: list[str], group: list[int], links: list[tuple[int, int]]
) -> None:
    """Every end of a group must lead to every start of it (the reader links them all)."""
    ends: dict[int, set[int]] = {}
    starts: dict[int, set[int]] = {}
    for k in range(len(lanes)):
        ends.setdefault(group[2 * k + 1], set()).add(k)
        starts.setdefault(group[2 * k], set()).add(k)
    linked = set(links)
    for g, members in ends.items():
        for a in sorted(members):
            for b in sorted(starts.get(g, ())):
                if a != b and (a, b) not in linked:
                    raise ValueError(
                        f"{net.path}: lane {lanes[a]!r} ends where lane {lanes[b]!r} starts "
                        f"(links join them at one point) but does not lead to it: a lanelet2 "
                        "map, linked by shared nodes, cannot hold these links; compile the "
                        "network with internal lanes (without --no-internal-links)"
                    )


def _check_apart(net: SumoNet, lanes: list[str], group: list[int], joint: np.ndarray) -> None:
    """No end of one group within the reader's link tolerance of a start of another."""
    end_groups = sorted({group[2 * k + 1] for k in range(len(lanes))})
    start_groups = sorted({group[2 * k] for k in range(len(lanes))})
    tree = cKDTree(joint[start_groups])
    tolerance = LINK_TOLERANCE_M + 1e-3  # a margin for the lat/lon round trip
    near = tree.query_ball_point(joint[end_groups], r=tolerance, p=np.inf)
    for i, found in enumerate(near):
        for j in found:
            ge, gs = end_groups[i], start_groups[j]
            d = joint[ge] - joint[gs]
            if ge != gs and max(np.hypot(d[0], d[1]), np.hypot(d[2], d[3])) <= tolerance:
                a = next(lanes[k] for k in range(len(lanes)) if group[2 * k + 1] == ge)
                b = next(lanes[k] for k in range(len(lanes)) if group[2 * k] == gs)
                raise ValueError(
                    f"{net.path}: lane {a!r} ends within {LINK_TOLERANCE_M} m of where lane "
                    f"{b!r} starts without a link between them: a lanelet2 reader would "
                    "link them by coordinates"
                )


def write_lanelet2(
    net: SumoNet, path: str | Path, *, origin: tuple[float, float] = (0.0, 0.0)
) -> Path:
    """Write ``net`` as a lanelet2 ``.osm`` map at ``path`` (see the module docstring);
    returns the path.

    ``origin`` (lat, lon) [deg] is where the network's (0, 0) lies: read the map back with
    ``read_lanelet2(path, origin)`` to get the network frame (metres). The file is written
    to a temporary file beside ``path`` and renamed, so no half-written map is ever at
    ``path``. ``FileNotFoundError`` naming the path when its folder does not exist,
    ``NotADirectoryError`` when the folder is a file, ``ValueError`` as
    ``lanelet2_boundaries``.
    """
    path = Path(path)
    folder = path.parent
    if not folder.exists():
        raise FileNotFoundError(
            f"{path}: cannot write the lanelet2 map: its folder {folder} does not exist"
        )
    if not folder.is_dir():
        raise NotADirectoryError(f"{path}: cannot write the lanelet2 map: {folder} is not a folder")
    text = _osm_text(net, lanelet2_boundaries(net), origin)
    _atomic_write(path, text)
    return path


def _osm_text(net: SumoNet, bounds: list[LaneBoundaries], origin: tuple[float, float]) -> str:
    """The OSM document: lanelets 1..L, then ways, then nodes (one id space)."""
    n_lanes = len(bounds)
    next_id = 3 * n_lanes + 1  # lanelets 1..L, ways L+1..3L, nodes after
    joint_nodes: dict[tuple[int, str], int] = {}  # (group, side) -> node id
    node_xy: list[np.ndarray] = []
    node_ids: list[int] = []

    def new_node(xy: np.ndarray) -> int:
        nonlocal next_id
        node_ids.append(next_id)
        node_xy.append(xy)
        next_id += 1
        return next_id - 1

    def joint_node(g: int, side: str, xy: np.ndarray) -> int:
        if (g, side) not in joint_nodes:
            joint_nodes[(g, side)] = new_node(xy)
        return joint_nodes[(g, side)]

    way_refs: list[tuple[list[int], bool]] = []  # per lane: left, right
    for b in bounds:
        internal = net.lanes[b.lane].internal
        for side, line in (("left", b.left), ("right", b.right)):
            first = joint_node(b.start_group, side, line[0])
            inner = [new_node(p) for p in line[1:-1]]
            last = joint_node(b.end_group, side, line[-1])
            way_refs.append(([first, *inner, last], internal))
    xy = np.array(node_xy)
    latlon = unproject_xy(xy[:, 0], xy[:, 1], origin)
    if not np.isfinite(latlon).all():
        raise ValueError(f"{net.path}: the network does not map to lat/lon about {origin}")
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', '<osm version="0.6" generator="sammp-ext">']
    for nid, (lat, lon) in zip(node_ids, latlon.tolist(), strict=True):
        lines.append(
            f'  <node id="{nid}" version="1" visible="true" lat="{lat:.12f}" lon="{lon:.12f}"/>'
        )
    for w, (refs, internal) in enumerate(way_refs):
        lines.append(f'  <way id="{n_lanes + 1 + w}" version="1" visible="true">')
        lines += [f'    <nd ref="{r}"/>' for r in refs]
        if internal:
            lines.append('    <tag k="type" v="virtual"/>')
        else:
            lines.append('    <tag k="type" v="line_thin"/>')
            lines.append('    <tag k="subtype" v="dashed"/>')
        lines.append("  </way>")
    for k, b in enumerate(bounds):
        lines.append(f'  <relation id="{k + 1}" version="1" visible="true">')
        lines.append(f'    <member type="way" ref="{n_lanes + 1 + 2 * k}" role="left"/>')
        lines.append(f'    <member type="way" ref="{n_lanes + 2 + 2 * k}" role="right"/>')
        lines.append('    <tag k="location" v="urban"/>')
        lines.append('    <tag k="one_way" v="yes"/>')
        lines.append('    <tag k="subtype" v="road"/>')
        lines.append(f'    <tag k="sumo_lane" v={quoteattr(b.lane)}/>')
        lines.append('    <tag k="type" v="lanelet"/>')
        lines.append("  </relation>")
    lines.append("</osm>")
    return "\n".join(lines) + "\n"


def _atomic_write(path: Path, text: str) -> None:
    """``text`` to ``path`` through a temporary file in its folder and ``os.replace``."""
    try:
        fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise OSError(f"{path}: cannot write the lanelet2 map: {exc}") from exc
    tmp = Path(name)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.chmod(tmp, 0o644)  # mkstemp makes 0600 files
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
