"""The INTERACTION challenge's metrics (sammp_ext.metrics.interaction) on hand-worked cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sammp_ext.errors import DataError
from sammp_ext.metrics.horizons import horizon_steps
from sammp_ext.metrics.interaction import (
    heading_and_speed,
    joint_metrics,
    joint_min_ade,
    joint_min_fde,
    joint_scene_miss,
    longitudinal_threshold,
    marginal_metrics,
    marginal_miss,
    min_ade,
    min_fde,
    min_joint_miss_rate,
    miss,
    speed_from_velocity,
)


def _offsets(truth: np.ndarray, errors: np.ndarray) -> np.ndarray:
    """Predictions ``truth + (e, 0)``: ``errors (..., K, T)`` [m] are the displacements."""
    pred = np.repeat(truth[..., None, :, :], errors.shape[-2], axis=-3).copy()
    pred[..., 0] += errors
    return pred


# ---------------------------------------------------------------------------------------------
# marginal minADE / minFDE


def _two_agents() -> tuple[np.ndarray, np.ndarray]:
    truth = np.array([[[0.0, 1.0], [0.0, 2.0], [0.0, 3.0]]] * 2)  # (A=2, T=3, 2), along +y
    pred = np.repeat(truth[:, None], 2, axis=1).copy()  # (A, K=2, T, 2)
    # agent 0: mode 0 exact then 3 m off at the end (ADE 1, FDE 3); mode 1 off by (0.9, 1.2),
    # 1.5 m, at every step (ADE 1.5, FDE 1.5): the best ADE and the best FDE are other modes
    pred[0, 0, 2] += [3.0, 0.0]
    pred[0, 1] += [0.9, 1.2]
    # agent 1: mode 0 2 m off everywhere, mode 1 (0.6, 0.8) = 1 m off: the second is the best
    pred[1, 0] += [2.0, 0.0]
    pred[1, 1] += [0.6, -0.8]
    return pred, truth


def test_marginal_best_of_modes_by_hand() -> None:
    pred, truth = _two_agents()
    np.testing.assert_allclose(min_ade(pred, truth), [1.0, 1.0])
    np.testing.assert_allclose(min_fde(pred, truth), [1.5, 1.0])
    # at step 1: agent 0's mode 0 is exact so far
    np.testing.assert_allclose(min_ade(pred, truth, step=1), [0.0, 1.0])
    np.testing.assert_allclose(min_fde(pred, truth, step=1), [0.0, 1.0])
    np.testing.assert_allclose(min_fde(pred, truth, step=-1), [1.5, 1.0])


def test_marginal_masks() -> None:
    pred, truth = _two_agents()
    pred = np.concatenate([pred, pred[:1]])  # agent 2: like agent 0, but never observed
    truth = np.concatenate([truth, np.full((1, 3, 2), np.nan)])
    mask = np.array([[True, False, True], [True, True, False], [False, False, False]])
    truth[0, 1] = np.nan  # a missing step's value is never read
    # agent 0 averages steps 0 and 2: mode 0 (0 + 3) / 2, mode 1 1.5; agent 1 lacks step 2
    np.testing.assert_allclose(min_ade(pred, truth, mask), [1.5, np.nan, np.nan])
    np.testing.assert_allclose(min_fde(pred, truth, mask), [1.5, np.nan, np.nan])
    np.testing.assert_allclose(min_ade(pred, truth, mask, step=1), [np.nan, 1.0, np.nan])
    np.testing.assert_allclose(min_ade(pred, truth, mask, step=0), [0.0, 1.0, np.nan])


# ---------------------------------------------------------------------------------------------
# joint minADE / minFDE


def _joint_scenes() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    truth = np.zeros((2, 3, 2, 2))  # (S=2, A=3, T=2, 2)
    truth[..., 1] = [1.0, 2.0]
    errors = np.zeros((2, 3, 3, 2))  # (S, A, K=3, T) displacements
    # scene 0: agent a's best mode is 0, agent b's is 1; mode 2 is the compromise
    errors[0, 0] = [[0.0, 0.0], [3.0, 3.0], [0.5, 1.5]]  # a: ADE 0, 3, 1; FDE 0, 3, 1.5
    errors[0, 1] = [[4.0, 4.0], [0.5, 0.5], [1.5, 1.5]]  # b: ADE 4, 0.5, 1.5 (FDE the same)
    errors[0, 2] = 10.0  # c: masked out; were it counted, the scene would change
    errors[1] = 7.0  # scene 1: no scored agent
    agent_mask = np.array([[True, True, False], [False, False, False]])
    truth[0, 2] = np.nan
    return _offsets(truth, errors), truth, agent_mask


def test_joint_best_is_a_compromise_by_hand() -> None:
    pred, truth, agent_mask = _joint_scenes()
    # per mode, mean over a and b: ADE (0 + 4) / 2, (3 + 0.5) / 2, (1 + 1.5) / 2 = 2, 1.75, 1.25
    np.testing.assert_allclose(joint_min_ade(pred, truth, agent_mask), [1.25, np.nan])
    # FDE: 2, 1.75, (1.5 + 1.5) / 2 = 1.5; at step 0: 2, 1.75, (0.5 + 1.5) / 2 = 1
    np.testing.assert_allclose(joint_min_fde(pred, truth, agent_mask), [1.5, np.nan])
    np.testing.assert_allclose(joint_min_fde(pred, truth, agent_mask, step=0), [1.0, np.nan])
    # the marginal minima are lower: each agent picks its own mode
    np.testing.assert_allclose(min_ade(pred[0, :2], truth[0, :2]), [0.0, 0.5])


def test_joint_step_mask_drops_an_agent_at_that_horizon() -> None:
    pred, truth, agent_mask = _joint_scenes()
    mask = np.ones((2, 3, 2), dtype=bool)
    mask[0, 1, 1] = False  # b has no truth at step 1: only a is scored there
    truth[0, 1, 1] = np.nan
    np.testing.assert_allclose(joint_min_fde(pred, truth, agent_mask, mask), [0.0, np.nan])
    np.testing.assert_allclose(joint_min_fde(pred, truth, agent_mask, mask, step=0), [1.0, np.nan])


# ---------------------------------------------------------------------------------------------
# the miss definition


def test_longitudinal_threshold_interpolates() -> None:
    speeds = [0.0, 1.39, 1.4, 3.8, 6.2, 11.0, 20.0]
    np.testing.assert_allclose(longitudinal_threshold(speeds), [1, 1, 1, 1.25, 1.5, 2, 2])


def test_miss_in_the_truth_heading_frame() -> None:
    truth = np.array([5.0, 5.0])
    up = math.pi / 2  # heading along +y; at 6.2 m/s the longitudinal threshold is 1.5 m
    assert not miss(truth + np.array([0.0, 1.2]), truth, up, 6.2)  # 1.2 m along: longitudinal
    assert miss(truth + np.array([1.2, 0.0]), truth, up, 6.2)  # 1.2 m across: lateral miss
    assert miss(truth + np.array([0.0, 1.6]), truth, up, 6.2)  # longitudinal miss
    assert not miss(truth + np.array([0.0, -1.2]), truth, -up, 6.2)
    assert miss(truth + np.array([0.0, 1.2]), truth, up, 0.0)  # standing: 1 m longitudinally
    # 30 degrees: error = lon * forward + lat * left
    h = math.radians(30.0)
    forward, left = np.array([math.cos(h), math.sin(h)]), np.array([-math.sin(h), math.cos(h)])
    assert not miss(truth + 1.4 * forward + 0.9 * left, truth, h, 6.2)
    assert miss(truth + 1.4 * forward - 1.1 * left, truth, h, 6.2)
    assert miss(truth + 1.6 * forward + 0.5 * left, truth, h, 6.2)
    # on the thresholds exactly (heading 0, no rounding): not a miss
    assert not miss([0.0, 1.0], [0.0, 0.0], 0.0, 0.0)
    assert not miss([2.0, 0.0], [0.0, 0.0], 0.0, 20.0)
    # broadcast, and NaN counts as a miss
    out = miss([[0.0, 0.5], [0.0, np.nan]], [0.0, 0.0], 0.0, 0.0)
    np.testing.assert_array_equal(out, [False, True])


def test_marginal_miss_needs_every_mode_to_miss() -> None:
    truth = np.zeros((3, 1, 2))  # (A=3, T=1, 2)
    pred = np.zeros((3, 2, 1, 2))
    pred[0, 0, 0] = [0.0, 1.5]  # agent 0: mode 0 misses laterally (heading 0), mode 1 exact
    pred[1, :, 0] = [[0.0, 1.5], [3.0, 0.0]]  # agent 1: both miss
    heading, speed = np.zeros((3, 1)), np.full((3, 1), 20.0)
    mask = np.array([[True], [True], [False]])
    heading[2] = np.nan  # not scored, so not read
    out = marginal_miss(pred, truth, heading, speed, mask)
    np.testing.assert_array_equal(out, [0.0, 1.0, np.nan])
    # heading and speed may also be given at the scored step only
    np.testing.assert_array_equal(marginal_miss(pred, truth, heading[:, 0], speed[:, 0], mask), out)


def test_joint_miss_rate_by_hand() -> None:
    truth = np.zeros((2, 3, 1, 2))  # (S=2, A=3, T=1, 2)
    pred = np.zeros((2, 3, 2, 1, 2))  # K=2
    lateral = [0.0, 1.5]  # heading 0: a 1.5 m error along y is a lateral miss
    pred[0, 0, 0, 0] = lateral  # scene 0, mode 0: a misses, b does not
    pred[0, 1, 1, 0] = lateral  # scene 0, mode 1: b misses, a does not
    pred[0, 2, :, 0] = lateral  # c, masked, misses in both modes
    pred[1, 0, 0, 0] = lateral  # scene 1: mode 1 hits both agents
    heading, speed = np.zeros((2, 3, 1)), np.zeros((2, 3, 1))
    agent_mask = np.array([[True, True, False], [True, True, False]])
    rate = min_joint_miss_rate(pred, truth, heading, speed, agent_mask)
    np.testing.assert_allclose(rate, [0.5, 0.0])  # min over modes of 1/2, 1/2; of 1/2, 0
    scene = joint_scene_miss(pred, truth, heading, speed, agent_mask)
    np.testing.assert_array_equal(scene, [1.0, 0.0])
    # marginally nobody in scene 0 is missed: each agent has a mode that hits
    np.testing.assert_array_equal(
        marginal_miss(pred[0, :2], truth[0, :2], heading[0, :2], speed[0, :2]), [0.0, 0.0]
    )
    empty = min_joint_miss_rate(pred, truth, heading, speed, np.zeros((2, 3), dtype=bool))
    assert np.isnan(empty).all()


# ---------------------------------------------------------------------------------------------
# heading and speed of the truth


def test_heading_and_speed_by_backward_differences() -> None:
    positions = np.array([[0.0, 1.0], [0.0, 2.0], [-1.0, 2.0]])
    heading, speed = heading_and_speed(positions, 0.5, current=np.array([0.0, 0.0]))
    np.testing.assert_allclose(heading, [math.pi / 2, math.pi / 2, math.pi])
    np.testing.assert_allclose(speed, [2.0, 2.0, 2.0])
    heading, speed = heading_and_speed(positions, 0.5)  # no current position: step 0 unknown
    assert np.isnan(heading[0]) and np.isnan(speed[0])
    heading, speed = heading_and_speed(positions, 0.5, current=[0.0, 0.0], mask=[True, False, True])
    np.testing.assert_allclose(speed, [2.0, np.nan, np.nan])  # step 2's previous one is missing
    np.testing.assert_allclose(speed_from_velocity([[3.0, 4.0], [0.0, -2.0]]), [5.0, 2.0])


def test_the_miss_uses_the_truth_heading_not_the_prediction() -> None:
    # truth along +y at 12 m/s (10 Hz); the prediction ends 1.5 m ahead, moving along +x
    truth = np.array([[[0.0, 8.8], [0.0, 10.0]]])  # (A=1, T=2, 2)
    pred = np.array([[[[-1.2, 11.5], [0.0, 11.5]]]])  # (A, K=1, T, 2)
    current = np.array([[0.0, 7.6]])
    out = marginal_metrics(pred, truth, steps=[1], dt=0.1, current=current)
    # along the truth's heading the 1.5 m error is longitudinal (threshold 2 m): no miss; along
    # the prediction's it would be lateral (a miss)
    np.testing.assert_allclose(out["mr"], [0.0])
    given = marginal_metrics(
        pred, truth, steps=[1], truth_heading=[math.pi / 2], truth_speed=[12.0]
    )
    np.testing.assert_allclose(given["mr"], [0.0])
    assert marginal_miss(pred, truth, [0.0], [12.0])[0] == 1.0  # the prediction's heading: miss
    assert marginal_miss(pred, truth, [math.pi / 2], [0.0])[0] == 1.0  # standing speed: miss


# ---------------------------------------------------------------------------------------------
# several horizons


def test_marginal_metrics_at_1_2_3_seconds() -> None:
    steps = horizon_steps((1.0, 2.0, 3.0), 10.0)
    assert steps == (9, 19, 29)
    t = np.arange(30) + 1.0
    truth = np.zeros((3, 30, 2))
    truth[..., 1] = 1.0 * t  # 10 m/s along +y: longitudinal threshold 1 + 8.6 / 9.6 = 1.896
    errors = np.zeros((3, 2, 30))
    errors[0, 0] = 0.1 * t  # agent 0 mode 0: 1, 2, 3 m along the road
    errors[0, 1] = 0.04 * t  # mode 1: 0.4, 0.8, 1.2 m across it
    pred = np.repeat(truth[:, None], 2, axis=1).copy()
    pred[:, 0, :, 1] += errors[:, 0]
    pred[:, 1, :, 0] += errors[:, 1]
    mask = np.ones((3, 30), dtype=bool)
    mask[1, 20:] = False  # agent 1 (exact) has no truth after 2 s; agent 2 none at all
    mask[2] = False
    heading, speed = np.full((3, 30), math.pi / 2), np.full((3, 30), 10.0)
    out = marginal_metrics(pred, truth, mask, steps=steps, truth_heading=heading, truth_speed=speed)
    # agent 0's ADE to step k: mode 1, 0.02 (k + 2): 0.22, 0.42, 0.62; agent 1: 0
    np.testing.assert_allclose(out["min_ade"], [0.11, 0.21, 0.62])
    np.testing.assert_allclose(out["min_fde"], [0.2, 0.4, 1.2])
    # at 3 s mode 0 misses longitudinally (3 > 1.896) and mode 1 laterally (1.2 > 1)
    np.testing.assert_allclose(out["mr"], [0.0, 0.0, 1.0])
    np.testing.assert_allclose(out["count"], [2, 2, 1])
    derived = marginal_metrics(pred, truth, mask, steps=steps, dt=0.1, current=np.zeros((3, 2)))
    for name in out:
        np.testing.assert_allclose(derived[name], out[name])


def test_joint_metrics_summary() -> None:
    pred, truth, agent_mask = _joint_scenes()
    # heading along +x, standing: every error is longitudinal, threshold 1 m
    heading, speed = np.zeros((2, 3, 2)), np.zeros((2, 3, 2))
    out = joint_metrics(
        pred, truth, agent_mask, steps=[0, 1], truth_heading=heading, truth_speed=speed
    )
    np.testing.assert_allclose(out["min_joint_ade"], [1.0, 1.25])  # scene 1 has no agent
    np.testing.assert_allclose(out["min_joint_fde"], [1.0, 1.5])
    # step 0, modes 0, 1, 2: b (4 m), a (3 m), b (1.5 m) miss: 1/2 each; step 1: b, a, both
    np.testing.assert_allclose(out["min_joint_mr"], [0.5, 0.5])
    np.testing.assert_allclose(out["scene_mr"], [1.0, 1.0])
    np.testing.assert_allclose(out["count"], [1, 1])
    # marginally, each agent has a mode that hits at both steps
    marginal = marginal_metrics(
        pred[0, :2],
        truth[0, :2],
        steps=[0, 1],
        truth_heading=heading[0, :2],
        truth_speed=speed[0, :2],
    )
    np.testing.assert_allclose(marginal["mr"], [0.0, 0.0])


def test_scene_mr_counts_a_scene_with_one_of_three_agents_missed() -> None:
    # one scene, three scored agents, K = 2, one step; heading 0, standing: thresholds 1 m.
    # Mode 0 hits a and b and misses c (3 m); mode 1 misses all three (3 m each). The best
    # mode misses 1 of 3 agents: min joint MR 1/3, and the scene counts as missed (1/3 > 0)
    truth = np.zeros((1, 3, 1, 2))
    pred = np.zeros((1, 3, 2, 1, 2))
    pred[0, 2, 0, 0, 0] = 3.0
    pred[0, :, 1, 0, 0] = 3.0
    heading, speed = np.zeros((1, 3, 1)), np.zeros((1, 3, 1))
    agent_mask = np.ones((1, 3), dtype=bool)
    out = joint_metrics(
        pred, truth, agent_mask, steps=[0], truth_heading=heading, truth_speed=speed
    )
    np.testing.assert_allclose(out["min_joint_mr"], [1.0 / 3.0])
    np.testing.assert_allclose(out["scene_mr"], [1.0])
    np.testing.assert_allclose(out["count"], [1.0])
    np.testing.assert_array_equal(joint_scene_miss(pred, truth, heading, speed, agent_mask), [1.0])
    # with c exact in mode 0 too, nobody is missed in the best mode: scene MR 0
    pred[0, 2, 0, 0, 0] = 0.0
    out = joint_metrics(
        pred, truth, agent_mask, steps=[0], truth_heading=heading, truth_speed=speed
    )
    np.testing.assert_allclose(out["min_joint_mr"], [0.0])
    np.testing.assert_allclose(out["scene_mr"], [0.0])


# ---------------------------------------------------------------------------------------------
# bad input


def test_bad_input_is_a_data_error() -> None:
    pred, truth = _two_agents()
    with pytest.raises(DataError, match="truth"):
        min_ade(pred, truth[:, :2])
    with pytest.raises(DataError, match="mask"):
        min_ade(pred, truth, np.ones((2, 2), dtype=bool))
    with pytest.raises(DataError, match="step"):
        min_fde(pred, truth, step=3)
    bad = pred.copy()
    bad[0, 1, 2, 0] = np.nan
    with pytest.raises(DataError, match="pred"):
        min_fde(bad, truth)
    with pytest.raises(DataError, match="agent_mask"):
        joint_min_ade(pred[None], truth[None], np.ones((1, 3), dtype=bool))
    with pytest.raises(DataError, match="truth_heading"):
        marginal_miss(pred, truth, [np.nan, 0.0], [0.0, 0.0])
    with pytest.raises(DataError, match="dt"):
        marginal_metrics(pred, truth, steps=[2])
