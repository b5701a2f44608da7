"""The CV Kalman filter grouped by observation pattern (issue 26, item 3: evaluation
throughput) gives the floats of the plain filter over agents, kept here as the oracle: its
forecasts, its fitting objective, the fit itself, and the CV scores of ``evaluate``; and the
fit on a cache is kept for the process, refitted when the cache changes."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import minimize

from sammp_ext.baselines import CVKalman, cv_kalman, fit_cv_kalman
from sammp_ext.config import LanesConfig, ScenesConfig
from sammp_ext.data.dataset import SceneDataset, iter_batches
from sammp_ext.data.prepare import prepare
from sammp_ext.evaluation import evaluate, fit_baseline, scoring
from sammp_ext.metrics import GROUPS, MetricAccumulator
from tests.synthetic_tracks import driving

# -- the oracle: the filter as it was, every step selected per agent (before 2026-12-22) ---


def _propagate(state: tuple[np.ndarray, ...], t: np.ndarray | float, q: np.ndarray) -> tuple:
    p, v, a, b, c = state
    return (
        p + v * t,
        v,
        a + 2 * b * t + c * t**2 + q * t**3 / 3,
        b + c * t + q * t**2 / 2,
        c + q * t,
    )


def _select(rows: np.ndarray, new: tuple, old: tuple) -> tuple:
    return tuple(np.where(rows[:, None], n, o) for n, o in zip(new, old, strict=True))


def plain_filter(
    z: np.ndarray, valid: np.ndarray, q: np.ndarray, r: np.ndarray, dt: float, v0_std: float
) -> tuple[np.ndarray, ...]:
    N, H, A = z.shape
    state = tuple(np.zeros((N, A)) for _ in range(5))
    z0 = np.zeros((N, A))
    tau = np.zeros((N, 1))
    seen = np.zeros(N, dtype=np.int64)
    for h in range(H):
        ok = valid[:, h]
        if h > 0:
            state = _select(seen >= 2, _propagate(state, dt, q), state)
            tau = tau + np.where(seen[:, None] == 1, dt, 0.0)
        zh = z[:, h]
        with np.errstate(divide="ignore", invalid="ignore"):
            p, v, a, b, c = state
            s = a + r
            innovation = zh - p
            updated = (
                p + a / s * innovation,
                v + b / s * innovation,
                a * r / s,
                b * r / s,
                c - b * b / s,
            )
            started = (zh, (zh - z0) / tau, r + 0 * zh, r / tau, 2 * r / tau**2 + q * tau / 3)
        state = _select((seen >= 2) & ok, updated, state)
        state = _select((seen == 1) & ok, started, state)
        z0 = np.where(((seen == 0) & ok)[:, None], zh, z0)
        seen = seen + (ok & (seen < 2))
    zeros = np.zeros_like(z0)
    single = _propagate((z0, zeros, r + zeros, zeros, v0_std**2 + zeros), tau, q)
    return _select(seen == 1, single, state)


def plain_predictive(
    state: tuple[np.ndarray, ...], q: np.ndarray, r: np.ndarray, dt: float, n_pred: int
) -> tuple[np.ndarray, np.ndarray]:
    t = (np.arange(n_pred) + 1.0)[None, :, None] * dt
    mean, _, var, _, _ = _propagate(tuple(x[:, None, :] for x in state), t, q)
    return mean, var + r


def plain_predict(model: CVKalman, hist: np.ndarray, mask: np.ndarray, n_pred: int) -> np.ndarray:
    q, r = np.asarray(model.q), np.asarray(model.r)
    state = plain_filter(hist.astype(np.float64), mask, q, r, model.dt, model.v0_std)
    mean, var = plain_predictive(state, q, r, model.dt, n_pred)
    out = np.empty((mean.shape[0], n_pred, 1, 6))
    out[:, :, 0, 0:2], out[:, :, 0, 2:4] = mean, np.sqrt(var)
    out[:, :, 0, 4], out[:, :, 0, 5] = 0.0, 1.0
    return out


def plain_axis_nll(log_qr, z, valid, fut, fut_mask, dt, v0_std) -> float:  # type: ignore[no-untyped-def]
    q, r = np.exp(log_qr[:1]), np.exp(log_qr[1:])
    mean, var = plain_predictive(plain_filter(z, valid, q, r, dt, v0_std), q, r, dt, fut.shape[1])
    nll = 0.5 * (np.log(2 * np.pi * var) + (fut - mean) ** 2 / var)
    return float(nll[fut_mask].mean())


def histories(rng: np.random.Generator, n: int, h: int) -> tuple[np.ndarray, np.ndarray]:
    """Tracks with every kind of history: whole, late entries, gaps, one point, none now."""
    hist = rng.normal(0.0, 30.0, (n, h, 2)) + np.cumsum(rng.normal(0, 2, (n, h, 2)), axis=1)
    kind = rng.integers(0, 4, n)
    mask = np.ones((n, h), bool)
    mask[kind == 1] = np.arange(h)[None] >= rng.integers(0, h, (kind == 1).sum())[:, None]
    mask[kind == 2] = rng.random(((kind == 2).sum(), h)) < 0.6
    one = np.flatnonzero(kind == 3)
    mask[one] = False
    mask[one, rng.integers(0, h, one.size)] = True
    mask[~mask.any(axis=1), -1] = True
    hist[~mask] = np.nan  # never read
    return hist, mask


# -- the tests ----------------------------------------------------------------------------


@pytest.mark.parametrize("block_min", [1, 8, 64, 10**9])  # blocks only ... selection only
def test_forecasts_are_the_floats_of_the_plain_filter(
    block_min: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(cv_kalman, "_BLOCK_MIN", block_min)
    rng = np.random.default_rng(0)
    noises = [((0.3, 1.2), (0.02, 0.05), 10.0), ((0.7, 2.0), (0.0, 0.1), 0.0)] * 2
    for h, (q, r, v0) in zip((1, 2, 5, 16), noises, strict=True):
        hist, mask = histories(rng, 700, h)
        model = CVKalman(q=q, r=r, v0_std=v0)
        got = model.predict(hist, mask, 12)
        np.testing.assert_array_equal(got, plain_predict(model, hist, mask, 12))


def test_the_fitting_objective_and_the_fit_are_those_of_the_plain_filter(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    rng = np.random.default_rng(1)
    N, H, T, dt = 3000, 10, 15, 0.1
    hist, mask = histories(rng, N, H)
    fut = rng.normal(0.0, 30.0, (N, T, 2))
    fut_mask = np.arange(T)[None] < rng.integers(1, T + 1, N)[:, None]
    fut = np.where(fut_mask[..., None], fut, 0.0)
    hist = np.where(mask[..., None], hist, 0.0)
    monkeypatch.setattr(cv_kalman, "_NLL_CHUNK", 700)  # chunks of the NLL, the last short
    for block_min in (1, 300, 10**9):
        patterns = cv_kalman._Patterns(mask, block_min)
        for axis in range(2):
            z = hist[..., axis : axis + 1]
            grouped = cv_kalman._Histories(z, patterns)
            for log_qr in ([0.0, np.log(0.01)], [-3.0, -9.0], [2.0, 1.0]):
                x = np.array(log_qr)
                got = cv_kalman._axis_nll(x, grouped, fut[..., axis], fut_mask, dt, 10.0)
                f, m = fut[..., axis : axis + 1], fut_mask[..., None]
                assert got == plain_axis_nll(x, z, mask, f, m, dt, 10.0)
    # the fit: the same L-BFGS-B run on the plain objective gives the same noise
    model = fit_cv_kalman(hist, mask, fut, fut_mask, dt=dt, max_samples=None)
    for axis in range(2):
        args = (hist[..., axis : axis + 1], mask, fut[..., axis : axis + 1], fut_mask[..., None])
        res = minimize(
            plain_axis_nll,
            x0=np.array([0.0, np.log(0.01)]),
            args=(*args, dt, 10.0),
            method="L-BFGS-B",
            bounds=[cv_kalman._LOG_Q_BOUNDS, cv_kalman._LOG_R_BOUNDS],
        )
        assert (model.q[axis], model.r[axis]) == (np.exp(res.x[0]), np.exp(res.x[1]))


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("cv-patterns") / "cache"
    road = driving("gappy", vehicles=40, seconds=30.0, seed=4, drop=0.1)
    prepare([road], out, ScenesConfig(sample_stride=5), LanesConfig(), sources=[], progress=False)
    return out


def test_evaluate_scores_the_cv_row_as_the_plain_filter_does(cache: Path) -> None:
    scoring._FITS.clear()
    result = evaluate(cache=cache, baseline=True, batch_size=16, progress=False)
    cv = fit_baseline(cache, progress=False)  # kept from the evaluation
    acc = MetricAccumulator()
    for batch in iter_batches(SceneDataset(cache, "test"), 16, progress=False):
        B, V, H, _ = batch.hist.shape
        T = batch.fut.shape[2]
        hist, mask = batch.hist.numpy().reshape(B * V, H, 2), batch.hist_mask.numpy()
        rows = batch.agent_mask.numpy().reshape(-1) & mask.reshape(B * V, H).any(axis=1)
        out = np.zeros((B * V, T, 1, 6))
        out[..., 2:4], out[..., 5] = 1.0, 1.0
        out[rows] = plain_predict(cv, hist[rows], mask.reshape(B * V, H)[rows], T)
        mixture = out.reshape(B, V, T, 1, 6).astype(np.float32)
        acc.update(mixture, batch.fut, batch.fut_mask, batch.agent_mask, batch.ego_index)
    for group in GROUPS:
        assert result.model("cv").group(group).values == acc.scores(group).values


def test_the_fit_is_kept_for_the_process_until_the_cache_changes(cache: Path) -> None:
    scoring._FITS.clear()
    first = fit_baseline(cache, progress=False)
    assert fit_baseline(cache, progress=False) is first
    other = fit_baseline(cache, max_samples=50, progress=False)  # other arguments: refitted
    assert other is not first and fit_baseline(cache, max_samples=50, progress=False) is other
    scenes = cache / "train" / "scenes.parquet"
    stat = scenes.stat()
    os.utime(scenes, ns=(stat.st_atime_ns, stat.st_mtime_ns + 10**9))  # a file rewritten
    again = fit_baseline(cache, progress=False)
    assert again is not first and (again.q, again.r) == (first.q, first.r)
