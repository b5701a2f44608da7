"""lanes.lanelet2 on small synthetic lanelet2 maps written here (metres -> lat/lon with pyproj).

The map (all numbers hand-chosen, expected values worked out by hand in the comments):

road, x in [0, 20], traffic +x (lanelets 1, 2, 3) and -x (lanelet 4):

    y = 8..10  ---- way 103 (0,8)->(10,10) ----          left edge of lanelet 3 (widens)
               lanelet 3 (left lane)
    y = 4      ---- way 102 (0,4)->(10,4) ---- way 105 (10,4)->(15,4)->(20,4)
               lanelet 1 (right lane)          lanelet 2 (its right way 104 stored reversed)
    y = 0      ---- way 101 (0,0)->(5,0)->(10,0) ---- way 104 stored (20,0)->(10,0)
               lanelet 4 (oncoming: both ways stored +x, against its travel)
    y = -4     ---- way 106 (0,-4)->(10,-4)

ring ("roundabout") about (100, 0): a square of inner half-side a = 10 (the left boundaries,
traffic counter-clockwise) and outer half-side b = 14; lanelets 11 (south side, +x), 12
(east), 13 (north), 14 (west); each centerline runs corner to corner at half-side
(a + b) / 2 = 12, length a + b = 24 m; each polygon is a trapezoid of area b^2 - a^2 = 96.
Exit lanelet 15 forks off at the south-east corner, straight on in +x to x = 130.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyproj
import pytest
import shapely

from lanes.errors import LaneFileError
from lanes.lanelet2 import (
    LaneletMap,
    lanelet_paths,
    lanelet_paths_many,
    lanelet_routes,
    median_distance_to_centerlines,
    midline,
    project_latlon,
    read_lanelet2,
    route_centerlines,
    single_lanelet_paths,
    unproject_xy,
)

A, B = 10.0, 14.0  # ring: inner and outer half-sides
RX = 100.0  # ring centre x
UM = 1e-6  # the file's 12-decimal degrees hold the metres to 0.1 um

# node id -> (x, y) in metres
NODES: dict[int, tuple[float, float]] = {
    1: (0, 0), 2: (5, 0), 3: (10, 0), 4: (20, 0),
    5: (0, 4), 6: (10, 4), 7: (15, 4), 8: (20, 4),
    9: (0, 8), 10: (10, 10),
    11: (0, -4), 12: (10, -4),
    # ring corners SW, SE, NE, NW: inner 21-24, outer 31-34
    21: (RX - A, -A), 22: (RX + A, -A), 23: (RX + A, A), 24: (RX - A, A),
    31: (RX - B, -B), 32: (RX + B, -B), 33: (RX + B, B), 34: (RX - B, B),
    41: (RX + 30, -A), 42: (RX + 30, -B),
}  # fmt: skip
WAYS: dict[int, tuple[list[int], str]] = {
    101: ([1, 2, 3], "line_thin"),
    102: ([5, 6], "line_thin"),
    103: ([9, 10], "curbstone"),
    104: ([4, 3], "line_thin"),  # stored reversed: lanelet 2 runs 3 -> 4
    105: ([6, 7, 8], "line_thin"),
    106: ([11, 12], "curbstone"),
    111: ([21, 22], "curbstone"), 112: ([22, 23], "curbstone"),
    113: ([23, 24], "curbstone"), 114: ([24, 21], "curbstone"),
    121: ([31, 32], "line_thin"), 122: ([32, 33], "line_thin"),
    123: ([33, 34], "line_thin"), 124: ([34, 31], "line_thin"),
    131: ([22, 41], "virtual"), 132: ([32, 42], "virtual"),
}  # fmt: skip
# lanelet id -> (left way, right way)
LANELETS: dict[int, tuple[int, int]] = {
    1: (102, 101), 2: (105, 104), 3: (103, 102), 4: (106, 101),
    11: (111, 121), 12: (112, 122), 13: (113, 123), 14: (114, 124), 15: (131, 132),
}  # fmt: skip

ZONE31 = pyproj.Proj(proj="utm", ellps="WGS84", zone=31, datum="WGS84")


def _latlon(
    x: float, y: float, proj: pyproj.Proj = ZONE31, origin: tuple[float, float] = (0.0, 0.0)
) -> tuple[float, float]:
    """Metres about ``origin`` (lat, lon) -> (lat, lon) with pyproj's inverse (the oracle)."""
    x0, y0 = proj(origin[1], origin[0])
    lon, lat = proj(x + x0, y + y0, inverse=True)
    return lat, lon


def _osm(
    nodes: dict[int, tuple[float, float]] = NODES,
    ways: dict[int, tuple[list[int], str]] = WAYS,
    lanelets: dict[int, tuple[int | None, int | None]] | None = None,
    *,
    proj: pyproj.Proj = ZONE31,
    origin: tuple[float, float] = (0.0, 0.0),
    extra: str = "",
) -> str:
    """A lanelet2 OSM file in the generator's layout (nodes, ways, relations)."""
    lines = ['<?xml version="1.0"?>', '<osm version="0.6" generator="lanelet2">']
    for nid, (x, y) in nodes.items():
        lat, lon = _latlon(x, y, proj, origin)
        lines.append(
            f'  <node id="{nid}" visible="true" version="1" lat="{lat:.12f}" lon="{lon:.12f}" />'
        )
    for wid, (refs, kind) in ways.items():
        lines.append(f'  <way id="{wid}" visible="true" version="1">')
        lines += [f'    <nd ref="{r}" />' for r in refs]
        lines.append(f'    <tag k="type" v="{kind}" />')
        lines.append("  </way>")
    for lid, (left, right) in (LANELETS if lanelets is None else lanelets).items():
        lines.append(f'  <relation id="{lid}" visible="true" version="1">')
        if left is not None:
            lines.append(f'    <member type="way" ref="{left}" role="left" />')
        if right is not None:
            lines.append(f'    <member type="way" ref="{right}" role="right" />')
        lines.append('    <member type="relation" ref="900" role="regulatory_element" />')
        lines.append('    <tag k="one_way" v="yes" />')
        lines.append('    <tag k="subtype" v="road" />')
        lines.append('    <tag k="type" v="lanelet" />')
        lines.append("  </relation>")
    lines.append('  <relation id="900" visible="true" version="1">')
    lines.append('    <member type="way" ref="101" role="refers" />')
    lines.append('    <tag k="subtype" v="right_of_way" />')
    lines.append('    <tag k="type" v="regulatory_element" />')
    lines.append("  </relation>")
    lines.append(extra)
    lines.append("</osm>")
    return "\n".join(lines) + "\n"


def _write(tmp_path: Path, text: str, name: str = "map.osm") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def lmap(tmp_path_factory: pytest.TempPathFactory) -> LaneletMap:
    return read_lanelet2(_write(tmp_path_factory.mktemp("l2"), _osm()))


def _xy(*ids: int) -> np.ndarray:
    return np.array([NODES[i] for i in ids], dtype=np.float64)


# --- projection -------------------------------------------------------------------------


def test_utm_matches_the_published_zone_edge_easting() -> None:
    # On the equator the edge of a UTM zone (3 deg from its central meridian) has easting
    # 166021.4431 m and the central meridian 500000 m: lon 3 is 333978.5569 m east of lon 0.
    xy = project_latlon(np.array([0.0, 0.0]), np.array([3.0, 0.0]))
    np.testing.assert_allclose(xy, [[500000.0 - 166021.4431, 0.0], [0.0, 0.0]], atol=1e-3)


def test_nodes_round_trip_within_a_millimetre(lmap: LaneletMap) -> None:
    for lid in LANELETS:
        ll = lmap.lanelets[lid]
        for nodes, pts in ((ll.left_nodes, ll.left), (ll.right_nodes, ll.right)):
            np.testing.assert_allclose(pts, _xy(*nodes), atol=1e-3)
    xy = np.array([[0.0, 0.0], [130.0, -14.0], [-250.0, 1000.0]])
    latlon = unproject_xy(xy[:, 0], xy[:, 1])
    np.testing.assert_allclose(project_latlon(latlon[:, 0], latlon[:, 1]), xy, atol=1e-6)


def test_an_origin_elsewhere_uses_its_own_zone(tmp_path: Path) -> None:
    origin = (48.0, 11.0)  # zone 32
    proj = pyproj.Proj(proj="utm", ellps="WGS84", zone=32, datum="WGS84")
    path = _write(tmp_path, _osm(proj=proj, origin=origin))
    ll = read_lanelet2(path, origin=origin).lanelets[1]
    np.testing.assert_allclose(ll.right, _xy(1, 2, 3), atol=1e-3)
    # read about the wrong origin, the same file lands far away
    assert np.abs(read_lanelet2(path).lanelets[1].right).max() > 1e6


# --- lanelets ---------------------------------------------------------------------------


def test_centerlines_are_the_hand_computed_midlines(lmap: LaneletMap) -> None:
    # 1: y = 2 from x 0 to 10, with the right way's middle vertex x = 5
    np.testing.assert_allclose(
        lmap.lanelets[1].centerline.points, [[0, 2], [5, 2], [10, 2]], atol=UM
    )
    # 3 widens: left (0,8)->(10,10), right (0,4)->(10,4): midline (0,6)->(10,7)
    np.testing.assert_allclose(lmap.lanelets[3].centerline.points, [[0, 6], [10, 7]], atol=UM)
    # ring side 11: corner to corner at -(a + b) / 2
    c = (A + B) / 2
    np.testing.assert_allclose(
        lmap.lanelets[11].centerline.points, [[RX - c, -c], [RX + c, -c]], atol=UM
    )
    assert lmap.lanelets[11].centerline.name == "lanelet11"
    assert lmap.lanelets[13].length == pytest.approx(A + B)


def test_a_reversed_right_boundary_is_flipped(lmap: LaneletMap) -> None:
    ll = lmap.lanelets[2]
    assert (ll.left_flipped, ll.right_flipped) == (False, True)
    assert ll.right_nodes == (3, 4)
    np.testing.assert_allclose(ll.right, [[10, 0], [20, 0]], atol=UM)
    # the midline of left (10,4)->(15,4)->(20,4) and right (10,0)->(20,0), in +x
    np.testing.assert_allclose(ll.centerline.points, [[10, 2], [15, 2], [20, 2]], atol=UM)


def test_boundaries_both_stored_against_travel_are_both_flipped(lmap: LaneletMap) -> None:
    # lanelet 4's left way (y = -4) is on its left only when it travels -x
    ll = lmap.lanelets[4]
    assert (ll.left_flipped, ll.right_flipped) == (True, True)
    assert ll.left_nodes == (12, 11) and ll.right_nodes == (3, 2, 1)
    np.testing.assert_allclose(ll.centerline.points, [[10, -2], [5, -2], [0, -2]], atol=UM)
    assert lmap.quirks["left_flipped"] == 1 and lmap.quirks["right_flipped"] == 2
    assert lmap.quirks["both_flipped"] == 1


def test_every_lanelet_has_its_left_boundary_on_its_left(lmap: LaneletMap) -> None:
    for ll in lmap.lanelets.values():
        _, d = ll.centerline.project(ll.left.mean(axis=0, keepdims=True))
        assert d[0] > 0, ll.id


def test_polygons_have_the_hand_computed_areas(lmap: LaneletMap) -> None:
    areas = {1: 40.0, 2: 40.0, 3: 50.0, 4: 40.0, 15: 72.0}
    areas |= {k: B**2 - A**2 for k in (11, 12, 13, 14)}
    for lid, area in areas.items():
        assert lmap.lanelets[lid].polygon.area == pytest.approx(area, abs=1e-3), lid
    # the union: exit 15 overlaps lanelet 12 in the triangle (10,-10), (14,-10), (14,-14)
    # (ring coordinates) of area (b - a)^2 / 2 = 8
    drivable = lmap.drivable_area()
    assert drivable.area == pytest.approx(170 + 4 * (B**2 - A**2) + 72 - 8, abs=1e-2)
    assert shapely.contains_xy(drivable, 5.0, 2.0) and not shapely.contains_xy(drivable, 50, 0)


def test_midline_averages_at_both_boundaries_vertices() -> None:
    left = np.array([[0.0, 2.0], [10.0, 2.0]])
    right = np.array([[0.0, 0.0], [2.0, 0.0], [10.0, 0.0]])
    np.testing.assert_allclose(midline(left, right), [[0, 1], [2, 1], [10, 1]])


def test_midline_of_bent_boundaries_is_shapelys_average_at_the_vertices() -> None:
    """Both coordinates vary: the left boundary's vertices lie at t = 0, 5/11, 1 of its
    length, the right one's at 0, 6/16, 1; the midline's points are, at the union of those
    t, the average of shapely's points at that normalised distance on each boundary."""
    left = np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 10.0]])
    right = np.array([[2.0, 0.0], [2.0, 6.0], [10.0, 12.0]])
    t = [0.0, 6 / 16, 5 / 11, 1.0]
    lines = [shapely.LineString(left), shapely.LineString(right)]
    expected = [
        0.5 * sum(np.array(line.interpolate(u, normalized=True).coords[0]) for line in lines)
        for u in t
    ]
    np.testing.assert_allclose(midline(left, right), expected, atol=1e-12)


# --- topology ---------------------------------------------------------------------------


def test_successors_and_predecessors_as_built(lmap: LaneletMap) -> None:
    succ = {1: (2,), 2: (), 3: (), 4: (), 11: (12, 15), 12: (13,), 13: (14,), 14: (11,), 15: ()}
    for lid, expected in succ.items():
        assert lmap.successors(lid) == expected, lid
    pred = {1: (), 2: (1,), 11: (14,), 12: (11,), 13: (12,), 14: (13,), 15: (11,)}
    for lid, expected in pred.items():
        assert lmap.predecessors(lid) == expected, lid
    assert lmap.link_count == 6 and lmap.quirks["coordinate_links"] == 0
    with pytest.raises(KeyError, match="no lanelet 99"):
        lmap.successors(99)


def test_neighbours_share_a_boundary_way_in_the_same_direction(lmap: LaneletMap) -> None:
    assert lmap.left(1) == (3,) and lmap.right(3) == (1,)
    # lanelet 4 shares way 101 with lanelet 1, but in the opposite direction
    assert lmap.right(1) == () and lmap.right(4) == () and lmap.left(4) == ()
    assert lmap.left(3) == () and lmap.left(2) == () and lmap.left(11) == ()


def test_ends_without_shared_nodes_link_by_coordinates(tmp_path: Path) -> None:
    # lanelet 2 starts on nodes of its own, 1 cm (link) or 20 cm (no link) from lanelet 1's end
    for shift, linked in ((0.01, True), (0.2, False)):
        nodes = dict(NODES) | {51: (10.0 + shift, 0.0), 52: (10.0 + shift, 4.0)}
        ways = dict(WAYS) | {104: ([4, 51], "line_thin"), 105: ([52, 7, 8], "line_thin")}
        lm = read_lanelet2(_write(tmp_path, _osm(nodes, ways), f"gap{shift}.osm"))
        assert lm.successors(1) == ((2,) if linked else ())
        assert lm.quirks["coordinate_links"] == int(linked)


# --- paths ------------------------------------------------------------------------------


def test_a_chain_round_the_ring_is_one_path(lmap: LaneletMap) -> None:
    point = np.array([RX, -(A + B) / 2])  # middle of lanelet 11
    paths = lanelet_paths(lmap, point, radius_m=1.0, length_m=1000.0, behind_m=30.0)
    by_ids = {p.ids: p for p in paths}
    assert set(by_ids) == {(11, 12, 13, 14), (14, 11, 15)}
    ring = by_ids[(11, 12, 13, 14)]  # once round: 14 -> 11 closes it, nothing behind 11 is new
    assert ring.centerline.length == pytest.approx(4 * (A + B))
    assert ring.s == pytest.approx((A + B) / 2) and ring.start == 11
    assert ring.centerline.name == "lanelet11+lanelet12+lanelet13+lanelet14"
    exit_ = by_ids[(14, 11, 15)]  # the exit branch, extended 24 m back past the point
    assert exit_.centerline.length == pytest.approx(2 * (A + B) + 18.0)
    assert exit_.s == pytest.approx(1.5 * (A + B))


def test_paths_branch_at_the_fork_and_stop_at_the_length(lmap: LaneletMap) -> None:
    point = np.array([RX, -(A + B) / 2])
    paths = lanelet_paths(lmap, point, radius_m=1.0, length_m=40.0, behind_m=5.0)
    # 12 m left of 11, +24 (12) = 36 < 40, +24 (13) = 60: stop; 12 + 18 (exit): dead end
    assert [p.ids for p in paths] == [(11, 12, 13), (11, 15)]
    assert [p.centerline.length for p in paths] == pytest.approx([72.0, 42.0])
    assert lanelet_paths(lmap, point, 1.0, 40.0, behind_m=5.0, max_paths=1)[0].ids == (11, 12, 13)


def test_a_path_crosses_the_seam_of_the_ring_and_reaches_back(lmap: LaneletMap) -> None:
    c = (A + B) / 2
    point = np.array([RX - c, 0.0])  # middle of lanelet 14 (west side, going -y)
    paths = lanelet_paths(lmap, point, radius_m=1.0, length_m=30.0, behind_m=20.0)
    # ahead: 12 + 24 (11) = 36 >= 30; behind: 12 < 20, so 13 in front: 36
    assert [p.ids for p in paths] == [(13, 14, 11)]
    assert paths[0].s == pytest.approx(36.0)
    s, d = paths[0].centerline.project(point[None, :])
    assert s[0] == pytest.approx(36.0) and d[0] == pytest.approx(0.0, abs=UM)


def test_single_lanelet_tokens_and_the_batch_form(lmap: LaneletMap) -> None:
    point = np.array([5.0, 3.0])  # lanelet 1 (1 m), lanelet 3 (3.4 m), lanelet 4 (5 m)
    singles = single_lanelet_paths(lmap, point, radius_m=4.0)
    assert [(p.ids, p.start) for p in singles] == [((1,), 1), ((3,), 3)]
    assert singles[0].s == pytest.approx(5.0)
    points = np.array([[5.0, 3.0], [RX, -(A + B) / 2], [50.0, 50.0]])
    many = lanelet_paths_many(lmap, points, 1.5, 40.0, behind_m=5.0)
    assert [[p.ids for p in ps] for ps in many] == [[(1, 2)], [(11, 12, 13), (11, 15)], []]
    one = [lanelet_paths(lmap, p, 1.5, 40.0, behind_m=5.0) for p in points]
    assert [[p.ids for p in ps] for ps in one] == [[p.ids for p in ps] for ps in many]
    single = lanelet_paths_many(lmap, points, 4.0, 0.0, single=True)
    assert [[p.ids for p in ps] for ps in single] == [[(1,), (3,)], [(11,)], []]


def test_median_distance_to_centerlines(lmap: LaneletMap) -> None:
    # 0.5 m above and below lanelet 1's centerline y = 2, 0.7 m above it
    points = np.array([[2.0, 2.5], [5.0, 1.5], [8.0, 2.7], [np.nan, 0.0]])
    assert median_distance_to_centerlines(lmap, points) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="no finite point"):
        median_distance_to_centerlines(lmap, np.full((2, 2), np.nan))


# --- bad input --------------------------------------------------------------------------


def _error(tmp_path: Path, text: str) -> LaneFileError:
    path = _write(tmp_path, text, "bad.osm")
    with pytest.raises(LaneFileError) as info:
        read_lanelet2(path)
    assert str(info.value).startswith(f"{path}:")
    return info.value


def test_a_lanelet_without_a_boundary_names_its_id(tmp_path: Path) -> None:
    err = _error(tmp_path, _osm(lanelets=dict(LANELETS) | {12: (112, None)}))
    assert "lanelet 12" in str(err) and "'right'" in str(err)
    err = _error(tmp_path, _osm(lanelets={7: (None, 101)}))
    assert "lanelet 7" in str(err) and "'left'" in str(err)


def test_a_missing_boundary_way_names_the_lanelet_and_way(tmp_path: Path) -> None:
    err = _error(tmp_path, _osm(lanelets={1: (102, 555)}))
    assert "lanelet 1" in str(err) and "way 555" in str(err)


def test_a_way_with_a_missing_node_names_the_way_and_node(tmp_path: Path) -> None:
    text = _osm(ways=dict(WAYS) | {106: ([11, 999], "curbstone")})
    err = _error(tmp_path, text)
    assert "way 106" in str(err) and "node 999" in str(err)
    # the line is the way's
    assert text.splitlines()[err.line - 1].strip().startswith('<way id="106"')


def test_unparsable_coordinates_name_the_node(tmp_path: Path) -> None:
    text = _osm().replace('<node id="7" visible="true" version="1" lat="', '<node id="7" lat="x')
    err = _error(tmp_path, text)
    assert "node 7" in str(err) and "lat=" in str(err)
    text = _osm().replace('<node id="8" visible="true" version="1" lat="', '<node id="8" lat="91')
    assert "node 8" in str(_error(tmp_path, text))


def test_not_an_osm_file(tmp_path: Path) -> None:
    assert "expected an OSM file" in str(_error(tmp_path, '<?xml version="1.0"?>\n<net/>\n'))
    assert "not valid XML" in str(_error(tmp_path, "lat,lon\n1,2\n"))
    assert "no lanelet" in str(_error(tmp_path, _osm(lanelets={})))
    with pytest.raises(LaneFileError, match="cannot read"):
        read_lanelet2(tmp_path / "missing.osm")


def test_a_zero_length_boundary_names_the_lanelet(tmp_path: Path) -> None:
    err = _error(tmp_path, _osm(ways=dict(WAYS) | {102: ([5], "line_thin")}))
    assert "lanelet 1" in str(err) and "way 102" in str(err)


def test_routes_run_from_entries_to_exits_and_cover_the_ring(lmap: LaneletMap) -> None:
    # sources 1, 3, 4; the ring has no entry, so its routes start at its lowest id, 11, and
    # go round once (14 -> 11 closes it) or leave by the exit 15
    routes = lanelet_routes(lmap)
    assert routes == [(1, 2), (3,), (4,), (11, 12, 13, 14), (11, 15)]
    lines = route_centerlines(lmap)
    assert [c.length for c in lines[3:]] == pytest.approx([4 * (A + B), (A + B) + 18.0])
    with pytest.raises(ValueError, match="more than 4 routes"):
        lanelet_routes(lmap, max_routes=4)


# --- where a path stops, the merge behind, nested chains (mutation pass L8-L10) ----------


def test_a_path_stops_at_the_first_lanelet_that_reaches_the_length(lmap: LaneletMap) -> None:
    point = np.array([RX, -(A + B) / 2])  # middle of lanelet 11: 12 m of it ahead
    # 12 + 24 (lanelet 12) = 36 m ahead: that reaches lengths 34 and 35.5, so the path ends
    # with 12 and does not take 13 (12 + 24 + 24 = 60) as well (36 itself is not tested: the
    # lengths come through lat/lon and may land a hair either side of it)
    for length in (34.0, 35.5):
        paths = lanelet_paths(lmap, point, radius_m=1.0, length_m=length, behind_m=5.0)
        assert [p.ids for p in paths] == [(11, 12), (11, 15)], length
        assert paths[0].centerline.length == pytest.approx(2 * (A + B))
    # 36.1 m needs 13
    assert lanelet_paths(lmap, point, 1.0, 36.1, behind_m=5.0)[0].ids == (11, 12, 13)


def _merge_map(tmp_path: Path) -> LaneletMap:
    """Lanelet 3 runs +x from x = 0 to 20 (y 0..4); two lanelets merge into its start:
    2 straight in +x from x = -20 (end heading (1, 0)), 1 slanted up from the lower left,
    boundaries (-10, -6) -> (0, 4) and (-6, -10) -> (0, 0), centerline (-8, -8) -> (0, 2),
    end heading (8, 10) / sqrt(164): its dot product with 3's start heading is 0.625."""
    nodes: dict[int, tuple[float, float]] = {
        1: (0, 0), 2: (20, 0), 3: (0, 4), 4: (20, 4), 5: (-20, 0), 6: (-20, 4),
        7: (-10, -6), 8: (-6, -10),
    }  # fmt: skip
    ways: dict[int, tuple[list[int], str]] = {
        101: ([3, 4], "line_thin"), 102: ([1, 2], "line_thin"),
        103: ([6, 3], "line_thin"), 104: ([5, 1], "line_thin"),
        105: ([7, 3], "line_thin"), 106: ([8, 1], "line_thin"),
    }  # fmt: skip
    lanelets: dict[int, tuple[int | None, int | None]] = {
        3: (101, 102),
        2: (103, 104),
        1: (105, 106),
    }
    return read_lanelet2(_write(tmp_path, _osm(nodes, ways, lanelets), "merge.osm"))


def test_at_a_merge_behind_the_predecessor_heading_the_same_way_is_taken(tmp_path: Path) -> None:
    lm = _merge_map(tmp_path)
    assert lm.predecessors(3) == (1, 2) and lm.successors(1) == lm.successors(2) == (3,)
    assert not any(ll.left_flipped or ll.right_flipped for ll in lm.lanelets.values())
    assert lm.lanelets[1].length == pytest.approx(np.hypot(8.0, 10.0))
    point = np.array([5.0, 2.0])  # on lanelet 3, 5 m from its start: 5 < 10 behind
    paths = lanelet_paths(lm, point, radius_m=1.0, length_m=10.0, behind_m=10.0)
    # heading dot products 1.0 (lanelet 2) and 0.625 (lanelet 1): lanelet 2 is taken
    assert [p.ids for p in paths] == [(2, 3)]
    assert paths[0].s == pytest.approx(25.0) and paths[0].start == 3
    assert paths[0].centerline.length == pytest.approx(40.0)


def test_a_chain_inside_a_longer_one_is_dropped(lmap: LaneletMap) -> None:
    # (10, 2) is where lanelet 1 ends and lanelet 2 starts: both are start lanelets. From 1,
    # 0 m ahead, the chain takes 2 (10 m >= 5): (1, 2); from 2 (10 m ahead) it is (2,) alone,
    # with nothing behind (behind_m 0), a contiguous run of (1, 2), so it is dropped
    paths = lanelet_paths(lmap, np.array([10.0, 2.0]), radius_m=1.0, length_m=5.0, behind_m=0.0)
    assert [p.ids for p in paths] == [(1, 2)]
    assert paths[0].start == 1 and paths[0].s == pytest.approx(10.0)
    # the same point as a batch, and a point inside lanelet 2 alone keeps (2,)
    many = lanelet_paths_many(lmap, np.array([[10.0, 2.0], [15.0, 2.0]]), 1.0, 5.0, behind_m=0.0)
    assert [[p.ids for p in ps] for ps in many] == [[(1, 2)], [(2,)]]
