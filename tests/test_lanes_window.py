"""Lane windows: hand-worked straight lanes, a circular arc at known arc lengths, masks at the
lanes' ends, padding, and a shapely oracle on random lanes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from lanes import Centerline, LaneWindows


def _straight(name: str, x: float, y0: float = 0.0, y1: float = 200.0) -> Centerline:
    return Centerline.from_points(name, np.c_[np.full(5, x), np.linspace(y0, y1, 5)])


def test_straight_lane_hand_worked() -> None:
    lw = LaneWindows([_straight("a", 0.0)])
    pts, mask, idx = lw.windows(np.array([[1.0, 50.0]]), points=11, max_lanes=2)
    assert pts.shape == (1, 2, 11, 2) and pts.dtype == np.float32
    assert mask.shape == (1, 2, 11) and idx.shape == (1, 2) and idx.dtype == np.int64
    assert idx.tolist() == [[0, -1]]
    # s0 = 50; s = 20, 30, ..., 120; relative to the origin (1, 50): x = -1, y = s - 50
    np.testing.assert_allclose(pts[0, 0, :, 0], -1.0, atol=1e-5)
    np.testing.assert_allclose(pts[0, 0, :, 1], np.arange(-30.0, 71.0, 10.0), atol=1e-4)
    assert mask[0, 0].all()
    assert not mask[0, 1].any() and (pts[0, 1] == 0).all()


def test_masks_at_lane_ends() -> None:
    lw = LaneWindows([_straight("a", 0.0, 0.0, 100.0)])
    origins = np.array([[0.5, 10.0], [-0.5, 95.0], [0.0, -5.0]])
    pts, mask, idx = lw.windows(origins, points=11, max_lanes=1)
    # offsets -30, -20, ..., 70 from s0 = 10, 95, -5 (behind the start: the line extended)
    s = np.array([[10.0], [95.0], [-5.0]]) + np.arange(-30.0, 71.0, 10.0)
    np.testing.assert_array_equal(mask[:, 0], (s >= 0) & (s <= 100))
    np.testing.assert_allclose(
        pts[:, 0, :, 1], np.where(mask[:, 0], s - origins[:, 1:], 0.0), atol=1e-4
    )
    assert (pts[:, 0, :, 0][~mask[:, 0]] == 0).all()
    assert (idx[:, 0] == 0).all()


def test_nearest_first_distance_and_padding() -> None:
    lanes = [_straight("far", 40.0), _straight("b", 3.7), _straight("a", 0.0), _straight("c", 7.4)]
    lw = LaneWindows(lanes)
    origins = np.array([[1.0, 50.0], [6.0, 80.0], [500.0, 50.0], [np.nan, 0.0]])
    _, mask, idx = lw.windows(origins, max_lanes=4, max_distance_m=12.0)
    assert idx.tolist() == [[2, 1, 3, -1], [3, 1, 2, -1], [-1] * 4, [-1] * 4]
    assert (mask.any(axis=2) == (idx >= 0)).all()
    _, _, idx = lw.windows(origins, max_lanes=2, max_distance_m=12.0)
    assert idx.tolist() == [[2, 1], [3, 1], [-1, -1], [-1, -1]]
    _, _, idx = lw.windows(origins, max_lanes=3, max_distance_m=3.0)
    assert idx.tolist() == [[2, 1, -1], [3, 1, -1], [-1] * 3, [-1] * 3]
    assert lw.lane_counts(origins, 12.0).tolist() == [3, 3, 0, 0]
    assert lw.lane_counts(origins, 40.0).tolist() == [4, 4, 0, 0]


# tolerance: the resampling's chord error (spacing^2 / 8R: 1.25 mm at 1 m) plus the polyline's
# own projection shift for an origin 2 m off it (2 m x half the 0.03 deg turn per vertex)
@pytest.mark.parametrize("spacing, tol", [(1.0, 2e-3), (0.1, 6e-4)])
@pytest.mark.slow
def test_circular_arc_known_arc_lengths(spacing: float, tol: float) -> None:
    radius = 100.0
    a = np.linspace(0.0, math.pi, 6000)  # counter-clockwise, length 100 pi
    arc = Centerline.from_points("arc", radius * np.c_[np.cos(a), np.sin(a)])
    lw = LaneWindows([arc], spacing_m=spacing)
    theta0 = np.array([1.0, 0.1, 3.0])
    r0 = np.array([98.0, 101.0, 100.0])
    origins = np.c_[r0 * np.cos(theta0), r0 * np.sin(theta0)]
    pts, mask, _ = lw.windows(origins, behind_m=30.0, ahead_m=70.0, points=20, max_lanes=1)
    s = radius * theta0[:, None] + np.linspace(-30.0, 70.0, 20)
    expect = radius * np.stack([np.cos(s / radius), np.sin(s / radius)], axis=-1)
    inside = (s >= 0) & (s <= radius * math.pi)
    np.testing.assert_array_equal(mask[:, 0], inside)
    assert not inside[1].all() and not inside[2].all()  # both ends are exercised
    got = pts[:, 0].astype(np.float64) + origins[:, None, :]
    np.testing.assert_allclose(got[inside], expect[inside], atol=tol)


@pytest.mark.slow
def test_against_shapely_oracle() -> None:
    rng = np.random.default_rng(3)
    lanes = []
    for k in range(6):
        t = np.linspace(0.0, 400.0 + 50 * k, 60)
        lanes.append(Centerline.from_points(f"l{k}", np.c_[3.6 * k + 5 * np.sin(t / 90), t]))
    lw = LaneWindows(lanes, spacing_m=0.5)
    origins = np.c_[rng.uniform(-8, 30, 300), rng.uniform(-20, 520, 300)]
    offsets = np.linspace(-30.0, 70.0, 20)
    pts, mask, idx = lw.windows(origins, max_distance_m=10.0, max_lanes=4)
    lines = np.array([c.line for c in lanes])
    dist = shapely.distance(lines[None, :], shapely.points(origins)[:, None])
    for i, o in enumerate(origins):
        near = [j for j in np.argsort(dist[i], kind="stable") if dist[i, j] <= 10.0][:4]
        assert idx[i, : len(near)].tolist() == near
        assert (idx[i, len(near) :] == -1).all()
        for k, j in enumerate(near):
            s = shapely.line_locate_point(lines[j], shapely.Point(o)) + offsets
            inside = (s >= 0) & (s <= lanes[j].length)
            # past an end shapely clamps s; compare only windows from an interior projection
            if 0 < s[1] - offsets[1] < lanes[j].length:
                np.testing.assert_array_equal(mask[i, k], inside)
                want = shapely.get_coordinates(shapely.line_interpolate_point(lines[j], s[inside]))
                np.testing.assert_allclose(pts[i, k][inside], want - o, atol=2e-3)


def test_bad_arguments() -> None:
    lw = LaneWindows([_straight("a", 0.0)])
    o = np.zeros((1, 2))
    for kwargs in (
        {"points": 1},
        {"max_lanes": 0},
        {"behind_m": -1.0},
        {"behind_m": 0.0, "ahead_m": 0.0},
        {"max_distance_m": 0.0},
    ):
        with pytest.raises(ValueError):
            lw.windows(o, **kwargs)
    with pytest.raises(ValueError):
        LaneWindows([])
    with pytest.raises(ValueError):
        LaneWindows([_straight("a", 0.0)], spacing_m=0.0)
    pts, mask, idx = lw.windows(np.zeros((0, 2)))
    assert pts.shape == (0, 8, 20, 2) and mask.shape == (0, 8, 20) and idx.shape == (0, 8)


def test_translation_invariant_in_state_plane_coordinates() -> None:
    """Windows are relative to the origin: moving lanes and origins to NGSIM state-plane
    magnitudes (~1e6 m) must not change them beyond float32 rounding."""
    t = np.linspace(0.0, 500.0, 80)
    lanes = [np.c_[3.7 * k + 4 * np.sin(t / 70), t] for k in range(4)]
    rng = np.random.default_rng(9)
    origins = np.c_[rng.uniform(-2, 13, 200), rng.uniform(0, 500, 200)]
    shift = np.array([1.84e6, 6.5e5])
    near = LaneWindows([Centerline.from_points(f"l{k}", p) for k, p in enumerate(lanes)])
    far = LaneWindows([Centerline.from_points(f"l{k}", p + shift) for k, p in enumerate(lanes)])
    a, b = near.windows(origins), far.windows(origins + shift)
    np.testing.assert_array_equal(a[2], b[2])
    np.testing.assert_array_equal(a[1], b[1])
    np.testing.assert_allclose(a[0], b[0], atol=1e-4)


def test_distinct_windows_merge_routes_that_part_beyond_the_window() -> None:
    # Two routes share 100 m along +x, then one turns left; a third lane runs 3.5 m beside.
    shared = np.column_stack([np.linspace(0, 100, 101), np.zeros(101)])
    straight = Centerline.from_points("straight", np.vstack([shared, [[200.0, 0.0]]]))
    turn = Centerline.from_points("turn", np.vstack([shared, [[100.0, 100.0]]]))
    beside = Centerline.from_points("beside", [[0.0, 3.5], [200.0, 3.5]])
    windows = LaneWindows([straight, turn, beside])
    origin = np.array([[20.0, 0.0]])
    common = {"behind_m": 10.0, "points": 6, "max_distance_m": 5.0, "max_lanes": 3}
    _, _, every = windows.windows(origin, ahead_m=40.0, **common)
    assert sorted(every[0].tolist()) == [0, 1, 2]
    # within the window the two routes coincide: one token, the lane beside stays
    pts, mask, index = windows.windows(origin, ahead_m=40.0, distinct_m=0.1, **common)
    assert index[0].tolist() == [0, 2, -1]
    assert mask[0, 2].sum() == 0 and np.all(pts[0, 2] == 0)
    np.testing.assert_allclose(pts[0, 1, :, 1], 3.5, atol=1e-5)
    # a window reaching past the fork keeps both routes
    _, _, index = windows.windows(origin, ahead_m=120.0, distinct_m=0.1, **common)
    assert sorted(index[0].tolist()) == [0, 1, 2]


def test_distinct_windows_exactly_distinct_m_apart_are_one_token() -> None:
    # two lanes 0.5 m apart (exact in float32): every point of their windows is 0.5 m from
    # the other's, so they coincide at distinct_m = 0.5 (<=) and not at 0.49
    lw = LaneWindows([_straight("a", 0.0), _straight("b", 0.5)])
    origin = np.array([[0.0, 50.0]])
    common = {"points": 5, "max_lanes": 2, "max_distance_m": 2.0}
    pts, _, index = lw.windows(origin, **common)
    assert index[0].tolist() == [0, 1]
    np.testing.assert_array_equal(np.abs(pts[0, 1] - pts[0, 0]).max(-1), 0.5)
    assert lw.windows(origin, distinct_m=0.5, **common)[2][0].tolist() == [0, -1]
    assert lw.windows(origin, distinct_m=0.49, **common)[2][0].tolist() == [0, 1]


def test_windows_that_meet_at_the_probed_points_but_part_between_stay_two() -> None:
    # two zigzags, mirror images about x = 0: vertices every 5 m of arc (3, 4, 5 triangles),
    # on x = 0 at arc 10, 20, 30 and at x = +3 (a) / -3 (b) at arc 15 and 25. The origin (0, 48)
    # is the vertex at arc 20 of both; 5 points from -10 to +10 m land on the vertices: the
    # two windows share their ends and middle (the points compared first) and lie 6 m apart
    # at the other two, so they are two tokens
    ys = [30.0, 40.0, 44.0, 48.0, 52.0, 56.0, 66.0]
    zig = np.array([0.0, 0.0, 3.0, 0.0, 3.0, 0.0, 0.0])
    a = Centerline.from_points("a", np.c_[zig, ys])
    b = Centerline.from_points("b", np.c_[-zig, ys])
    assert a.length == pytest.approx(40.0) and b.length == pytest.approx(40.0)
    lw = LaneWindows([a, b])
    common = {"behind_m": 10.0, "ahead_m": 10.0, "points": 5, "max_lanes": 2}
    pts, mask, index = lw.windows(np.array([[0.0, 48.0]]), distinct_m=0.1, **common)
    assert sorted(index[0].tolist()) == [0, 1] and mask[0].all()
    want_a = np.c_[[0.0, 3.0, 0.0, 3.0, 0.0], [-8.0, -4.0, 0.0, 4.0, 8.0]]
    np.testing.assert_allclose(pts[0, index[0].tolist().index(0)], want_a, atol=1e-5)
    want_b = want_a * [-1.0, 1.0]
    np.testing.assert_allclose(pts[0, index[0].tolist().index(1)], want_b, atol=1e-5)
