"""The constant-velocity Kalman filter baseline (the paper's "CV"), vectorised over agents.

Model, per axis ``a`` (x lateral, y longitudinal; the axes are independent): state
``(p, v)``, white-acceleration process noise of spectral density ``q_a`` [m^2/s^3], so
over a time ``t``::

    F(t) = [[1, t], [0, 1]]        Q(t) = q_a [[t^3/3, t^2/2], [t^2/2, t]]

and position measurements with noise variance ``r_a`` [m^2]. The filter runs over each
agent's history, skipping the update at missing points. The velocity has a diffuse
(flat) prior: the state is started exactly at the second valid point, from the first
two, with the limit of the Kalman filter for an infinite prior variance::

    p = z1, v = (z1 - z0) / tau, P = [[r, r/tau], [r/tau, 2 r/tau^2 + q tau/3]]

An agent with a single valid point gets velocity 0 with standard deviation ``v0_std``.
The forecast of step ``j`` (``t = (j + 1) dt`` after the last history point) is the
predictive density of the *measured* position, so its variance is the predicted position
variance plus ``r`` (the future is measured as the history is). Because the model is
axis-separable, the forecast's rho is 0.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch
from scipy.optimize import minimize
from torch import Tensor

from sammp_ext.errors import DataError
from sammp_ext.models.mixture import N_PARAMS, SIGMA, WEIGHT

# Bounds of the fitted log parameters: wide enough for any road traffic in metres.
_LOG_Q_BOUNDS = (np.log(1e-6), np.log(1e3))
_LOG_R_BOUNDS = (np.log(1e-8), np.log(1e2))


@dataclass(frozen=True)
class CVKalman:
    """A fitted constant-velocity Kalman filter.

    q: spectral density of the white acceleration, per axis (x, y) [m^2/s^3].
    r: variance of the position measurement noise, per axis (x, y) [m^2].
    dt: time between history points and between forecast steps [s].
    v0_std: prior std of the velocity of an agent seen at one point only [m/s].
    """

    q: tuple[float, float]
    r: tuple[float, float]
    dt: float = 0.2
    v0_std: float = 10.0

    def __post_init__(self) -> None:
        if len(self.q) != 2 or len(self.r) != 2:
            raise ValueError(f"q and r: expected two values (x, y) each, got {self.q}, {self.r}")
        for axis, (q, r) in enumerate(zip(self.q, self.r, strict=True)):
            if q < 0 or r < 0 or not (q > 0 or r > 0):
                raise ValueError(
                    f"axis {'xy'[axis]}: expected q >= 0 and r >= 0, not both 0; got q={q}, r={r}"
                )
        if not self.dt > 0 or self.v0_std < 0:
            raise ValueError(f"expected dt > 0 and v0_std >= 0, got {self.dt}, {self.v0_std}")

    def predict(self, hist: np.ndarray, hist_mask: np.ndarray, n_pred: int) -> np.ndarray:
        """Forecast ``n_pred`` steps for each agent.

        Args:
            hist: ``(N, H, 2)`` positions [m], oldest first, index ``H - 1`` the current time.
            hist_mask: ``(N, H)`` bool, True where the position was observed; every agent
                needs at least one observed point (else DataError naming the row).
            n_pred: number of forecast steps T.

        Returns:
            ``(N, T, 1, 6)`` float64 mixtures ``[mu_x, mu_y, sigma_x, sigma_y, 0, 1]``.
        """
        hist, hist_mask = _check_history(hist, hist_mask)
        empty = ~hist_mask.any(axis=1)
        if empty.any():
            raise DataError(
                f"hist_mask: row {int(np.flatnonzero(empty)[0])} has no observed point; "
                "expected at least one per agent"
            )
        q, r = np.asarray(self.q), np.asarray(self.r)
        return _forecast(
            _filter(hist, hist_mask, q, r, self.dt, self.v0_std), q, r, self.dt, n_pred
        )

    def predict_batch(self, batch: Mapping[str, Tensor] | object, n_pred: int) -> Tensor:
        """Forecast a batch of scenes: ``hist (B, V, H, 2)``, ``hist_mask (B, V, H)`` and
        ``agent_mask (B, V)`` in, ``(B, V, T, 1, 6)`` out on ``hist``'s device and dtype.

        ``batch`` is a mapping with those keys or an object with those attributes (a
        ``SceneBatch``). Padded agents and agents without an observed point get the
        placeholder ``[0, 0, 1, 1, 0, 1]`` (finite, so losses and metrics can mask it out).
        """

        def field(name: str) -> Tensor:
            return batch[name] if isinstance(batch, Mapping) else getattr(batch, name)

        def to_numpy(name: str) -> np.ndarray:
            return field(name).detach().cpu().numpy()

        hist = field("hist")
        B, V, H, _ = hist.shape
        hist_np = to_numpy("hist").reshape(B * V, H, 2).astype(np.float64)
        hist_mask = to_numpy("hist_mask").reshape(B * V, H)
        rows = to_numpy("agent_mask").reshape(B * V) & hist_mask.any(axis=1)
        out = np.zeros((B * V, n_pred, 1, N_PARAMS))
        out[..., SIGMA] = 1.0
        out[..., WEIGHT] = 1.0
        if rows.any():
            out[rows] = self.predict(hist_np[rows], hist_mask[rows], n_pred)
        return torch.from_numpy(out.reshape(B, V, n_pred, 1, N_PARAMS)).to(hist.device, hist.dtype)


def _check_history(hist: np.ndarray, hist_mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    hist = np.asarray(hist, dtype=np.float64)
    hist_mask = np.asarray(hist_mask)
    if hist.ndim != 3 or hist.shape[2] != 2:
        raise DataError(f"hist: expected shape (N, H, 2), got {hist.shape}")
    if hist_mask.shape != hist.shape[:2] or hist_mask.dtype != np.bool_:
        raise DataError(
            f"hist_mask: expected a bool array of shape {hist.shape[:2]}, "
            f"got {hist_mask.dtype} {hist_mask.shape}"
        )
    if not np.isfinite(hist[hist_mask]).all():
        raise DataError("hist: observed points (hist_mask True) must be finite")
    return hist, hist_mask


def _propagate(
    state: tuple[np.ndarray, ...], t: np.ndarray | float, q: np.ndarray
) -> tuple[np.ndarray, ...]:
    """Predict ``(p, v, Ppp, Ppv, Pvv)`` (each ``(..., A)``) forward by ``t`` seconds."""
    p, v, a, b, c = state
    return (
        p + v * t,
        v,
        a + 2 * b * t + c * t**2 + q * t**3 / 3,
        b + c * t + q * t**2 / 2,
        c + q * t,
    )


def _filter(
    z: np.ndarray, valid: np.ndarray, q: np.ndarray, r: np.ndarray, dt: float, v0_std: float
) -> tuple[np.ndarray, ...]:
    """Filtered state ``(p, v, Ppp, Ppv, Pvv)``, each ``(N, A)``, at the last history time.

    ``z (N, H, A)`` measurements, ``valid (N, H)``, ``q`` and ``r`` ``(A,)``. The loop runs
    over the H history steps; every operation inside is vectorised over agents.
    """
    N, H, A = z.shape
    state = tuple(np.zeros((N, A)) for _ in range(5))
    z0 = np.zeros((N, A))  # the first observed point, until the second arrives
    tau = np.zeros((N, 1))  # time since the first observed point
    seen = np.zeros(N, dtype=np.int64)  # observed points so far, counted up to 2
    for h in range(H):
        ok = valid[:, h]
        if h > 0:
            state = _select(seen >= 2, _propagate(state, dt, q), state)
            tau = tau + np.where(seen[:, None] == 1, dt, 0.0)
        zh = z[:, h]
        # Rows not selected below may divide by zero; np.where discards them.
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
            # Diffuse start at the second observed point.
            started = (zh, (zh - z0) / tau, r + 0 * zh, r / tau, 2 * r / tau**2 + q * tau / 3)
        state = _select((seen >= 2) & ok, updated, state)
        state = _select((seen == 1) & ok, started, state)
        z0 = np.where(((seen == 0) & ok)[:, None], zh, z0)
        seen = seen + (ok & (seen < 2))
    # Agents seen once: velocity 0 +- v0_std at their only point, propagated to now.
    zeros = np.zeros_like(z0)
    single = _propagate((z0, zeros, r + zeros, zeros, v0_std**2 + zeros), tau, q)
    return _select(seen == 1, single, state)


def _select(
    rows: np.ndarray, new: tuple[np.ndarray, ...], old: tuple[np.ndarray, ...]
) -> tuple[np.ndarray, ...]:
    """``new`` where ``rows (N,)`` is True, else ``old``, for each ``(N, A)`` array."""
    return tuple(np.where(rows[:, None], n, o) for n, o in zip(new, old, strict=True))


def _predictive(
    state: tuple[np.ndarray, ...], q: np.ndarray, r: np.ndarray, dt: float, n_pred: int
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and variance ``(N, T, A)`` of the measured position at the ``n_pred`` steps
    after the filtered ``state`` (each ``(N, A)``)."""
    t = (np.arange(n_pred) + 1.0)[None, :, None] * dt  # (1, T, 1)
    mean, _, var, _, _ = _propagate(tuple(x[:, None, :] for x in state), t, q)
    return mean, var + r


def _forecast(
    state: tuple[np.ndarray, ...], q: np.ndarray, r: np.ndarray, dt: float, n_pred: int
) -> np.ndarray:
    """``(N, T, 1, 6)`` mixtures from the filtered state (each ``(N, 2)``)."""
    mean, var = _predictive(state, q, r, dt, n_pred)
    out = np.empty((mean.shape[0], n_pred, 1, 6))
    out[:, :, 0, 0:2] = mean
    out[:, :, 0, 2:4] = np.sqrt(var)
    out[:, :, 0, 4] = 0.0
    out[:, :, 0, 5] = 1.0
    return out


def _axis_nll(
    log_qr: np.ndarray,
    z: np.ndarray,
    valid: np.ndarray,
    fut: np.ndarray,
    fut_mask: np.ndarray,
    dt: float,
    v0_std: float,
) -> float:
    """Mean Gaussian NLL of the valid future of one axis (``z (N, H, 1)``, ``fut (N, T, 1)``)
    for ``log_qr = (log q, log r)``."""
    q, r = np.exp(log_qr[:1]), np.exp(log_qr[1:])
    mean, var = _predictive(_filter(z, valid, q, r, dt, v0_std), q, r, dt, fut.shape[1])
    nll = 0.5 * (np.log(2 * np.pi * var) + (fut - mean) ** 2 / var)
    return float(nll[fut_mask].mean())


def fit_cv_kalman(
    hist: np.ndarray,
    hist_mask: np.ndarray,
    fut: np.ndarray,
    fut_mask: np.ndarray,
    *,
    dt: float = 0.2,
    v0_std: float = 10.0,
    max_samples: int | None = 200_000,
    seed: int = 0,
) -> CVKalman:
    """Fit ``q`` and ``r`` per axis by maximum likelihood of the future under the forecast.

    Maximises the mean log-density of the valid future positions (every (agent, step)
    counts once, as in the MNLL) over ``log q`` and ``log r`` with L-BFGS-B; the axes are
    independent, so each is fitted on its own.

    Args:
        hist: ``(N, H, 2)`` training histories [m]; ``hist_mask (N, H)`` bool.
        fut: ``(N, T, 2)`` their futures [m]; ``fut_mask (N, T)`` bool.
        dt: time step of history and future [s].
        v0_std: prior velocity std for agents seen at one point [m/s].
        max_samples: fit on at most this many agents, drawn at random (None: all).
        seed: seed of that draw.
    """
    hist, hist_mask = _check_history(hist, hist_mask)
    fut = np.asarray(fut, dtype=np.float64)
    fut_mask = np.asarray(fut_mask)
    if fut.shape[0] != hist.shape[0] or fut.ndim != 3 or fut.shape[2] != 2:
        raise DataError(f"fut: expected shape ({hist.shape[0]}, T, 2), got {fut.shape}")
    if fut_mask.shape != fut.shape[:2] or fut_mask.dtype != np.bool_:
        raise DataError(
            f"fut_mask: expected a bool array of shape {fut.shape[:2]}, "
            f"got {fut_mask.dtype} {fut_mask.shape}"
        )
    rows = np.flatnonzero(hist_mask.any(axis=1) & fut_mask.any(axis=1))
    if rows.size == 0:
        raise DataError("fit_cv_kalman: no agent has both an observed history and future point")
    if max_samples is not None and rows.size > max_samples:
        rows = np.sort(np.random.default_rng(seed).choice(rows, max_samples, replace=False))
    hist, hist_mask, fut, fut_mask = hist[rows], hist_mask[rows], fut[rows], fut_mask[rows]
    fut = np.where(fut_mask[..., None], fut, 0.0)
    q, r = [], []
    for axis in range(2):
        args = (
            hist[..., axis : axis + 1],
            hist_mask,
            fut[..., axis : axis + 1],
            fut_mask[..., None],
            dt,
            v0_std,
        )
        res = minimize(
            _axis_nll,
            x0=np.array([0.0, np.log(0.01)]),
            args=args,
            method="L-BFGS-B",
            bounds=[_LOG_Q_BOUNDS, _LOG_R_BOUNDS],
        )
        q.append(float(np.exp(res.x[0])))
        r.append(float(np.exp(res.x[1])))
    return CVKalman(q=(q[0], q[1]), r=(r[0], r[1]), dt=dt, v0_std=v0_std)
