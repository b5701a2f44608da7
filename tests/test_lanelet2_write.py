"""lanes.lanelet2_write on networks compiled here by netconvert, read back with lanes.lanelet2.

Oracles independent of the writer:

- the analytic geometry of a road (a straight 100 m, then a circular arc of R = 60 m over 60
  degrees), written here by hand as a lanelet2 map with boundaries at +-1.75 m;
- the network file itself, parsed here with ElementTree (not ``lanes.sumo_net``), for which
  routes exist: which arms an entry reaches, and the routes as lane sequences;
- pyproj, for the lat/lon of the nodes about a non-zero origin.
"""

from __future__ import annotations

import math
import os
import re
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pyproj
import pytest
import shapely
from shapely.geometry import LineString

from lanes.centerline import Centerline
from lanes.lanelet2 import (
    LaneletMap,
    lanelet_routes,
    read_lanelet2,
    route_centerlines,
    unproject_xy,
)
from lanes.lanelet2_write import lanelet2_boundaries, write_lanelet2
from lanes.sumo_net import SumoLane, SumoNet, read_sumo_net, sumo_route_centerlines, sumo_routes

RING_R, ARM_M = 25.0, 150.0  # roundabout: ring radius, arm length [m]
BEND_R, BEND_DEG, HALF_W = 60.0, 60.0, 1.75  # the road of test a [m, deg, m]


# --- networks -------------------------------------------------------------------------------


def _pts(points: np.ndarray) -> str:
    return " ".join(f"{x:.4f},{y:.4f}" for x, y in points)


def _netconvert(folder: Path, nodes: str, edges: str, *options: str) -> Path:
    """Compile plain-XML ``nodes`` and ``edges`` with netconvert: the ``.net.xml`` path."""
    from sammp_ext.simulation.binaries import SumoError, find_binary, sumo_env

    try:
        binary = find_binary("netconvert")
    except SumoError as exc:
        pytest.skip(f"SUMO is not installed: {exc}")
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "plain.nod.xml").write_text(f"<nodes>\n{nodes}\n</nodes>\n")
    (folder / "plain.edg.xml").write_text(f"<edges>\n{edges}\n</edges>\n")
    net = folder / "plain.net.xml"
    cmd = [
        str(binary),
        "--node-files", str(folder / "plain.nod.xml"),
        "--edge-files", str(folder / "plain.edg.xml"),
        "--output-file", str(net),
        "--offset.disable-normalization", "true",
        "--no-turnarounds", "true",
        *options,
    ]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, env=sumo_env(), check=False)
    assert done.returncode == 0, done.stderr
    return net


def _bend_centre(step_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """The analytic road: the straight (0,0)-(100,0), then the arc about (100, 60) from
    heading +x turning left; (arc points (N, 2), their unit normals to the left (N, 2))."""
    phi = np.radians(np.arange(0.0, BEND_DEG + step_deg / 2, step_deg))
    arc = np.stack([100 + BEND_R * np.sin(phi), BEND_R - BEND_R * np.cos(phi)], axis=1)
    left = np.stack([-np.sin(phi), np.cos(phi)], axis=1)  # towards the centre (100, 60)
    return arc, left


@pytest.fixture(scope="module")
def bend_net(tmp_path_factory: pytest.TempPathFactory) -> Path:
    arc, _ = _bend_centre(2.0)
    end = arc[-1]
    nodes = (
        '<node id="A" x="0" y="0"/>\n<node id="B" x="100" y="0" type="priority"/>\n'
        f'<node id="C" x="{end[0]:.4f}" y="{end[1]:.4f}"/>'
    )
    common = 'numLanes="1" width="3.5" spreadType="center"'  # lane centre = edge shape
    edges = (
        f'<edge id="straight" from="A" to="B" {common} shape="0,0 100,0"/>\n'
        f'<edge id="bend" from="B" to="C" {common} shape="{_pts(arc)}"/>'
    )
    return _netconvert(tmp_path_factory.mktemp("bend"), nodes, edges)


def _roundabout(folder: Path, lanes: int, *options: str) -> Path:
    """Four arms (east, north, west, south) of ``ARM_M`` into a ring of ``RING_R``, traffic
    counter-clockwise, ``lanes`` lanes on every edge."""
    nodes, edges, ring = [], [], []
    for k in range(4):
        a = k * math.pi / 2
        c, s = math.cos(a), math.sin(a)
        nodes.append(f'<node id="c{k}" x="{RING_R * c:.4f}" y="{RING_R * s:.4f}" type="priority"/>')
        far = RING_R + ARM_M
        nodes.append(f'<node id="a{k}" x="{far * c:.4f}" y="{far * s:.4f}"/>')
        phi = np.linspace(a, a + math.pi / 2, 19)
        arc = RING_R * np.stack([np.cos(phi), np.sin(phi)], axis=1)
        edges.append(
            f'<edge id="ring{k}" from="c{k}" to="c{(k + 1) % 4}" numLanes="{lanes}" '
            f'speed="10" shape="{_pts(arc)}"/>'
        )
        edges.append(f'<edge id="in{k}" from="a{k}" to="c{k}" numLanes="{lanes}" speed="14"/>')
        edges.append(f'<edge id="out{k}" from="c{k}" to="a{k}" numLanes="{lanes}" speed="14"/>')
        ring.append(f"c{k}")
    edges.append(f'<roundabout nodes="{" ".join(ring)}" edges="ring0 ring1 ring2 ring3"/>')
    return _netconvert(folder, "\n".join(nodes), "\n".join(edges), *options)


@pytest.fixture(scope="module")
def roundabout1(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _roundabout(tmp_path_factory.mktemp("rb1"), 1)


# --- the oracle of the network file (ElementTree) -------------------------------------------


def _file_links(net_file: Path) -> tuple[set[str], dict[str, list[str]]]:
    """Lanes and lane -> next lanes of the file: a connection leads from its lane to its
    ``via`` lane when it has one, else to its ``to`` lane (SUMO's net format)."""
    root = ET.parse(net_file).getroot()
    lanes = {lane.get("id", "") for edge in root.iter("edge") for lane in edge.iter("lane")}
    nxt: dict[str, list[str]] = {}
    for c in root.iter("connection"):
        src = f"{c.get('from')}_{c.get('fromLane')}"
        dst = c.get("via") or f"{c.get('to')}_{c.get('toLane')}"
        if src in lanes and dst in lanes:
            nxt.setdefault(src, []).append(dst)
    return lanes, nxt


def _same_routes(lmap: LaneletMap, net: SumoNet, net_file: Path) -> list[tuple[str, ...]]:
    """The map's routes as SUMO lanes, checked to be the network's and its file's: links by
    shared node ids only, as many as the network's, the same routes in both readers."""
    assert lmap.quirks["coordinate_links"] == 0
    assert lmap.link_count == sum(len(s) for s in net.successors.values())
    routes = _lane_routes(lmap)
    expected = _file_routes(net_file)
    assert len(routes) == len(set(routes)) == len(sumo_routes(net)) == len(expected)
    assert set(routes) == set(sumo_routes(net)) == expected
    return routes


def _file_routes(net_file: Path) -> set[tuple[str, ...]]:
    """The routes' definition applied to the file: maximal simple paths from the lanes
    nothing leads into (every lane of these networks lies on one)."""
    lanes, nxt = _file_links(net_file)
    led_into = {b for bs in nxt.values() for b in bs}
    routes: set[tuple[str, ...]] = set()

    def grow(path: tuple[str, ...]) -> None:
        ahead = [b for b in nxt.get(path[-1], []) if b not in path]
        if not ahead:
            routes.add(path)
        for b in ahead:
            grow((*path, b))

    for lane in sorted(lanes - led_into):
        grow((lane,))
    return routes


def _edge(lane: str) -> str:
    return lane.rsplit("_", 1)[0]


# --- helpers --------------------------------------------------------------------------------


def _by_lane(lmap: LaneletMap) -> dict[str, int]:
    """SUMO lane id -> lanelet id, from the lanelets' ``sumo_lane`` tags."""
    return {ll.tags["sumo_lane"]: lid for lid, ll in lmap.lanelets.items()}


def _lane_routes(lmap: LaneletMap) -> list[tuple[str, ...]]:
    """The map's routes as sequences of SUMO lane ids."""
    tag = {lid: ll.tags["sumo_lane"] for lid, ll in lmap.lanelets.items()}
    return [tuple(tag[i] for i in ids) for ids in lanelet_routes(lmap)]


def _hausdorff_both_ways(a: list[Centerline], b: list[Centerline]) -> float:
    """The largest, over both lists, of each line's Hausdorff distance to its nearest line
    in the other list [m]."""
    d = np.array([[shapely.hausdorff_distance(x.line, y.line) for y in b] for x in a])
    return float(max(d.min(axis=1).max(), d.min(axis=0).max()))


def _round_trip(net: SumoNet, folder: Path) -> LaneletMap:
    return read_lanelet2(write_lanelet2(net, folder / "map.osm"))


def _hand_map(path: Path) -> Path:
    """The road of test a as a lanelet2 map written by hand from its analytic geometry:
    lanelet 1 the straight, lanelet 2 the arc (every 0.5 degree), boundaries at +-1.75 m,
    the two joined at shared nodes at (100, 0 +- 1.75)."""
    arc, normal = _bend_centre(0.5)
    straight_left = np.array([[0.0, HALF_W], [100.0, HALF_W]])
    straight_right = np.array([[0.0, -HALF_W], [100.0, -HALF_W]])
    ways = {
        11: straight_left,
        12: straight_right,
        21: arc + HALF_W * normal,  # inside of the left turn: radius 58.25
        22: arc - HALF_W * normal,  # outside: radius 61.75
    }
    nodes: dict[tuple[float, float], int] = {}
    refs: dict[int, list[int]] = {}
    for wid, pts in ways.items():
        refs[wid] = [nodes.setdefault((round(x, 9), round(y, 9)), 100 + len(nodes)) for x, y in pts]
    assert refs[11][-1] == refs[21][0] and refs[12][-1] == refs[22][0]  # shared joint nodes
    xy = np.array(list(nodes))
    latlon = unproject_xy(xy[:, 0], xy[:, 1])
    lines = ['<?xml version="1.0"?>', '<osm version="0.6">']
    for nid, (lat, lon) in zip(nodes.values(), latlon.tolist(), strict=True):
        lines.append(f'<node id="{nid}" lat="{lat:.12f}" lon="{lon:.12f}"/>')
    for wid, nds in refs.items():
        lines += [f'<way id="{wid}">', *(f'<nd ref="{n}"/>' for n in nds), "</way>"]
    for lid, (left, right) in {1: (11, 12), 2: (21, 22)}.items():
        lines += [
            f'<relation id="{lid}">',
            f'<member type="way" ref="{left}" role="left"/>',
            f'<member type="way" ref="{right}" role="right"/>',
            '<tag k="type" v="lanelet"/>',
            '<tag k="subtype" v="road"/>',
            "</relation>",
        ]
    lines.append("</osm>")
    path.write_text("\n".join(lines) + "\n")
    return path


# --- a: independent geometry ----------------------------------------------------------------


def test_a_straight_and_arc_road_matches_its_analytic_lanelet2_map(
    bend_net: Path, tmp_path: Path
) -> None:
    net = read_sumo_net(bend_net)
    hand = read_lanelet2(_hand_map(tmp_path / "hand.osm"))
    sumo_lines = sumo_route_centerlines(net)
    hand_lines = route_centerlines(hand)
    assert len(sumo_lines) == len(hand_lines) == 1  # one road, straight_0 + :B_0_0 + bend_0
    # SUMO keeps 2 decimals and samples the arc every 2 degrees (sagitta 9 mm)
    assert shapely.hausdorff_distance(sumo_lines[0].line, hand_lines[0].line) < 0.05
    # the written map: the same route, its boundaries the hand map's (left inside the bend)
    written = _round_trip(net, tmp_path)
    written_lines = route_centerlines(written)
    assert len(written_lines) == 1
    assert shapely.hausdorff_distance(written_lines[0].line, hand_lines[0].line) < 0.05
    (route,) = lanelet_routes(written)
    for side in ("left", "right"):
        ours = LineString(np.concatenate([getattr(written.lanelets[i], side) for i in route]))
        theirs = LineString(np.concatenate([getattr(hand.lanelets[i], side) for i in (1, 2)]))
        assert shapely.hausdorff_distance(ours, theirs) < 0.05, side


# --- b: roundabouts -------------------------------------------------------------------------


def test_single_lane_roundabout_routes_survive_the_round_trip(
    roundabout1: Path, tmp_path: Path
) -> None:
    net = read_sumo_net(roundabout1)
    lmap = _round_trip(net, tmp_path)
    # one lanelet per lane, ids in sorted lane order, tagged as lanelet2 roads
    assert [ll.tags["sumo_lane"] for ll in lmap.lanelets.values()] == sorted(net.lanes)
    assert all(ll.subtype == "road" and ll.one_way for ll in lmap.lanelets.values())
    # every link of the network is a link by shared node ids, and there are no others
    by = _by_lane(lmap)
    for a, succ in net.successors.items():
        for b in succ:
            la, lb = lmap.lanelets[by[a]], lmap.lanelets[by[b]]
            assert (la.left_nodes[-1], la.right_nodes[-1]) == (lb.left_nodes[0], lb.right_nodes[0])
    # the routes: those of the file's connections, the same in both readers
    routes = _same_routes(lmap, net, roundabout1)
    # what they are, from the file's connections between edges: each entry arm reaches
    # exits by the ring; one route per (entry, exit) pair (one lane: one way to go), plus
    # per entry the route once round the ring, which stops where it would re-enter it
    _, nxt = _file_links(roundabout1)
    edge_next: dict[str, set[str]] = {}
    for a, bs in nxt.items():
        for b in bs:
            edge_next.setdefault(_edge(a), set()).add(_edge(b))
    normal_next = {  # edge -> the normal edges next to it, through internal ones
        e: _next_normal(edge_next, e) for e in edge_next if not e.startswith(":")
    }
    entries = sorted(e for e in normal_next if e not in set().union(*normal_next.values()))
    exits = sorted({e for es in normal_next.values() for e in es} - set(normal_next))
    assert entries == ["in0", "in1", "in2", "in3"] and exits == ["out0", "out1", "out2", "out3"]
    pairs = {(e, x) for e in entries for x in _reach(normal_next, e) if x in exits}
    out_routes = [r for r in routes if _edge(r[-1]) in exits]
    round_routes = [r for r in routes if _edge(r[-1]) not in exits]
    assert {(_edge(r[0]), _edge(r[-1])) for r in out_routes} == pairs
    assert len(out_routes) == len(pairs) == 16  # no U-turn at an arm, but once round: 4 x 4
    assert len(round_routes) == len(entries)
    for r in round_routes:
        assert all(b in r for b in net.successors[r[-1]])  # next: a ring lane already passed
    assert all(_edge(r[0]) in entries for r in routes)
    # the geometry: each SUMO route token has a lanelet route within 5 cm, and vice versa
    assert _hausdorff_both_ways(sumo_route_centerlines(net), route_centerlines(lmap)) < 0.05


def _next_normal(edge_next: dict[str, set[str]], start: str) -> set[str]:
    """The normal edges reached from ``start`` through internal (``:``) edges only."""
    found: set[str] = set()
    todo = list(edge_next.get(start, ()))
    while todo:
        e = todo.pop()
        if not e.startswith(":"):
            found.add(e)
        else:
            todo.extend(edge_next.get(e, ()))
    return found


def _reach(graph: dict[str, set[str]], start: str) -> set[str]:
    """Every node reachable from ``start`` in one or more steps."""
    seen: set[str] = set()
    todo = list(graph.get(start, ()))
    while todo:
        n = todo.pop()
        if n not in seen:
            seen.add(n)
            todo.extend(graph.get(n, ()))
    return seen


@pytest.mark.parametrize(
    ("options", "tolerance_m"),
    [
        # SUMO's default: internal lanes of 5 points, turning up to about 25 degrees at a
        # vertex. The reader's midline averages the boundaries at equal fractions of their
        # length; on such a lane the outer boundary is longer, so the two points averaged
        # are not opposite, and the midline is up to 8 cm off the lane's shape (though the
        # boundaries are symmetric about it: see below).
        ((), 0.10),
        # internal lanes of 20 points: the same midline within 1 cm
        (("--junctions.internal-link-detail", "20"), 0.05),
    ],
    ids=["default", "fine-internal-lanes"],
)
def test_two_lane_roundabout_routes_survive_the_round_trip(
    tmp_path: Path, options: tuple[str, ...], tolerance_m: float
) -> None:
    net_file = _roundabout(tmp_path / "net", 2, *options)
    net = read_sumo_net(net_file)
    lmap = _round_trip(net, tmp_path)
    assert {net.lanes[lane].index for lane in net.lanes if not lane.startswith(":")} == {0, 1}
    routes = _same_routes(lmap, net, net_file)
    assert {_edge(r[0]) for r in routes} == {"in0", "in1", "in2", "in3"}
    assert _hausdorff_both_ways(sumo_route_centerlines(net), route_centerlines(lmap)) < tolerance_m
    turn = _largest_turn(net)
    assert turn < math.radians(45.0)  # (measured: 27 degrees, 7 with the finer lanes)
    for ll in lmap.lanelets.values():
        lane = net.lanes[ll.tags["sumo_lane"]]
        # the boundaries are symmetric about the lane's shape, point by point
        mid = LineString((ll.left + ll.right) / 2)
        assert shapely.hausdorff_distance(mid, LineString(lane.shape)) < 1e-3
        # ... and width/2 either side, left on the left: the signed offset from the shape
        # (end segments extended) is width/2, more only at the outside of a turn (the
        # mitre: width/2 / cos(turn/2) for the network's largest turn)
        line = Centerline.from_points(lane.id, lane.shape)
        half = lane.width / 2
        for side, sign in ((ll.left, 1.0), (ll.right, -1.0)):
            _, d = line.project(side, search_m=10.0)
            assert np.all(sign * d > half - 5e-3), (lane.id, sign)
            assert np.all(sign * d < half / math.cos(turn / 2) + 5e-3), (lane.id, sign)


def _largest_turn(net: SumoNet) -> float:
    """The largest change of heading [rad] between consecutive segments of the network's
    lane shapes, within a lane or across a link."""

    def headings(lane: str) -> np.ndarray:
        d = np.diff(net.lanes[lane].shape, axis=0)
        d = d[np.hypot(d[:, 0], d[:, 1]) > 1e-6]
        return np.arctan2(d[:, 1], d[:, 0])

    pairs = [headings(lane) for lane in net.lanes]
    pairs += [
        np.array([headings(a)[-1], headings(b)[0]]) for a, bs in net.successors.items() for b in bs
    ]
    return max(
        float(np.abs((np.diff(h) + np.pi) % (2 * np.pi) - np.pi).max(initial=0.0)) for h in pairs
    )


# --- c: coordinates -------------------------------------------------------------------------


def test_coordinates_round_trip_about_a_non_zero_origin(roundabout1: Path, tmp_path: Path) -> None:
    origin = (37.0, -122.0)  # INTERACTION-like; UTM zone floor((-122 + 180) / 6) + 1 = 10
    net = read_sumo_net(roundabout1)
    path = write_lanelet2(net, tmp_path / "map.osm", origin=origin)
    bounds = {b.lane: b for b in lanelet2_boundaries(net)}
    # the file's lat/lon, projected here with pyproj: the boundaries in the network frame
    root = ET.parse(path).getroot()
    zone10 = pyproj.Proj(proj="utm", zone=10, ellps="WGS84", datum="WGS84")
    x0, y0 = zone10(origin[1], origin[0])
    ids = [int(n.get("id", "")) for n in root.iter("node")]
    lat = np.array([float(n.get("lat", "")) for n in root.iter("node")])
    lon = np.array([float(n.get("lon", "")) for n in root.iter("node")])
    assert np.abs(lat - 37.0).max() < 0.01 and np.abs(lon + 122.0).max() < 0.01
    x, y = zone10(lon, lat)
    xy = dict(zip(ids, np.stack([x - x0, y - y0], axis=1), strict=True))
    way_nodes = {
        int(w.get("id", "")): [int(nd.get("ref", "")) for nd in w.iter("nd")]
        for w in root.iter("way")
    }
    worst = 0.0
    for rel in root.iter("relation"):
        tags = {t.get("k"): t.get("v") for t in rel.iter("tag")}
        members = {m.get("role"): int(m.get("ref", "")) for m in rel.iter("member")}
        b = bounds[str(tags["sumo_lane"])]
        for role, expected in (("left", b.left), ("right", b.right)):
            got = np.array([xy[n] for n in way_nodes[members[role]]])
            worst = max(worst, float(np.abs(got - expected).max()))
    assert worst < 1e-3
    # and the reader, with the same origin, gives the network frame back
    lmap = read_lanelet2(path, origin)
    for lane, lid in _by_lane(lmap).items():
        ll = lmap.lanelets[lid]
        np.testing.assert_allclose(ll.left, bounds[lane].left, atol=1e-3)
        np.testing.assert_allclose(ll.right, bounds[lane].right, atol=1e-3)


# --- d: errors ------------------------------------------------------------------------------


def _lane(lane_id: str, *points: tuple[float, float], internal: bool = False) -> SumoLane:
    return SumoLane(lane_id, _edge(lane_id), 0, internal, 3.2, np.array(points, dtype=float))


def _net(lanes: list[SumoLane], successors: dict[str, tuple[str, ...]]) -> SumoNet:
    return SumoNet(Path("hand.net.xml"), {lane.id: lane for lane in lanes}, {}, successors)


def test_a_missing_folder_is_named_and_nothing_is_written(tmp_path: Path) -> None:
    net = _net([_lane("a_0", (0, 0), (10, 0))], {})
    path = tmp_path / "missing" / "map.osm"
    with pytest.raises(FileNotFoundError, match=re.escape(str(path))):
        write_lanelet2(net, path)
    assert not path.parent.exists()
    (tmp_path / "file").write_text("not a folder")
    path = tmp_path / "file" / "map.osm"
    with pytest.raises(NotADirectoryError, match=re.escape(str(path))):
        write_lanelet2(net, path)
    assert (tmp_path / "file").read_text() == "not a folder"


def test_a_failed_write_leaves_the_old_map_and_no_temporary_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = write_lanelet2(_net([_lane("a_0", (0, 0), (10, 0))], {}), tmp_path / "map.osm")
    before = path.read_text()

    def fail(src: str, dst: str) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(OSError, match="disk full"):
        write_lanelet2(_net([_lane("b_0", (0, 0), (20, 0))], {}), path)
    assert path.read_text() == before
    assert [p.name for p in tmp_path.iterdir()] == ["map.osm"]


def test_links_a_lanelet2_map_cannot_hold_are_refused(tmp_path: Path) -> None:
    # no internal lanes: a -> b, a -> c and d -> b make one joint of a, d, b, c, where a
    # lanelet2 reader would also link d -> c
    lanes = [
        _lane("a_0", (0, 0), (10, 0)),
        _lane("d_0", (10, -10), (10, 0)),
        _lane("b_0", (10, 0), (20, 0)),
        _lane("c_0", (10, 0), (10, 10)),
    ]
    net = _net(lanes, {"a_0": ("b_0", "c_0"), "d_0": ("b_0",)})
    path = tmp_path / "map.osm"
    with pytest.raises(
        ValueError, match="lane 'd_0' ends where lane 'c_0' starts.*--no-internal-links"
    ):
        write_lanelet2(net, path)
    assert not path.exists()


def test_unlinked_lanes_meeting_end_to_start_are_refused(tmp_path: Path) -> None:
    net = _net([_lane("a_0", (0, 0), (10, 0)), _lane("b_0", (10, 0.01), (20, 0))], {})
    path = tmp_path / "map.osm"
    with pytest.raises(ValueError, match="'a_0' ends within 0.05 m of where lane 'b_0' starts"):
        write_lanelet2(net, path)
    assert not path.exists()
