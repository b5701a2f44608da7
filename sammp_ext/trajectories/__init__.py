"""Trajectories from sequences of 2-D Gaussian mixtures (numpy, numba, scipy, POT; no torch).

Mixtures are arrays ``(..., T, M, 6)`` of ``[mu_x, mu_y, sigma_x, sigma_y, rho, weight]``.
See docs/trajectories.md for the algorithm and its parameters.
"""

from sammp_ext.trajectories.emd import EmdStats, emd_batch, emd_loop
from sammp_ext.trajectories.gaussians import mccann, monge_map, pairwise_w2_squared, w2_squared
from sammp_ext.trajectories.mixture import Mixtures, validate_mixtures
from sammp_ext.trajectories.modes import ModeParams, ModeSet, find_modes
from sammp_ext.trajectories.plan import StepPlans, mixture_w2_squared, step_plans
from sammp_ext.trajectories.tracking import (
    TrackingParams,
    Trajectories,
    TrajectoryBatch,
    interpolate,
    track_modes,
    track_modes_batch,
)

__all__ = [
    "EmdStats",
    "Mixtures",
    "ModeParams",
    "ModeSet",
    "StepPlans",
    "TrackingParams",
    "Trajectories",
    "TrajectoryBatch",
    "emd_batch",
    "emd_loop",
    "find_modes",
    "interpolate",
    "mccann",
    "mixture_w2_squared",
    "monge_map",
    "pairwise_w2_squared",
    "step_plans",
    "track_modes",
    "track_modes_batch",
    "validate_mixtures",
    "w2_squared",
]
