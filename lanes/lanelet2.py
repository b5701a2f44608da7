"""Lanelet2 maps (OSM XML, as the INTERACTION dataset ships them): lanelets, topology, lane paths.

A lanelet2 ``.osm`` file holds ``<node id lat lon>`` points, ``<way>`` polylines of node refs
and ``<relation>`` elements; a relation tagged ``type=lanelet`` is one lanelet, bounded by
the ways of its ``role="left"`` and ``role="right"`` members. Other relations (regulatory
elements, multipolygons) and other members are skipped.

Coordinates: nodes are projected with UTM (WGS84, the zone of the origin's longitude) and
the projection of ``origin`` is subtracted, as the INTERACTION devkit does; with the default
origin (0, 0) the result is the frame of the dataset's track files, in metres.

Orientation: in lanelet2 both boundaries run in the lanelet's direction of travel, with the
left one on its left. Real files store many boundary ways the other way round (a way shared
by two lanelets has one node order). Each lanelet's boundaries are reconciled on reading:
when their endpoints show opposite directions one is flipped, and when the left boundary
then lies right of the direction of travel both are flipped; the sign of the polygon's area
decides which (see ``_reconcile``). This is lanelet2's own rule (``geometry::align``: the
``left`` member is left of the lanelet) made robust on curved lanelets.

Topology (``LaneletMap``): lanelet B follows A when A's left and right boundaries end where
B's start (node ids, or coordinates within ``link_tolerance_m`` for maps whose lanelets do
not share nodes); B is A's left neighbour when B's right boundary is A's left boundary way,
in the same direction.

Lane paths (``lanelet_paths``): chains of lanelets along successors around a point, one per
branch, so that a road through a junction or a roundabout is one polyline rather than a row
of short stubs; ``single_lanelet_paths`` gives one lanelet per path, the other design.
"""

from __future__ import annotations

import itertools
import math
import xml.parsers.expat
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import cast

import numpy as np
import pyproj
import shapely
from scipy.spatial import cKDTree
from shapely.geometry import Polygon

from lanes.centerline import Centerline
from lanes.errors import LaneFileError
from lanes.routes import simple_routes
from lanes.segments import SegmentSet

LINK_TOLERANCE_M = 0.05  # boundary ends this close are one point when ids differ
_SAME_POINT_M = 1e-6  # repeated points dropped from polylines


def _utm(origin: tuple[float, float]) -> tuple[pyproj.Proj, float, float]:
    """The devkit's projection for ``origin`` (lat, lon) [deg] and the origin's (x, y)."""
    lat0, lon0 = origin
    if not (math.isfinite(lat0) and math.isfinite(lon0) and abs(lat0) <= 90 and abs(lon0) <= 180):
        raise ValueError(f"origin must be (lat, lon) in degrees, got {origin}")
    zone = math.floor((lon0 + 180.0) / 6.0) + 1
    proj = pyproj.Proj(proj="utm", ellps="WGS84", zone=zone, datum="WGS84")
    x0, y0 = proj(lon0, lat0)
    return proj, float(x0), float(y0)


def project_latlon(
    lat: np.ndarray, lon: np.ndarray, origin: tuple[float, float] = (0.0, 0.0)
) -> np.ndarray:
    """Degrees (N,), (N,) -> metres (N, 2): UTM about ``origin`` (lat, lon), origin at (0, 0).

    The zone is the origin's, ``floor((lon0 + 180) / 6) + 1`` (as the INTERACTION devkit).
    """
    proj, x0, y0 = _utm(origin)
    x, y = proj(np.asarray(lon, dtype=np.float64), np.asarray(lat, dtype=np.float64))
    return np.stack([np.asarray(x) - x0, np.asarray(y) - y0], axis=-1)


def unproject_xy(
    x: np.ndarray, y: np.ndarray, origin: tuple[float, float] = (0.0, 0.0)
) -> np.ndarray:
    """Metres (N,), (N,) about ``origin`` -> degrees (N, 2) as (lat, lon); inverse of
    ``project_latlon``."""
    proj, x0, y0 = _utm(origin)
    lon, lat = proj(
        np.asarray(x, dtype=np.float64) + x0, np.asarray(y, dtype=np.float64) + y0, inverse=True
    )
    return np.stack([np.asarray(lat), np.asarray(lon)], axis=-1)


@dataclass(frozen=True, eq=False)
class Lanelet:
    """One lanelet, boundaries oriented in its direction of travel (metres).

    ``left`` (P_l, 2) and ``right`` (P_r, 2) are the boundary polylines, ``left_nodes`` and
    ``right_nodes`` their node ids in that order, ``left_way`` / ``right_way`` the way ids;
    ``left_flipped`` / ``right_flipped`` say whether the file stored that way reversed.
    ``centerline`` (named ``lanelet<id>``) is the midline of the two boundaries.
    ``subtype`` is the ``subtype`` tag (``road``, ``highway`` ...; "" without one),
    ``one_way`` False only for ``one_way=no``; ``tags`` holds all of the relation's tags.
    """

    id: int
    left: np.ndarray
    right: np.ndarray
    left_nodes: tuple[int, ...]
    right_nodes: tuple[int, ...]
    left_way: int
    right_way: int
    left_flipped: bool
    right_flipped: bool
    centerline: Centerline
    subtype: str
    one_way: bool
    tags: Mapping[str, str] = field(repr=False)

    @property
    def length(self) -> float:
        """Length of the centerline [m]."""
        return self.centerline.length

    @cached_property
    def polygon(self) -> Polygon:
        """The lanelet's area: left boundary, then the right one reversed (clockwise)."""
        return Polygon(np.concatenate([self.left, self.right[::-1]]))


def midline(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """The midline of two polylines in the same direction: (P_l, 2), (P_r, 2) -> (P, 2).

    Both are parametrised by normalised arc length t in [0, 1] and averaged at the union of
    their vertices' t, so the result is exact (the average of two piecewise-linear curves is
    linear between those t): no resampling error.
    """
    curves = [_drop_repeats(left), _drop_repeats(right)]
    ts = []
    for p in curves:
        cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p, axis=0).T))])
        ts.append(cum / cum[-1])
    t = np.unique(np.concatenate(ts))
    t = t[np.concatenate([np.diff(t) > 1e-9, [True]])]
    t[-1] = 1.0
    mid = np.zeros((len(t), 2))
    for p, tp in zip(curves, ts, strict=True):
        mid[:, 0] += 0.5 * np.interp(t, tp, p[:, 0])
        mid[:, 1] += 0.5 * np.interp(t, tp, p[:, 1])
    return mid


def _drop_repeats(points: np.ndarray) -> np.ndarray:
    keep = np.ones(len(points), dtype=bool)
    keep[1:] = np.hypot(*np.diff(points, axis=0).T) > _SAME_POINT_M
    return points[keep]


def _signed_area(ring: np.ndarray) -> float:
    """Shoelace area of a closed ring (R, 2): > 0 counter-clockwise."""
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _reconcile(left: np.ndarray, right: np.ndarray) -> tuple[bool, bool]:
    """Whether to flip (left, right) so that both run in the direction of travel with the
    left boundary on the left: the ring left + reversed right is then clockwise.

    Opposite directions are detected by the endpoints (start to start and end to end farther
    apart than start to end and end to start); of the two ways to align them, the one with
    the left boundary on the left is kept (the two candidate rings have opposite areas).
    Aligned boundaries with the left one on the right are both flipped.
    """
    same = np.hypot(*(left[0] - right[0])) + np.hypot(*(left[-1] - right[-1]))
    opposite = np.hypot(*(left[0] - right[-1])) + np.hypot(*(left[-1] - right[0]))
    if opposite < same:
        # flipping the right one gives the ring left + right; flipping the left one its reverse
        return (False, True) if _signed_area(np.concatenate([left, right])) < 0 else (True, False)
    if _signed_area(np.concatenate([left, right[::-1]])) > 0:
        return True, True
    return False, False


@dataclass
class _Element:
    kind: str
    id: int
    line: int
    tags: dict[str, str] = field(default_factory=dict)
    refs: list[int] = field(default_factory=list)  # way: node refs
    members: list[tuple[str, int, str]] = field(default_factory=list)  # relation: type, ref, role


class _OsmParser:
    """Streams the file with expat, so that every error names its line."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.parser = xml.parsers.expat.ParserCreate()
        self.parser.StartElementHandler = self._start
        self.parser.EndElementHandler = self._end
        self.node_ids: list[int] = []
        self.node_lines: list[int] = []
        self.lat: list[float] = []
        self.lon: list[float] = []
        self.ways: dict[int, _Element] = {}
        self.relations: dict[int, _Element] = {}
        self._root: str | None = None
        self._current: _Element | None = None
        self._seen_nodes: set[int] = set()

    def error(self, message: str) -> LaneFileError:
        return LaneFileError(self.path, self.parser.CurrentLineNumber, message)

    def _attr(self, attrs: dict[str, str], tag: str, key: str, what: str) -> str:
        if key not in attrs:
            raise self.error(f"{what}: <{tag}> has no attribute {key!r}")
        return attrs[key]

    def _int(self, attrs: dict[str, str], tag: str, key: str, what: str) -> int:
        text = self._attr(attrs, tag, key, what)
        try:
            return int(text)
        except ValueError:
            raise self.error(f"{what}: <{tag}> attribute {key}={text!r}: expected int") from None

    def _degrees(self, attrs: dict[str, str], node: int, key: str, limit: float) -> float:
        text = self._attr(attrs, "node", key, f"node {node}")
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and abs(value) <= limit):
            raise self.error(
                f"node {node}: {key}={text!r}: expected a number of degrees in [-{limit}, {limit}]"
            )
        return value

    def _start(self, tag: str, attrs: dict[str, str]) -> None:
        if self._root is None:
            self._root = tag
            if tag != "osm":
                raise self.error(f"root element <{tag}>: expected an OSM file (<osm>)")
            return
        if attrs.get("action") == "delete":  # JOSM: deleted, kept in the file until upload
            tag = f"deleted-{tag}"
        if tag == "node":
            node = self._int(attrs, tag, "id", "a node")
            if node in self._seen_nodes:
                raise self.error(f"node {node} appears twice")
            self._seen_nodes.add(node)
            self.lat.append(self._degrees(attrs, node, "lat", 90.0))
            self.lon.append(self._degrees(attrs, node, "lon", 180.0))
            self.node_ids.append(node)
            self.node_lines.append(self.parser.CurrentLineNumber)
            self._current = _Element("node", node, self.parser.CurrentLineNumber)
        elif tag in ("way", "relation"):
            ident = self._int(attrs, tag, "id", f"a {tag}")
            table = self.ways if tag == "way" else self.relations
            if ident in table:
                raise self.error(f"{tag} {ident} appears twice")
            self._current = table[ident] = _Element(tag, ident, self.parser.CurrentLineNumber)
        elif self._current is not None:
            what = f"{self._current.kind} {self._current.id}"
            if tag == "tag":
                self._current.tags[self._attr(attrs, tag, "k", what)] = attrs.get("v", "")
            elif tag == "nd" and self._current.kind == "way":
                self._current.refs.append(self._int(attrs, tag, "ref", what))
            elif tag == "member" and self._current.kind == "relation":
                self._current.members.append(
                    (
                        attrs.get("type", ""),
                        self._int(attrs, tag, "ref", what),
                        attrs.get("role", ""),
                    )
                )

    def _end(self, tag: str) -> None:
        if tag in ("node", "way", "relation"):
            self._current = None

    def parse(self) -> None:
        try:
            with self.path.open("rb") as fh:
                self.parser.ParseFile(fh)
        except OSError as exc:
            raise LaneFileError(self.path, 0, f"cannot read lanelet2 map: {exc}") from exc
        except xml.parsers.expat.ExpatError as exc:
            raise LaneFileError(self.path, exc.lineno, f"not valid XML: {exc}") from exc
        if self._root is None:
            raise LaneFileError(self.path, 1, "empty file: expected an OSM file (<osm>)")


@dataclass(frozen=True, eq=False)
class LaneletPath:
    """A chain of lanelets along successors: ``ids`` in the direction of travel.

    ``centerline`` is their centerlines joined (named ``lanelet<id>+<id>...``), ``start``
    the lanelet near the query point that the path was grown from, ``s`` [m] the arc length
    on ``centerline`` of the point's projection on that lanelet.
    """

    ids: tuple[int, ...]
    centerline: Centerline
    start: int
    s: float


class LaneletMap:
    """The lanelets of one lanelet2 file and their topology (see the module docstring).

    ``lanelets`` maps id -> ``Lanelet`` in increasing id; ``quirks`` counts what was
    repaired on reading: ``left_flipped`` / ``right_flipped`` (boundary ways stored against
    the direction of travel, both counted for a lanelet with both flipped), ``both_flipped``,
    ``coordinate_links`` (successor links found by coordinates only, no shared node ids).
    """

    def __init__(
        self,
        path: Path,
        origin: tuple[float, float],
        lanelets: Sequence[Lanelet],
        link_tolerance_m: float = LINK_TOLERANCE_M,
    ) -> None:
        self.path = path
        self.origin = origin
        self.lanelets: dict[int, Lanelet] = {ll.id: ll for ll in sorted(lanelets, key=_id)}
        self.ids = np.array(list(self.lanelets), dtype=np.int64)
        self.quirks: dict[str, int] = {
            "left_flipped": sum(ll.left_flipped for ll in lanelets),
            "right_flipped": sum(ll.right_flipped for ll in lanelets),
            "both_flipped": sum(ll.left_flipped and ll.right_flipped for ll in lanelets),
        }
        self._lengths = {ll.id: ll.length for ll in lanelets}
        self._length_array = np.array([ll.length for ll in self.lanelets.values()])
        # unit headings of each centerline's first and last segment, for merges behind
        self._head_in = {ll.id: _heading(ll.centerline.points[:2]) for ll in lanelets}
        self._head_out = {ll.id: _heading(ll.centerline.points[-2:]) for ll in lanelets}
        self._successors, self._predecessors = self._links(link_tolerance_m)
        self._left, self._right = self._neighbours()
        self._paths: dict[tuple[int, ...], tuple[Centerline, np.ndarray]] = {}

    def _links(
        self, tolerance: float
    ) -> tuple[dict[int, tuple[int, ...]], dict[int, tuple[int, ...]]]:
        """Successors by shared end nodes, and by end coordinates within ``tolerance``.

        Coordinates: a k-d tree of the starts (left x, y, right x, y) queried with the ends
        in the max norm, then each pair checked in the Euclidean norm per point: O(n log n).
        """
        lls = list(self.lanelets.values())
        by_start: dict[tuple[int, int], list[int]] = {}
        for ll in lls:
            by_start.setdefault((ll.left_nodes[0], ll.right_nodes[0]), []).append(ll.id)
        pairs = {
            (a.id, b)
            for a in lls
            for b in by_start.get((a.left_nodes[-1], a.right_nodes[-1]), [])
            if b != a.id
        }
        starts = np.array([np.concatenate([ll.left[0], ll.right[0]]) for ll in lls])
        ends = np.array([np.concatenate([ll.left[-1], ll.right[-1]]) for ll in lls])
        by_coords: set[tuple[int, int]] = set()
        for i, near in enumerate(cKDTree(starts).query_ball_point(ends, r=tolerance, p=np.inf)):
            for j in cast(list[int], near):
                d = ends[i] - starts[j]
                if i != j and max(np.hypot(d[0], d[1]), np.hypot(d[2], d[3])) <= tolerance:
                    by_coords.add((lls[i].id, lls[j].id))
        self.quirks["coordinate_links"] = len(by_coords - pairs)
        succ: dict[int, list[int]] = {ll.id: [] for ll in lls}
        pred: dict[int, list[int]] = {ll.id: [] for ll in lls}
        for a, b in sorted(pairs | by_coords):
            succ[a].append(b)
            pred[b].append(a)
        return {k: tuple(v) for k, v in succ.items()}, {k: tuple(v) for k, v in pred.items()}

    def _neighbours(self) -> tuple[dict[int, tuple[int, ...]], dict[int, tuple[int, ...]]]:
        """Left neighbour: its right boundary is our left one (same way, same direction)."""
        by_right: dict[tuple[int, tuple[int, ...]], list[int]] = {}
        by_left: dict[tuple[int, tuple[int, ...]], list[int]] = {}
        for ll in self.lanelets.values():
            by_right.setdefault((ll.right_way, ll.right_nodes), []).append(ll.id)
            by_left.setdefault((ll.left_way, ll.left_nodes), []).append(ll.id)
        left = {
            k: tuple(i for i in by_right.get((ll.left_way, ll.left_nodes), []) if i != k)
            for k, ll in self.lanelets.items()
        }
        right = {
            k: tuple(i for i in by_left.get((ll.right_way, ll.right_nodes), []) if i != k)
            for k, ll in self.lanelets.items()
        }
        return left, right

    def _get(self, lanelet_id: int) -> int:
        if lanelet_id not in self.lanelets:
            raise KeyError(f"{self.path}: no lanelet {lanelet_id}")
        return lanelet_id

    def successors(self, lanelet_id: int) -> tuple[int, ...]:
        """Lanelets that follow ``lanelet_id`` (in increasing id)."""
        return self._successors[self._get(lanelet_id)]

    def predecessors(self, lanelet_id: int) -> tuple[int, ...]:
        """Lanelets that ``lanelet_id`` follows (in increasing id)."""
        return self._predecessors[self._get(lanelet_id)]

    def left(self, lanelet_id: int) -> tuple[int, ...]:
        """Lanelets left of ``lanelet_id`` in the same direction (usually 0 or 1)."""
        return self._left[self._get(lanelet_id)]

    def right(self, lanelet_id: int) -> tuple[int, ...]:
        """Lanelets right of ``lanelet_id`` in the same direction (usually 0 or 1)."""
        return self._right[self._get(lanelet_id)]

    @property
    def link_count(self) -> int:
        """Number of (lanelet, successor) links."""
        return sum(len(v) for v in self._successors.values())

    def centerlines(self) -> list[Centerline]:
        """Every lanelet's centerline, in increasing lanelet id (e.g. for ``LaneWindows``)."""
        return [ll.centerline for ll in self.lanelets.values()]

    @cached_property
    def segments(self) -> SegmentSet:
        """The centerlines' segments (owner i = the i-th lanelet in increasing id)."""
        return SegmentSet([ll.centerline.points for ll in self.lanelets.values()])

    @cached_property
    def _drivable(self) -> shapely.Geometry:
        polygons = shapely.make_valid([ll.polygon for ll in self.lanelets.values()])
        return shapely.union_all(polygons)

    def drivable_area(self) -> shapely.Geometry:
        """Union of the lanelet polygons (a shapely (Multi)Polygon, invalid rings repaired
        with ``make_valid``); computed once."""
        return self._drivable

    def path_centerline(self, ids: Sequence[int]) -> tuple[Centerline, np.ndarray]:
        """The centerlines of ``ids`` joined (repeated joint points dropped), and the arc
        length (len(ids),) at which each lanelet starts on it. Cached per sequence."""
        key = tuple(ids)
        if key not in self._paths:
            pieces = [self.lanelets[self._get(i)].centerline.points for i in key]
            points = np.concatenate(pieces)
            first = np.cumsum([0] + [len(p) for p in pieces[:-1]])
            cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(points, axis=0).T))])
            keep = np.ones(len(points), dtype=bool)
            keep[1:] = np.diff(cum) > _SAME_POINT_M
            name = "+".join(f"lanelet{i}" for i in key)
            self._paths[key] = (Centerline.from_points(name, points[keep]), cum[first])
        return self._paths[key]


def _id(ll: Lanelet) -> int:
    return ll.id


def read_lanelet2(
    path: str | Path,
    origin: tuple[float, float] = (0.0, 0.0),
    *,
    link_tolerance_m: float = LINK_TOLERANCE_M,
) -> LaneletMap:
    """Read a lanelet2 ``.osm`` map: its lanelets in metres (UTM about ``origin``, given as
    (lat, lon) in degrees, as the INTERACTION devkit) and their topology.

    Raises ``LaneFileError`` naming the file, line and element: not XML or not ``<osm>``,
    unparsable or out-of-range coordinates, a way that references a missing node, a lanelet
    without exactly one left and one right way member, a boundary way that is missing, has
    fewer than 2 nodes or zero length, or a file without lanelets.
    """
    p = _OsmParser(Path(path))
    p.parse()
    index = {node: k for k, node in enumerate(p.node_ids)}
    xy = project_latlon(np.array(p.lat), np.array(p.lon), origin).reshape(-1, 2)
    bad = np.flatnonzero(~np.isfinite(xy).all(axis=1))
    if len(bad):
        k = int(bad[0])
        raise LaneFileError(
            p.path, p.node_lines[k], f"node {p.node_ids[k]}: lat/lon cannot be projected"
        )
    for way in p.ways.values():
        for ref in way.refs:
            if ref not in index:
                raise LaneFileError(
                    p.path,
                    way.line,
                    f"way {way.id} references node {ref}, which is not in the file",
                )
    lanelets = [
        _lanelet(p, rel, index, xy)
        for rel in p.relations.values()
        if rel.tags.get("type") == "lanelet"
    ]
    if not lanelets:
        raise LaneFileError(
            p.path, 1, "no lanelet (<relation> tagged type=lanelet): expected a lanelet2 map"
        )
    return LaneletMap(p.path, origin, lanelets, link_tolerance_m)


def _lanelet(p: _OsmParser, rel: _Element, index: dict[int, int], xy: np.ndarray) -> Lanelet:
    def fail(message: str) -> LaneFileError:
        return LaneFileError(p.path, rel.line, f"lanelet {rel.id}: {message}")

    bounds: dict[str, tuple[int, np.ndarray, tuple[int, ...]]] = {}
    for role in ("left", "right"):
        refs = [ref for kind, ref, r in rel.members if r == role]
        if len(refs) != 1:
            raise fail(f"expected one {role!r} boundary member, found {len(refs)}")
        kinds = [kind for kind, _, r in rel.members if r == role]
        if kinds[0] != "way":
            raise fail(f"its {role} boundary member is a {kinds[0] or 'untyped'} member, not a way")
        way = p.ways.get(refs[0])
        if way is None:
            raise fail(f"its {role} boundary, way {refs[0]}, is not in the file")
        nodes = tuple(way.refs)
        pts = xy[[index[n] for n in nodes]]
        if len(nodes) < 2 or len(_drop_repeats(pts)) < 2:
            raise fail(f"its {role} boundary, way {way.id}, has fewer than 2 distinct points")
        bounds[role] = (way.id, pts, nodes)
    (lw, left, lnodes), (rw, right, rnodes) = bounds["left"], bounds["right"]
    flip_left, flip_right = _reconcile(left, right)
    if flip_left:
        left, lnodes = left[::-1], lnodes[::-1]
    if flip_right:
        right, rnodes = right[::-1], rnodes[::-1]
    return Lanelet(
        id=rel.id,
        left=np.ascontiguousarray(left),
        right=np.ascontiguousarray(right),
        left_nodes=lnodes,
        right_nodes=rnodes,
        left_way=lw,
        right_way=rw,
        left_flipped=flip_left,
        right_flipped=flip_right,
        centerline=Centerline.from_points(f"lanelet{rel.id}", midline(left, right)),
        subtype=rel.tags.get("subtype", ""),
        one_way=rel.tags.get("one_way", "yes") != "no",
        tags=dict(rel.tags),
    )


def _near(
    lanelet_map: LaneletMap, points: np.ndarray, radius_m: float
) -> list[list[tuple[int, float]]]:
    """Per point of ``points`` (N, 2): (lanelet id, s of the projection clipped to the
    lanelet) of the lanelets whose centerline is within ``radius_m``, nearest first.
    One vectorised grid query for all points."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if not np.isfinite(pts).all():
        raise ValueError("lanelet paths: points must be finite")
    seg_set = lanelet_map.segments
    pi, seg, _ = seg_set.near(pts, radius_m)
    s, _ = seg_set.frenet(pts[pi, 0], pts[pi, 1], seg)
    owner = seg_set.owner[seg]
    s = np.clip(s, 0.0, lanelet_map._length_array[owner])
    lids = lanelet_map.ids[owner].tolist()
    bounds = np.searchsorted(pi, np.arange(len(pts) + 1)).tolist()
    s_list = s.tolist()
    return [list(zip(lids[a:b], s_list[a:b], strict=True)) for a, b in itertools.pairwise(bounds)]


def single_lanelet_paths(
    lanelet_map: LaneletMap, point: np.ndarray, radius_m: float
) -> list[LaneletPath]:
    """One path per lanelet whose centerline is within ``radius_m`` [m] of ``point`` (2,),
    nearest first: the lanelet-as-token design."""
    return _singles(lanelet_map, _near(lanelet_map, point, radius_m)[0])


def _singles(lanelet_map: LaneletMap, near: list[tuple[int, float]]) -> list[LaneletPath]:
    return [LaneletPath((i,), lanelet_map.lanelets[i].centerline, i, s) for i, s in near]


def lanelet_paths(
    lanelet_map: LaneletMap,
    point: np.ndarray,
    radius_m: float,
    length_m: float,
    *,
    behind_m: float = 20.0,
    max_paths: int = 16,
) -> list[LaneletPath]:
    """Chains of lanelets around ``point`` (2,) [m]: the lane-token design.

    From each lanelet whose centerline is within ``radius_m`` of the point (nearest first),
    successors are followed until the path reaches ``length_m`` past the point's projection,
    a lanelet without successors, or a lanelet already on the path (a ring is gone round
    once); each fork gives one path per branch (in increasing id). Each path is then extended
    back along predecessors until it starts ``behind_m`` before the point, taking at each
    merge the predecessor whose end heading is closest to the current start heading (one
    chain back, so paths do not multiply behind). Duplicates, and paths contained in
    another path as a contiguous run, are dropped; at most ``max_paths`` are returned (the
    walk stops after 4 ``max_paths`` candidates).

    Cost: one grid query for the start lanelets (vectorised over points in
    ``lanelet_paths_many``), then per start a depth-first walk over at most B branches of D
    lanelets each (D ~ (length_m + behind_m) / lanelet length): O(K B D) dict look-ups for
    K starts, and the duplicate test O(F^2) substring tests for F candidates; the joined
    centerlines are cached on the map per id sequence. About 0.2 ms per point on the
    INTERACTION maps (3 m radius, 60 m ahead, about 4 paths per point), plus 0.4 ms for the
    query of a single point (0.01 ms per point in ``lanelet_paths_many``).
    """
    return _chains(
        lanelet_map, _near(lanelet_map, point, radius_m)[0], length_m, behind_m, max_paths
    )


def lanelet_paths_many(
    lanelet_map: LaneletMap,
    points: np.ndarray,
    radius_m: float,
    length_m: float,
    *,
    behind_m: float = 20.0,
    max_paths: int = 16,
    single: bool = False,
) -> list[list[LaneletPath]]:
    """``lanelet_paths`` for each of ``points`` (N, 2), with one grid query for all; with
    ``single`` the ``single_lanelet_paths`` instead (``length_m``, ``behind_m`` and
    ``max_paths`` unused)."""
    near = _near(lanelet_map, points, radius_m)
    if single:
        return [_singles(lanelet_map, n) for n in near]
    return [_chains(lanelet_map, n, length_m, behind_m, max_paths) for n in near]


def _chains(
    lanelet_map: LaneletMap,
    near: list[tuple[int, float]],
    length_m: float,
    behind_m: float,
    max_paths: int,
) -> list[LaneletPath]:
    if not (length_m >= 0 and behind_m >= 0 and max_paths >= 1):
        raise ValueError(
            f"lanelet_paths: need length_m, behind_m >= 0, max_paths >= 1, "
            f"got {length_m}, {behind_m}, {max_paths}"
        )
    lengths, successors = lanelet_map._lengths, lanelet_map._successors
    found: list[tuple[tuple[int, ...], int, float]] = []
    for start, s0 in near:
        stack: list[tuple[tuple[int, ...], float]] = [((start,), lengths[start] - s0)]
        while stack and len(found) < max_paths * 4:
            ids, ahead = stack.pop()
            nxt = [b for b in successors[ids[-1]] if b not in ids]
            if ahead >= length_m or not nxt:
                found.append((_extend_back(lanelet_map, ids, s0, behind_m), start, s0))
                continue
            stack.extend(((*ids, b), ahead + lengths[b]) for b in reversed(nxt))
    # drop repeats and paths that are a contiguous run of a longer one (substring test on
    # ",a,b,c," keys: C speed)
    keys = ["," + ",".join(map(str, ids)) + "," for ids, _, _ in found]
    paths: list[LaneletPath] = []
    kept: set[tuple[int, ...]] = set()
    for (ids, start, s0), key in zip(found, keys, strict=True):
        if ids in kept or any(len(k) > len(key) and key in k for k in keys):
            continue
        kept.add(ids)
        line, offsets = lanelet_map.path_centerline(ids)
        paths.append(LaneletPath(ids, line, start, float(offsets[ids.index(start)]) + s0))
        if len(paths) == max_paths:
            break
    return paths


def _extend_back(
    lanelet_map: LaneletMap, ids: tuple[int, ...], s0: float, behind_m: float
) -> tuple[int, ...]:
    behind = s0
    while behind < behind_m:
        prev = [a for a in lanelet_map._predecessors[ids[0]] if a not in ids]
        if not prev:
            break
        head, out = lanelet_map._head_in[ids[0]], lanelet_map._head_out
        best = max(prev, key=lambda a: float(head[0] * out[a][0] + head[1] * out[a][1]))
        ids = (best, *ids)
        behind += lanelet_map._lengths[best]
    return ids


def _heading(two: np.ndarray) -> np.ndarray:
    d = two[1] - two[0]
    return cast(np.ndarray, d / max(float(np.hypot(d[0], d[1])), 1e-12))


def median_distance_to_centerlines(lanelet_map: LaneletMap, points: np.ndarray) -> float:
    """Median distance [m] of ``points`` (N, 2) [m] to their nearest lanelet centerline.

    A check of the map's frame against tracks: vehicles on the INTERACTION maps are within
    0.4-1.2 m of a centerline in median when the projection is right. Non-finite points are
    ignored; raises ValueError when no point is finite.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    _, dist = lanelet_map.segments.nearest(pts)
    dist = dist[np.isfinite(dist)]
    if len(dist) == 0:
        raise ValueError("median_distance_to_centerlines: no finite point")
    return float(np.median(dist))


def lanelet_routes(lanelet_map: LaneletMap, *, max_routes: int = 4096) -> list[tuple[int, ...]]:
    """Every route through the map: the simple paths along successors from each lanelet
    without predecessors (an entry) to a lanelet without successors (an exit), or to where
    every successor is already on the path (a ring is gone round at most once).

    Lanelets on no such route (a ring without an entry) start routes of their own, so every
    lanelet lies on a route. The routes are the map's lane tokens as centerlines: a window
    around a vehicle on a route is its lane ahead through a roundabout or an intersection,
    one token per way out, where single lanelets would give a row of short stubs. Depth-first
    in increasing lanelet id; a ``ValueError`` when more than ``max_routes`` are found.
    """
    return simple_routes(
        list(lanelet_map.lanelets),
        lanelet_map._successors,
        max_routes=max_routes,
        too_many=f"{lanelet_map.path}: more than {max_routes} routes through the map; "
        "raise max_routes or use single lanelets as lane tokens",
    )


def route_centerlines(lanelet_map: LaneletMap, *, max_routes: int = 4096) -> list[Centerline]:
    """The joined centerline of each of ``lanelet_routes``, in the same order."""
    return [
        lanelet_map.path_centerline(ids)[0]
        for ids in lanelet_routes(lanelet_map, max_routes=max_routes)
    ]
