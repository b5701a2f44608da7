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
    state: tuple[np.ndarray | float, ...], t: np.ndarray | float, q: np.ndarray
) -> tuple[np.ndarray, ...]:
    """Predict ``(p, v, Ppp, Ppv, Pvv)`` (arrays that broadcast together) forward by ``t``
    seconds."""
    p, v, a, b, c = state
    return (
        np.asarray(p + v * t),
        np.asarray(v),
        np.asarray(a + 2 * b * t + c * t**2 + q * t**3 / 3),
        np.asarray(b + c * t + q * t**2 / 2),
        np.asarray(c + q * t),
    )


# Agents of one observation pattern are filtered as a block when there are this many; those
# of rarer patterns together, each step selecting per agent.
_BLOCK_MIN = 64


class _Patterns:
    """The observation patterns of N histories (``valid (N, H)`` bool).

    What the filter does at a step (propagate, update, start from the first two points, keep
    the first), its gains, covariances and times depend on which points of a history are
    observed, not on their values. So they are computed once per distinct pattern (``G``
    rows: a few dozen where agents are seen at every point or from some point on), and only
    the means per agent, for the agents of a frequent pattern as one block with that
    pattern's schedule. The arithmetic is that of the filter run on every agent, on the same
    numbers, so the floats are the same.
    """

    def __init__(self, valid: np.ndarray, block_min: int = _BLOCK_MIN) -> None:
        N, H = valid.shape
        self.n_agents = N
        if N:
            _, first, inverse = np.unique(
                np.packbits(valid, axis=1), axis=0, return_index=True, return_inverse=True
            )
            self.valid = valid[first]  # (G, H)
            self.inverse = inverse.reshape(-1).astype(np.int64)  # (N,)
        else:
            self.valid, self.inverse = valid[:0], np.zeros(0, np.int64)
        # The points observed before each step, counted up to 2 (the filter's state).
        self.before = np.minimum(np.cumsum(self.valid, axis=1) - self.valid, 2)  # (G, H)
        seen = self.before[:, -1] + self.valid[:, -1] if H else np.zeros(len(self.valid))
        self.single = seen == 1  # (G,)
        counts = np.bincount(self.inverse, minlength=len(self.valid))
        by_pattern = np.split(np.argsort(self.inverse, kind="stable"), np.cumsum(counts)[:-1])
        self.blocks = [(g, rows) for g, rows in enumerate(by_pattern) if len(rows) >= block_min]
        rest = [rows for rows in by_pattern if 0 < len(rows) < block_min]
        self.rest = np.sort(np.concatenate(rest)) if rest else np.zeros(0, np.int64)
        g = self.inverse[self.rest]
        self.rest_pattern = g
        # The rarer patterns' schedule per agent (R, H).
        self.rest_propagate = (self.before >= 2)[g]
        self.rest_update = ((self.before >= 2) & self.valid)[g]
        self.rest_start = ((self.before == 1) & self.valid)[g]
        self.rest_first = ((self.before == 0) & self.valid)[g]

    def pattern_filter(
        self, q: np.ndarray, r: np.ndarray, dt: float, v0_std: float
    ) -> tuple[tuple[np.ndarray, ...], np.ndarray, np.ndarray, np.ndarray]:
        """Per pattern: the covariances ``(Ppp, Ppv, Pvv)`` at the last history time, each
        ``(G, A)``; the gains of the position and the velocity at each update ``(G, H, A)``
        and the time since the first point at each step ``(G, H, 1)``."""
        G, H = self.valid.shape
        A = q.shape[0]
        a, b, c = (np.zeros((G, A)) for _ in range(3))
        tau = np.zeros((G, 1))
        gain_p, gain_v, taus = np.zeros((G, H, A)), np.zeros((G, H, A)), np.zeros((G, H, 1))
        for h in range(H):
            ok, seen = self.valid[:, h], self.before[:, h]
            if h > 0:
                moved = _propagate((0.0, 0.0, a, b, c), dt, q)[2:]
                a, b, c = _select(seen >= 2, moved, (a, b, c))
                tau = tau + np.where(seen[:, None] == 1, dt, 0.0)
            # Rows not selected below may divide by zero; np.where discards them.
            with np.errstate(divide="ignore", invalid="ignore"):
                s = a + r
                gain_p[:, h], gain_v[:, h] = a / s, b / s
                updated = (a * r / s, b * r / s, c - b * b / s)
                # Diffuse start at the second observed point.
                started = (r + np.zeros_like(a), r / tau, 2 * r / tau**2 + q * tau / 3)
            taus[:, h] = tau
            a, b, c = _select((seen >= 2) & ok, updated, (a, b, c))
            a, b, c = _select((seen == 1) & ok, started, (a, b, c))
        # Patterns seen once: velocity 0 +- v0_std at their only point, propagated to now.
        zeros = np.zeros((G, A))
        once = _propagate((0.0, 0.0, r + zeros, zeros, v0_std**2 + zeros), tau, q)[2:]
        return _select(self.single, once, (a, b, c)), gain_p, gain_v, taus


class _Histories:
    """Measurements ``z (N, H, A)`` grouped by their ``_Patterns``, ready to filter for any
    noise (the fit filters the same histories for every trial of ``q`` and ``r``)."""

    def __init__(self, z: np.ndarray, patterns: _Patterns) -> None:
        self.patterns = patterns
        # Each block's steps as contiguous (H, n, A) arrays.
        self.blocks = [
            np.ascontiguousarray(z[rows].transpose(1, 0, 2)) for _, rows in patterns.blocks
        ]
        self.rest = z[patterns.rest]
        self.shape = z.shape

    def filter(self, q: np.ndarray, r: np.ndarray, dt: float, v0_std: float) -> _Filtered:
        """The filtered state at the last history time (``q`` and ``r`` ``(A,)``)."""
        pat = self.patterns
        cov, gain_p, gain_v, taus = pat.pattern_filter(q, r, dt, v0_std)
        N, _, A = self.shape
        p, v = np.zeros((N, A)), np.zeros((N, A))
        for (g, rows), zt in zip(pat.blocks, self.blocks, strict=True):
            p[rows], v[rows] = self._block(g, zt, gain_p[g], gain_v[g], taus[g], dt)
        if len(pat.rest):
            p[pat.rest], v[pat.rest] = self._rest(gain_p, gain_v, taus, dt)
        return _Filtered(p, v, cov, pat.inverse)

    def _block(
        self,
        g: int,
        zt: np.ndarray,
        gain_p: np.ndarray,
        gain_v: np.ndarray,
        taus: np.ndarray,
        dt: float,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Means ``(n, A)`` of the agents of pattern ``g`` (``zt (H, n, A)``), by its
        schedule."""
        pat = self.patterns
        p = v = z0 = np.zeros(zt.shape[1:])
        for h in range(zt.shape[0]):
            seen = pat.before[g, h]
            if h > 0 and seen >= 2:
                p = p + v * dt
            if not pat.valid[g, h]:
                continue
            zh = zt[h]
            if seen >= 2:
                innovation = zh - p
                p, v = p + gain_p[h] * innovation, v + gain_v[h] * innovation
            elif seen == 1:
                p, v = zh, (zh - z0) / taus[h]
            else:
                z0 = zh
        if pat.single[g]:
            p, v = z0 + 0.0, np.zeros_like(z0)
        return p, v

    def _rest(
        self, gain_p: np.ndarray, gain_v: np.ndarray, taus: np.ndarray, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Means ``(R, A)`` of the agents of the rarer patterns, each step selecting what
        every agent's pattern does."""
        pat, z = self.patterns, self.rest
        g = pat.rest_pattern
        gp, gv, ta = gain_p[g], gain_v[g], taus[g]
        p, v, z0 = np.zeros(z[:, 0].shape), np.zeros(z[:, 0].shape), np.zeros(z[:, 0].shape)
        for h in range(z.shape[1]):
            zh = z[:, h]
            if h > 0:
                p = np.where(pat.rest_propagate[:, h, None], p + v * dt, p)
            innovation = zh - p
            with np.errstate(divide="ignore", invalid="ignore"):
                p_upd, v_upd = p + gp[:, h] * innovation, v + gv[:, h] * innovation
                v_start = (zh - z0) / ta[:, h]
            update, start = pat.rest_update[:, h, None], pat.rest_start[:, h, None]
            p = np.where(update, p_upd, np.where(start, zh, p))
            v = np.where(update, v_upd, np.where(start, v_start, v))
            z0 = np.where(pat.rest_first[:, h, None], zh, z0)
        single = pat.single[g][:, None]
        return np.where(single, z0 + 0.0, p), np.where(single, 0.0, v)


@dataclass(frozen=True)
class _Filtered:
    """The filtered state: means ``p, v (N, A)`` per agent, covariances ``Ppp, Ppv, Pvv
    (G, A)`` per pattern, ``inverse (N,)`` each agent's pattern."""

    p: np.ndarray
    v: np.ndarray
    cov: tuple[np.ndarray, ...]
    inverse: np.ndarray


def _filter(
    z: np.ndarray, valid: np.ndarray, q: np.ndarray, r: np.ndarray, dt: float, v0_std: float
) -> _Filtered:
    """Filtered state at the last history time: ``z (N, H, A)`` measurements, ``valid
    (N, H)``, ``q`` and ``r`` ``(A,)``."""
    return _Histories(z, _Patterns(valid)).filter(q, r, dt, v0_std)


def _select(
    rows: np.ndarray, new: tuple[np.ndarray, ...], old: tuple[np.ndarray, ...]
) -> tuple[np.ndarray, ...]:
    """``new`` where ``rows (N,)`` is True, else ``old``, for each ``(N, A)`` array."""
    return tuple(np.where(rows[:, None], n, o) for n, o in zip(new, old, strict=True))


def _steps(dt: float, n_pred: int) -> np.ndarray:
    """``(1, T, 1)``: the times of the forecast steps after the last history point [s]."""
    return (np.arange(n_pred) + 1.0)[None, :, None] * dt


def _predictive_var(
    state: _Filtered, q: np.ndarray, r: np.ndarray, dt: float, n_pred: int
) -> np.ndarray:
    """``(G, T, A)``: per pattern, the variance of the measured position at the ``n_pred``
    steps after the filtered ``state``."""
    a, b, c = (x[:, None, :] for x in state.cov)
    return np.asarray(_propagate((0.0, 0.0, a, b, c), _steps(dt, n_pred), q)[2] + r)


def _predictive_mean(state: _Filtered, t: np.ndarray, rows: slice = slice(None)) -> np.ndarray:
    """``(n, T, A)``: the mean position of the agents ``rows`` at the times ``t (1, T, 1)``."""
    return np.asarray(state.p[rows, None, :] + state.v[rows, None, :] * t)


def _forecast(state: _Filtered, q: np.ndarray, r: np.ndarray, dt: float, n_pred: int) -> np.ndarray:
    """``(N, T, 1, 6)`` mixtures from the filtered state (``A = 2``)."""
    mean = _predictive_mean(state, _steps(dt, n_pred))
    out = np.empty((mean.shape[0], n_pred, 1, 6))
    out[:, :, 0, 0:2] = mean
    out[:, :, 0, 2:4] = np.sqrt(_predictive_var(state, q, r, dt, n_pred))[state.inverse]
    out[:, :, 0, 4] = 0.0
    out[:, :, 0, 5] = 1.0
    return out


# Agents per chunk of the NLL: its (chunk, T) temporaries stay in the CPU's cache.
_NLL_CHUNK = 2048


def _axis_nll(
    log_qr: np.ndarray,
    z: _Histories,
    fut: np.ndarray,
    fut_mask: np.ndarray,
    dt: float,
    v0_std: float,
) -> float:
    """Mean Gaussian NLL of the valid future of one axis (histories of ``A = 1``, ``fut
    (N, T)``, ``fut_mask (N, T)``) for ``log_qr = (log q, log r)``: the mean of the valid
    entries in their order, as ``nll[fut_mask].mean()``, computed by chunks of agents."""
    q, r = np.exp(log_qr[:1]), np.exp(log_qr[1:])
    state = z.filter(q, r, dt, v0_std)
    T = fut.shape[1]
    var = _predictive_var(state, q, r, dt, T)[..., 0]  # (G, T)
    log_var = np.log(2 * np.pi * var)
    t = _steps(dt, T)[..., 0]  # (1, T)
    p, v = state.p, state.v  # (N, 1)
    valid = np.empty(int(fut_mask.sum()))
    done = 0
    for lo in range(0, fut.shape[0], _NLL_CHUNK):
        rows = slice(lo, lo + _NLL_CHUNK)
        g = state.inverse[rows]
        mean = p[rows] + v[rows] * t
        nll = 0.5 * (
            np.take(log_var, g, axis=0) + (fut[rows] - mean) ** 2 / np.take(var, g, axis=0)
        )
        picked = nll[fut_mask[rows]]
        valid[done : done + picked.size] = picked
        done += picked.size
    return float(valid.mean())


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
    patterns = _Patterns(hist_mask)  # the filter's schedule, shared by both axes
    q, r = [], []
    for axis in range(2):
        args = (
            _Histories(hist[..., axis : axis + 1], patterns),
            np.ascontiguousarray(fut[..., axis]),
            fut_mask,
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
