"""The CV baseline is fitted on training scenes drawn at random over the whole split, the same
whatever the order of the recordings in the cache (issue: it used to take the cache's first
agents, the start of one recording)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sammp_ext.baselines.cv_kalman import fit_cv_kalman
from sammp_ext.config import LanesConfig, ScenesConfig
from sammp_ext.data.dataset import SceneDataset
from sammp_ext.data.prepare import prepare
from sammp_ext.evaluation import fit_baseline
from sammp_ext.evaluation.scoring import _scene_hashes
from tests.synthetic_tracks import driving


@pytest.fixture(scope="module")
def caches(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("cv-fit")
    # two roads whose traffic differs: a fit on one alone differs from a fit on both
    calm = driving("calm", vehicles=40, seconds=40.0, seed=1)
    noisy = driving("noisy", vehicles=40, seconds=40.0, seed=2, drop=0.1)
    scenes = ScenesConfig(sample_stride=5)
    out = []
    for name, recordings in (("ab", [calm, noisy]), ("ba", [noisy, calm])):
        prepare(recordings, root / name, scenes, LanesConfig(), sources=[], progress=False)
        out.append(root / name)
    return out[0], out[1]


@pytest.mark.slow
def test_the_fit_does_not_depend_on_the_cache_order(caches: tuple[Path, Path]) -> None:
    ab, ba = caches
    dataset = SceneDataset(ab, "train")
    total = int(dataset.__getitems__(np.arange(len(dataset))).agent_mask.sum())
    small = 600
    assert small < total / 2  # the draw matters
    a = fit_baseline(ab, max_samples=small, progress=False)
    b = fit_baseline(ba, max_samples=small, progress=False)
    np.testing.assert_allclose(a.q, b.q, rtol=1e-12)
    np.testing.assert_allclose(a.r, b.r, rtol=1e-12)
    # the whole split gives a fit close to the drawn one: the draw is representative. The
    # oracle of "close": the spread of fits on other uniform draws of `small` agents of the
    # split (numpy's generator, not the scene hashes); the drawn fit must lie within 4 of
    # their standard deviations of the whole split's (r along x: about 2% of it), plus 0.1%
    # for L-BFGS-B's own tolerance where a noise sits at its bound (q, and r along y)
    full = fit_baseline(ab, max_samples=total, progress=False)
    batch = dataset.__getitems__(np.arange(len(dataset)))
    real = batch.agent_mask.numpy()
    agents = [getattr(batch, k).numpy()[real] for k in ("hist", "hist_mask", "fut", "fut_mask")]
    dt = 1.0 / dataset.scenes_config.rate_hz
    draws = [fit_cv_kalman(*agents, dt=dt, max_samples=small, seed=10 + k) for k in range(6)]
    for name in ("q", "r"):
        spread = np.std([getattr(d, name) for d in draws], axis=0, ddof=1)
        got, whole = np.array(getattr(a, name)), np.array(getattr(full, name))
        assert np.all(np.abs(got - whole) <= 4 * spread + 1e-3 * whole), (name, got, whole)
    assert np.std([d.r[0] for d in draws], ddof=1) < 0.05 * full.r[0]  # the bound is tight
    # the truth: both roads' lateral positions carry N(0, 0.2 m) noise (synthetic_tracks),
    # so r along x is 0.04 m^2; the fit finds it within 5% (the draws' spread is about 2%)
    assert a.r[0] == pytest.approx(0.2**2, rel=0.05)
    assert full.r[0] == pytest.approx(0.2**2, rel=0.05)


def test_the_draw_covers_both_recordings_uniformly(caches: tuple[Path, Path]) -> None:
    dataset = SceneDataset(caches[0], "train")
    order = np.argsort(_scene_hashes(dataset), kind="stable")
    first = dataset.recording[order[: len(order) // 4]]
    shares = np.bincount(first, minlength=2) / len(first)
    expected = np.bincount(dataset.recording, minlength=2) / len(dataset)
    np.testing.assert_allclose(shares, expected, atol=0.1)
    # in cache order, the first quarter is one recording only
    assert len(np.unique(dataset.recording[: len(order) // 4])) == 1
