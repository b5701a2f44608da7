"""The constant-velocity Kalman baseline against closed forms, least squares, kriging and
data simulated from its own model."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from sammp_ext.baselines import CVKalman, fit_cv_kalman
from sammp_ext.errors import DataError
from sammp_ext.metrics import MetricAccumulator

DT = 0.2


def simulate(
    rng: np.random.Generator, n: int, steps: int, q: tuple[float, float], r: tuple[float, float]
) -> np.ndarray:
    """Measured positions ``(n, steps, 2)`` of the exact discretised CV model."""
    out = np.empty((n, steps, 2))
    for axis in range(2):
        cov = q[axis] * np.array([[DT**3 / 3, DT**2 / 2], [DT**2 / 2, DT]])
        chol = np.linalg.cholesky(cov)
        p = rng.normal(0.0, 5.0, n)
        v = rng.normal([0.0, 15.0][axis], [0.5, 5.0][axis], n)
        for k in range(steps):
            out[:, k, axis] = p + rng.normal(0.0, math.sqrt(r[axis]), n)
            w = rng.standard_normal((n, 2)) @ chol.T
            p, v = p + v * DT + w[:, 0], v + w[:, 1]
    return out


def test_constant_velocity_is_forecast_exactly() -> None:
    H, T = 16, 25
    t = np.arange(H) * DT
    hist = np.stack([np.stack([1.0 - 0.3 * t, -20.0 + 17.0 * t], axis=-1)] * 3)
    mask = np.ones((3, H), dtype=bool)
    mask[1, :9] = False  # late appearance
    mask[2, [2, 5, 6, 14]] = False  # gaps, the current point too
    out = CVKalman(q=(0.2, 1.0), r=(0.01, 0.05)).predict(hist, mask, T)
    assert out.shape == (3, T, 1, 6)
    tf = t[-1] + DT * np.arange(1, T + 1)
    expected = np.stack([1.0 - 0.3 * tf, -20.0 + 17.0 * tf], axis=-1)
    for i in range(3):
        np.testing.assert_allclose(out[i, :, 0, :2], expected, atol=1e-9)
    assert np.all(np.diff(out[:, :, 0, 2:4], axis=1) > 0)  # uncertainty grows
    assert np.all(out[..., 4] == 0) and np.all(out[..., 5] == 1)
    # Fewer observations, larger uncertainty.
    assert np.all(out[1, :, 0, 2:4] > out[0, :, 0, 2:4])


def test_one_point_known_velocity_gives_q_t3_over_3() -> None:
    # No measurement noise, velocity prior 0 +- 0: the position variance at time t after
    # the only point is that of integrated white noise, q t^3 / 3.
    q = (0.7, 2.0)
    hist = np.zeros((1, 4, 2))
    mask = np.array([[False, True, False, False]])  # the point is 2 steps before now
    out = CVKalman(q=q, r=(0.0, 0.0), v0_std=0.0).predict(hist, mask, 5)
    t = 2 * DT + DT * np.arange(1, 6)
    for axis in range(2):
        np.testing.assert_allclose(out[0, :, 0, 2 + axis] ** 2, q[axis] * t**3 / 3, rtol=1e-12)
    # With a velocity prior std s: variance s^2 t^2 + q t^3 / 3.
    out = CVKalman(q=q, r=(0.0, 0.0), v0_std=3.0).predict(hist, mask, 5)
    np.testing.assert_allclose(out[0, :, 0, 2] ** 2, 9 * t**2 + q[0] * t**3 / 3, rtol=1e-12)


def test_two_exact_points_closed_form() -> None:
    # r = 0, points tau apart, flat velocity prior: after the second point the position is
    # exact and Var(v) = lim_{s->inf} [s^2 q tau^3/3 + q^2 tau^4/12] / [s^2 tau^2 + q tau^3/3]
    # = q tau / 3, so the forecast variance at t is (q tau / 3) t^2 + q t^3 / 3.
    q, tau = 1.3, 3 * DT
    hist = np.array([[[0.0, 0.0], [9.0, 9.0], [9.0, 9.0], [9.0, 9.0], [0.6, 3.0]]])
    mask = np.array([[False, True, False, False, True]])
    hist[0, 1] = [0.0, 0.0]
    out = CVKalman(q=(q, q), r=(0.0, 0.0)).predict(hist, mask, 4)
    t = DT * np.arange(1, 5)
    np.testing.assert_allclose(out[0, :, 0, 2] ** 2, q * tau / 3 * t**2 + q * t**3 / 3, rtol=1e-12)
    np.testing.assert_allclose(out[0, :, 0, 0], 0.6 + 0.6 / tau * t, rtol=1e-12)


def test_no_process_noise_is_least_squares() -> None:
    # q = 0: the positions lie on a line plus white noise of variance r, so the forecast
    # is the least-squares line's extrapolation, with variance r (x*' (X'X)^-1 x* + 1).
    rng = np.random.default_rng(0)
    H, T, r = 12, 6, 0.3
    hist = rng.normal(0.0, 2.0, (4, H, 2))
    mask = rng.random((4, H)) < 0.6
    mask[:, -3:-1] = True
    out = CVKalman(q=(0.0, 0.0), r=(r, r)).predict(hist, mask, T)
    times = np.arange(H) * DT
    t_fut = times[-1] + DT * np.arange(1, T + 1)
    for i in range(4):
        X = np.stack([np.ones(mask[i].sum()), times[mask[i]]], axis=1)
        Xf = np.stack([np.ones(T), t_fut], axis=1)
        beta, *_ = np.linalg.lstsq(X, hist[i, mask[i]], rcond=None)
        np.testing.assert_allclose(out[i, :, 0, :2], Xf @ beta, rtol=1e-9, atol=1e-9)
        var = r * (np.einsum("tj,jk,tk->t", Xf, np.linalg.inv(X.T @ X), Xf) + 1)
        np.testing.assert_allclose(out[i, :, 0, 2] ** 2, var, rtol=1e-9)
        np.testing.assert_allclose(out[i, :, 0, 3] ** 2, var, rtol=1e-9)


def test_general_case_is_universal_kriging() -> None:
    # The diffuse-prior Kalman filter is the best linear unbiased predictor for the model
    # p(t) = p0 + v0 t + X(t) + noise, X integrated white noise of density q:
    # Cov(X(s), X(t)) = q (s^2 t / 2 - s^3 / 6) for s <= t, (p0, v0) unknown.
    rng = np.random.default_rng(1)
    H, T, q, r = 16, 8, 0.9, 0.04
    hist = simulate(rng, 3, H, (q, q), (r, r))
    mask = rng.random((3, H)) < 0.7
    mask[:, :2] = [True, False]
    out = CVKalman(q=(q, q), r=(r, r)).predict(hist, mask, T)

    def k(s: np.ndarray, t: np.ndarray) -> np.ndarray:
        lo, hi = np.minimum(s, t), np.maximum(s, t)
        return q * (lo**2 * hi / 2 - lo**3 / 6)

    times = np.arange(H) * DT  # the first point (index 0) is observed: time origin
    t_fut = times[-1] + DT * np.arange(1, T + 1)
    for i in range(3):
        ti = times[mask[i]]
        C = k(ti[:, None], ti[None, :]) + r * np.eye(ti.size)
        c = k(ti[:, None], t_fut[None, :])  # (n, T)
        F, Ff = np.stack([np.ones_like(ti), ti], 1), np.stack([np.ones_like(t_fut), t_fut], 1)
        Ci = np.linalg.inv(C)
        A = np.linalg.inv(F.T @ Ci @ F)
        u = Ff - (F.T @ Ci @ c).T  # (T, 2)
        var = np.diag(k(t_fut[:, None], t_fut[None, :])) - np.einsum("nt,nm,mt->t", c, Ci, c)
        var = var + np.einsum("tj,jk,tk->t", u, A, u) + r
        for axis in range(2):
            z = hist[i, mask[i], axis]
            beta = A @ F.T @ Ci @ z
            mean = Ff @ beta + c.T @ Ci @ (z - F @ beta)
            np.testing.assert_allclose(out[i, :, 0, axis], mean, rtol=1e-8, atol=1e-8)
            np.testing.assert_allclose(out[i, :, 0, 2 + axis] ** 2, var, rtol=1e-8)


@pytest.mark.slow
def test_fit_recovers_the_noise_of_simulated_data() -> None:
    rng = np.random.default_rng(2)
    q, r = (0.3, 1.5), (0.02, 0.08)
    H, T = 16, 25
    track = simulate(rng, 6000, H + T, q, r)
    hist, fut = track[:, :H], track[:, H:]
    hist_mask = rng.random((6000, H)) < 0.9
    fut_mask = np.arange(T)[None] < rng.integers(1, T + 1, 6000)[:, None]  # short futures
    fut[~fut_mask] = np.nan
    model = fit_cv_kalman(hist, hist_mask, fut, fut_mask, dt=DT)
    np.testing.assert_allclose(model.q, q, rtol=0.15)
    np.testing.assert_allclose(model.r, r, rtol=0.1)


def test_batch_wrapper_and_metrics() -> None:
    rng = np.random.default_rng(3)
    q, r = (0.3, 1.5), (0.02, 0.08)
    B, V, H, T = 400, 4, 16, 25
    track = simulate(rng, B * V, H + T, q, r).reshape(B, V, H + T, 2)
    agent_mask = np.arange(V)[None] < rng.integers(1, V + 1, B)[:, None]
    hist_mask = (rng.random((B, V, H)) < 0.9) & agent_mask[..., None]
    hist_mask[:, 0, -1] = True  # the ego is observed now
    hist = np.where(hist_mask[..., None], track[:, :, :H], np.nan)
    batch = {
        "hist": torch.from_numpy(hist).float(),
        "hist_mask": torch.from_numpy(hist_mask),
        "agent_mask": torch.from_numpy(agent_mask),
    }
    model = CVKalman(q=q, r=r)
    out = model.predict_batch(batch, T)
    assert out.shape == (B, V, T, 1, 6) and out.dtype == torch.float32
    assert torch.isfinite(out).all()
    padded = torch.from_numpy(~agent_mask)
    torch.testing.assert_close(
        out[padded], torch.tensor([0.0, 0, 1, 1, 0, 1]).expand(int(padded.sum()), T, 1, 6)
    )
    # A SceneBatch-like object with attributes works as the mapping does.
    torch.testing.assert_close(model.predict_batch(SimpleNamespace(**batch), T), out)
    rows = agent_mask.reshape(-1)
    direct = model.predict(hist.reshape(B * V, H, 2)[rows], hist_mask.reshape(B * V, H)[rows], T)
    np.testing.assert_allclose(
        out.reshape(B * V, T, 1, 6)[rows].numpy(), direct, rtol=1e-5, atol=1e-4
    )

    acc = MetricAccumulator()
    fut = torch.from_numpy(track[:, :, H:])
    fut_mask = torch.from_numpy(np.broadcast_to(agent_mask[..., None], (B, V, T)).copy())
    acc.update(out.double(), fut, fut_mask, batch["agent_mask"], torch.zeros(B, dtype=torch.int64))
    res = acc.result()
    assert res["ego"]["count"] == [B] * 5
    assert res["all"]["count"] == [int(agent_mask.sum())] * 5
    # Calibration on data from the model itself: E[NLL] = E[ln(2 pi sx sy)] + 1 and
    # E[error^2] = E[sx^2 + sy^2] at each horizon.
    steps = res["steps"]
    sig = out[..., 0, 2:4].double()[torch.from_numpy(agent_mask)][:, steps]  # (n, K, 2)
    expected_nll = (torch.log(2 * math.pi * sig.prod(-1)) + 1).mean(0).numpy()
    expected_rmse = sig.square().sum(-1).mean(0).sqrt().numpy()
    np.testing.assert_allclose(res["all"]["mnll"], expected_nll, atol=0.1)
    np.testing.assert_allclose(res["all"]["rmse"], expected_rmse, rtol=0.06)
    assert res["ego"]["mr"][0] < res["ego"]["mr"][-1]


def test_bad_input() -> None:
    model = CVKalman(q=(1.0, 1.0), r=(0.1, 0.1))
    hist = np.zeros((2, 3, 2))
    with pytest.raises(DataError, match="row 1 has no observed point"):
        model.predict(hist, np.array([[True, True, True], [False, False, False]]), 4)
    with pytest.raises(DataError, match="hist_mask"):
        model.predict(hist, np.ones((2, 4), dtype=bool), 4)
    with pytest.raises(ValueError, match="not both 0"):
        CVKalman(q=(0.0, 1.0), r=(0.0, 0.1))
    with pytest.raises(DataError, match="no agent"):
        fit_cv_kalman(hist, np.zeros((2, 3), bool), np.zeros((2, 4, 2)), np.ones((2, 4), bool))
