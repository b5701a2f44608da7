"""Projection (s, d) on a centerline, nearest centerline and lateral bands, against shapely
brute force and hand-worked cases."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
import shapely

from lanes import Centerline, lateral_bands, nearest_centerline
from lanes.segments import SegmentSet


def _arc(radius: float, start: float, stop: float, n: int, centre=(0.0, 0.0)) -> np.ndarray:
    a = np.linspace(start, stop, n)
    return np.c_[centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)]


def _random_lanes(rng: np.random.Generator, n: int, wiggly: bool) -> list[Centerline]:
    out = []
    for k in range(n):
        m = int(rng.integers(3, 40))
        if wiggly:  # sharp random zigzags
            pts = np.cumsum(rng.normal(0, 8, (m, 2)), axis=0) + rng.uniform(-30, 30, 2)
        else:  # smooth road-like curves
            t = np.linspace(0, 300, m * 10)
            pts = np.c_[4 * k + 6 * np.sin(t / rng.uniform(40, 120) + k), t]
        out.append(Centerline.from_points(f"l{k}", pts, k))
    return out


def test_project_straight_line_hand_worked() -> None:
    c = Centerline.from_points("a", np.array([[0.0, 0.0], [4.0, 0.0], [10.0, 0.0]]))
    pts = np.array([[3.0, 2.0], [7.0, -1.5], [-3.0, 2.0], [14.0, -1.0], [10.0, 0.0]])
    s, d = c.project(pts)
    np.testing.assert_allclose(s, [3.0, 7.0, -3.0, 14.0, 10.0], atol=1e-12)
    np.testing.assert_allclose(d, [2.0, -1.5, 2.0, -1.0, 0.0], atol=1e-12)


def test_project_corner_hand_worked() -> None:
    # east 10 m, then north 10 m: the left turn's outer side is to the right
    c = Centerline.from_points("l", np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]))
    s, d = c.project(np.array([[12.0, -2.0], [8.0, 1.0], [9.0, 2.0], [11.0, 5.0]]))
    np.testing.assert_allclose(s, [10.0, 8.0, 12.0, 15.0], atol=1e-12)
    np.testing.assert_allclose(d, [-math.sqrt(8), 1.0, 1.0, -1.0], atol=1e-12)


@pytest.mark.slow
def test_project_circle_arc_exact_positions() -> None:
    # counter-clockwise arc, radius 50: left of travel is towards the centre
    radius = 50.0
    c = Centerline.from_points("arc", _arc(radius, 0.0, math.pi, 3000))
    rng = np.random.default_rng(0)
    angle = rng.uniform(0.05, math.pi - 0.05, 5000)
    r = rng.uniform(47, 53, 5000)
    s, d = c.project(np.c_[r * np.cos(angle), r * np.sin(angle)])
    # a polyline's projection shifts s by up to |d| * (half the turn per vertex): 1.6 mm here
    np.testing.assert_allclose(s, radius * angle, atol=2e-3)
    np.testing.assert_allclose(d, radius - r, atol=1e-4)


@pytest.mark.parametrize("wiggly", [False, True])
def test_project_matches_shapely(wiggly: bool) -> None:
    rng = np.random.default_rng(7 + wiggly)
    (c,) = _random_lanes(rng, 1, wiggly)
    lo, hi = c.points.min(0) - 20, c.points.max(0) + 20
    pts = rng.uniform(lo, hi, (3000, 2))
    s, d = c.project(pts)
    geoms = shapely.points(pts)
    dist = shapely.distance(c.line, geoms)
    inside = (s > 1e-9) & (s < c.length - 1e-9)
    assert inside.mean() > 0.5
    # exact but for the 1 um vertex simplification
    np.testing.assert_allclose(np.abs(d[inside]), dist[inside], atol=2e-6)
    # equal distances can sit at different s (equidistant branches): compare the points
    foot = shapely.get_coordinates(shapely.line_interpolate_point(c.line, s[inside]))
    np.testing.assert_allclose(np.hypot(*(foot - pts[inside]).T), dist[inside], atol=1e-6)


def test_project_nonfinite() -> None:
    c = Centerline.from_points("a", np.array([[0.0, 0.0], [1.0, 0.0]]))
    s, d = c.project(np.array([[np.nan, 0.0], [0.5, 1.0]]))
    assert np.isnan(s[0]) and np.isnan(d[0])
    assert (s[1], d[1]) == pytest.approx((0.5, 1.0))


@pytest.mark.slow
@pytest.mark.parametrize("wiggly", [False, True])
def test_nearest_centerline_matches_shapely(wiggly: bool) -> None:
    rng = np.random.default_rng(11 + wiggly)
    lanes = _random_lanes(rng, 6, wiggly)
    allpts = np.concatenate([c.points for c in lanes])
    lo, hi = allpts.min(0), allpts.max(0)
    span = hi - lo
    # near the lanes, across the box, and far outside it (brute-force fallback)
    pts = np.concatenate(
        [
            allpts[rng.integers(0, len(allpts), 2000)] + rng.normal(0, 1.5, (2000, 2)),
            rng.uniform(lo - 10, hi + 10, (2000, 2)),
            rng.uniform(lo - 5 * span, hi + 5 * span, (300, 2)),
        ]
    )
    index, dist = nearest_centerline(pts, lanes)
    brute = shapely.distance(
        np.array([c.line for c in lanes])[None, :], shapely.points(pts)[:, None]
    )
    np.testing.assert_allclose(dist, brute.min(axis=1), rtol=1e-12, atol=2e-6)
    ordered = np.sort(brute, axis=1)
    clear = ordered[:, 1] - ordered[:, 0] > 1e-5
    np.testing.assert_array_equal(index[clear], brute.argmin(axis=1)[clear])


def test_nearest_centerline_nonfinite_and_empty() -> None:
    lanes = [Centerline.from_points("a", np.array([[0.0, 0.0], [1.0, 0.0]]))]
    index, dist = nearest_centerline(np.array([[np.inf, 0.0], [0.5, -2.0]]), lanes)
    assert index.tolist() == [-1, 0] and np.isnan(dist[0]) and dist[1] == pytest.approx(2.0)
    index, dist = nearest_centerline(np.zeros((0, 2)), lanes)
    assert index.shape == dist.shape == (0,)
    with pytest.raises(ValueError):
        nearest_centerline(np.zeros((1, 2)), [])


def test_segment_set_near_per_line() -> None:
    """``near`` lists each polyline within the distance once, with its own nearest distance."""
    rng = np.random.default_rng(5)
    lanes = _random_lanes(rng, 5, wiggly=True)
    segs = SegmentSet([c.points for c in lanes])
    pts = rng.uniform(-40, 40, (1500, 2))
    pi, seg, dd = segs.near(pts, 9.0)
    brute = shapely.distance(
        np.array([c.line for c in lanes])[None, :], shapely.points(pts)[:, None]
    )
    expect = np.argwhere(brute <= 9.0)
    got = np.c_[pi, segs.owner[seg]]
    assert sorted(map(tuple, got)) == sorted(map(tuple, expect))
    np.testing.assert_allclose(dd, brute[pi, segs.owner[seg]], atol=2e-6)
    # sorted by point, then distance
    assert np.all(np.diff(pi) >= 0)
    same = np.diff(pi) == 0
    assert np.all(np.diff(dd)[same] >= 0)


def test_lateral_bands() -> None:
    x = np.array([0.0, 3.69, 3.7, 7.5, -0.1, 11.2])
    np.testing.assert_array_equal(lateral_bands(x, 3.7), [1, 1, 2, 3, 0, 4])
    np.testing.assert_array_equal(lateral_bands(x, 3.7, x0=-0.2), [1, 2, 2, 3, 1, 4])
    assert lateral_bands(x, 3.7).dtype == np.int64
    with pytest.raises(ValueError):
        lateral_bands(np.array([np.nan]), 3.7)
    with pytest.raises(ValueError):
        lateral_bands(x, 0.0)


@pytest.mark.slow
def test_lanes_imports_without_torch() -> None:
    code = "import sys, lanes; assert 'torch' not in sys.modules, 'lanes imported torch'"
    subprocess.run([sys.executable, "-c", code], check=True)
