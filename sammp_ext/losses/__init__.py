"""Training losses (torch). One loss per module; the canonical mixture format is
``(..., T, M, 6)`` with last axis ``[mu_x, mu_y, sigma_x, sigma_y, rho, weight]`` in metres."""

from sammp_ext.losses.min_of_k import min_of_k_nll
from sammp_ext.losses.mixture_nll import mixture_nll

__all__ = ["min_of_k_nll", "mixture_nll"]
