"""Pruning light components: hand-worked weights, and its effect on the chain baselines and
on OT tracking (a far, nearly weightless component stops making a trajectory)."""

from __future__ import annotations

import numpy as np

from sammp_ext.trajectories import TrackingParams, track_baseline, track_modes_batch
from sammp_ext.trajectories.mixture import prune_weights, validate_mixtures


def _straight(weights: list[float], lateral: list[float], t_len: int = 10) -> np.ndarray:
    """(1, T, M, 6): components at x = lateral[m], moving 5 m per step along y."""
    m = len(weights)
    t = np.arange(t_len)[:, None] * np.ones(m)
    x = np.tile(lateral, (t_len, 1))
    one = np.ones((t_len, m))
    return np.stack([x, 5.0 * t, 0.5 * one, 0.5 * one, 0 * one, np.tile(weights, (t_len, 1))], -1)[
        None
    ]


def test_prune_zeroes_light_components_and_renormalises() -> None:
    weights = np.array([[0.6, 0.395, 0.005], [0.4, 0.35, 0.25]])
    out = prune_weights(weights, 0.4)
    np.testing.assert_allclose(out[0], [1.0, 0.0, 0.0])
    np.testing.assert_allclose(out[1], [1.0, 0.0, 0.0])  # 0.4 itself is kept
    out = prune_weights(weights, 0.01)
    np.testing.assert_allclose(out[0], [0.6 / 0.995, 0.395 / 0.995, 0.0])
    np.testing.assert_allclose(out[1], [0.4, 0.35, 0.25])
    # a weight equal to the threshold is kept though it is not the heaviest
    np.testing.assert_allclose(prune_weights(np.array([0.25, 0.5, 0.25]), 0.25), [0.25, 0.5, 0.25])
    np.testing.assert_allclose(
        prune_weights(np.array([0.5, 0.25, 0.125, 0.125]), 0.25), [2 / 3, 1 / 3, 0.0, 0.0]
    )
    # every component below the threshold: the heaviest stays, alone
    np.testing.assert_allclose(prune_weights(weights, 0.9)[1], [1.0, 0.0, 0.0])
    # validated mixtures: the same weights, the means and covariances untouched
    mx = validate_mixtures(_straight([0.6, 0.395, 0.005], [0.0, 3.5, 7.0]))
    assert mx.pruned(0.0) is mx
    pruned = mx.pruned(0.01)
    np.testing.assert_allclose(pruned.weights[0, 0], [0.6 / 0.995, 0.395 / 0.995, 0.0])
    assert pruned.means is mx.means and pruned.covs is mx.covs


def test_pruned_chains_and_ot_drop_the_light_far_component() -> None:
    mix = _straight([0.55, 0.443, 0.007], [0.0, 3.5, 12.0])  # the third: off the road
    for method in ("index", "hungarian"):
        full = track_baseline(mix, method)
        pruned = track_baseline(mix, method, min_weight=0.01)
        assert len(full.probability) == 3 and len(pruned.probability) == 2
        np.testing.assert_allclose(pruned.probability, [0.55 / 0.993, 0.443 / 0.993])
        assert np.abs(pruned.positions[..., 0]).max() <= 3.5
    ot = track_modes_batch(mix, TrackingParams(min_weight=0.0), progress=False)
    ot_pruned = track_modes_batch(mix, progress=False)  # the default prunes below 0.02
    assert len(ot.probability) == 3 and len(ot_pruned.probability) == 2
    assert np.abs(ot_pruned.positions[..., 0]).max() < 3.6
    np.testing.assert_allclose(ot_pruned.probability.sum(), 1.0)
    assert TrackingParams().min_weight == 0.02
