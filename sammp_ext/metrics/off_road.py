"""Forecasts off the road: trajectory points farther from every lane centerline than half a
lane width, and the share of a trajectory set's probability mass there."""

from __future__ import annotations

import numpy as np

CHUNK = 512  # trajectories at a time: (CHUNK, T, L, P - 1) distances


def off_road_points(
    positions: np.ndarray,
    agent: np.ndarray,
    lanes: np.ndarray,
    lane_mask: np.ndarray,
    half_width_m: float,
) -> np.ndarray:
    """Which trajectory points are off the road.

    Args:
        positions: ``(K, T, 2)`` [m] trajectory points, each trajectory of agent ``agent[k]``.
        agent: ``(K,)`` the agent of each trajectory, an index into ``lanes``.
        lanes: ``(N, L, P, 2)`` [m] each agent's lane centerlines (polylines of P points), in
            the trajectories' frame.
        lane_mask: ``(N, L, P)`` True for real points (a segment needs both ends real).
        half_width_m: a point farther than this from every centerline segment is off the road.

    Returns:
        ``(K, T)`` bool; an agent without a lane has every point off the road. Points beyond
        the ends of the centerlines count as off the road: give lanes that reach far enough.
    """
    pos = np.asarray(positions, dtype=np.float64)
    lanes = np.asarray(lanes, dtype=np.float64)
    a, b = lanes[:, :, :-1], lanes[:, :, 1:]  # (N, L, P - 1, 2) segment ends
    real = lane_mask[:, :, :-1] & lane_mask[:, :, 1:]
    out = np.empty(pos.shape[:2], dtype=bool)
    for start in range(0, len(pos), CHUNK):
        sl = slice(start, start + CHUNK)
        who = agent[sl]
        p = pos[sl][:, :, None, None]  # (k, T, 1, 1, 2)
        sa, sb = a[who][:, None], b[who][:, None]  # (k, 1, L, P - 1, 2)
        d = sb - sa
        length2 = np.maximum((d * d).sum(-1), 1e-12)
        u = np.clip(((p - sa) * d).sum(-1) / length2, 0.0, 1.0)
        gap = p - (sa + u[..., None] * d)
        dist2 = np.where(real[who][:, None], (gap * gap).sum(-1), np.inf)
        out[sl] = dist2.reshape(*dist2.shape[:2], -1).min(-1, initial=np.inf) > half_width_m**2
    return out


def off_road_mass(
    off_road: np.ndarray, probability: np.ndarray, agent: np.ndarray, n_agents: int
) -> np.ndarray:
    """``(N,)`` each agent's share of probability mass off the road, averaged over the steps:
    ``sum_k p_k mean_t off[k, t] / sum_k p_k`` (``off_road`` ``(K, T)`` from
    ``off_road_points``, ``probability`` and ``agent`` ``(K,)``); NaN for an agent with no
    trajectory."""
    share = np.asarray(off_road, dtype=np.float64).mean(axis=1)
    mass = np.bincount(agent, weights=probability * share, minlength=n_agents)
    total = np.bincount(agent, weights=probability, minlength=n_agents)
    with np.errstate(invalid="ignore", divide="ignore"):
        return mass / total
