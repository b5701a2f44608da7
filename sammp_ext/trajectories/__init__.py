"""Trajectories from sequences of 2-D Gaussian mixtures (numpy, numba, scipy, POT).

Mixtures are arrays ``(..., T, M, 6)`` of ``[mu_x, mu_y, sigma_x, sigma_y, rho, weight]``
(``sammp_ext.mixture``). This package exports what a user calls; the lower levels
(``gaussians``, ``emd``, ``plan``, ``modes``, ``baselines``, ``scoring``, ``synthetic``) are
imported from their modules. See docs/trajectories.md for the algorithm and its parameters.
"""

from sammp_ext.trajectories.mixture import Mixtures, validate_mixtures
from sammp_ext.trajectories.tracking import (
    TrackingParams,
    Trajectories,
    TrajectoryBatch,
    interpolate,
    track_modes,
    track_modes_batch,
)

__all__ = [
    "Mixtures",
    "TrackingParams",
    "Trajectories",
    "TrajectoryBatch",
    "interpolate",
    "track_modes",
    "track_modes_batch",
    "validate_mixtures",
]
