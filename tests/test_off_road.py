"""Off-road points and mass against hand-worked cases on a straight and a bent centerline."""

from __future__ import annotations

import numpy as np

from sammp_ext.metrics.off_road import off_road_mass, off_road_points


def test_points_against_a_bent_lane_by_hand() -> None:
    # one lane: (0, 0) -> (0, 10) -> (10, 20), a 45 degree bend; a padding lane and point
    lanes = np.zeros((1, 2, 4, 2))
    lanes[0, 0, :3] = [[0, 0], [0, 10], [10, 20]]
    lane_mask = np.zeros((1, 2, 4), dtype=bool)
    lane_mask[0, 0, :3] = True
    points = np.array(
        [
            [[1.0, 5.0], [2.0, 5.0], [0.0, -1.5], [5.0 + 1.0, 15.0 - 1.0]],
            [[5.0 - 1.5, 15.0 + 1.5], [0.0, 12.0], [12.0, 22.0], [0.0, 30.0]],
        ]
    )  # (K=2, T=4, 2)
    off = off_road_points(points, np.array([0, 0]), lanes, lane_mask, half_width_m=1.75)
    # distances: 1, 2, 1.5 (before the start), sqrt 2; 1.5 sqrt 2 = 2.12, 1.41 (to the bend's
    # second segment: (0, 12) is 2 / sqrt 2 from it), 2 sqrt 2 (past the end), 20 (beyond)
    expected = [[False, True, False, False], [True, False, True, True]]
    np.testing.assert_array_equal(off, expected)


def test_an_agent_without_lanes_is_off_the_road_and_mass_is_weighted() -> None:
    lanes = np.zeros((2, 1, 2, 2))
    lanes[0, 0] = [[0, 0], [0, 100]]
    lane_mask = np.array([[[True, True]], [[False, False]]])
    points = np.array([[[0.0, 1.0], [0.0, 2.0]], [[5.0, 1.0], [0.0, 2.0]], [[0.0, 1.0], [0, 1]]])
    agent = np.array([0, 0, 1])
    off = off_road_points(points, agent, lanes, lane_mask, 1.75)
    np.testing.assert_array_equal(off, [[False, False], [True, False], [True, True]])
    mass = off_road_mass(off, np.array([0.8, 0.2, 1.0]), agent, 3)
    # agent 0: 0.8 * 0 + 0.2 * 0.5 over 1.0; agent 1: all off; agent 2: no trajectory
    np.testing.assert_allclose(mass[:2], [0.1, 1.0])
    assert np.isnan(mass[2])


def test_a_point_at_exactly_half_a_width_is_on_the_road() -> None:
    """Off the road means farther than ``half_width_m``: a point at exactly 1.5 m from a
    straight lane (1.5**2 is exact in binary) is on it, one a micrometre farther is off."""
    lanes = np.array([[[[0.0, 0.0], [10.0, 0.0]]]])  # (N=1, L=1, P=2, 2)
    lane_mask = np.ones((1, 1, 2), dtype=bool)
    points = np.array([[[5.0, 1.5], [5.0, -1.5], [5.0, 1.500001], [11.5, 0.0]]])
    off = off_road_points(points, np.array([0]), lanes, lane_mask, half_width_m=1.5)
    np.testing.assert_array_equal(off, [[False, False, True, False]])  # (11.5, 0): 1.5 past the end
