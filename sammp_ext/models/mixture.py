"""The mixture format's torch side: named views, invariants and shape checks of a
``(..., T, M, 6)`` tensor. The format itself (field order, slices, ``RHO_LIMIT``) is defined
in ``sammp_ext.mixture``, which numpy code reads without torch.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from sammp_ext.errors import DataError
from sammp_ext.mixture import (
    MEAN,
    MU_X,
    MU_Y,
    N_PARAMS,
    RHO,
    RHO_LIMIT,
    SIGMA,
    SIGMA_X,
    SIGMA_Y,
    WEIGHT,
)

__all__ = [
    "MEAN", "MU_X", "MU_Y", "N_PARAMS", "RHO", "RHO_LIMIT", "SIGMA", "SIGMA_X", "SIGMA_Y",
    "WEIGHT", "Mixture", "check_shapes", "unpack", "validate",
]  # fmt: skip


class Mixture(NamedTuple):
    """Views of a ``(..., T, M, 6)`` mixture."""

    mean: torch.Tensor  # (..., T, M, 2) [m]
    sigma: torch.Tensor  # (..., T, M, 2) [m]
    rho: torch.Tensor  # (..., T, M)
    weight: torch.Tensor  # (..., T, M)


def unpack(mixture: torch.Tensor) -> Mixture:
    """Split a ``(..., T, M, 6)`` mixture into its named parts (views, no copy)."""
    if mixture.ndim < 3 or mixture.shape[-1] != N_PARAMS:
        raise DataError(f"mixture: expected shape (..., T, M, 6), got {tuple(mixture.shape)}")
    return Mixture(mixture[..., MEAN], mixture[..., SIGMA], mixture[..., RHO], mixture[..., WEIGHT])


def check_shapes(mixture: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None) -> None:
    """Raise ``DataError`` unless ``mixture`` is ``(..., T, M, 6)``, ``target`` ``(..., T, 2)``
    and ``mask`` (when given) a bool ``(..., T)`` with the same leading shape."""
    if mixture.dim() < 3 or mixture.shape[-1] != N_PARAMS:
        raise DataError(f"mixture: expected shape (..., T, M, 6), got {tuple(mixture.shape)}")
    lead = tuple(mixture.shape[:-2])
    if tuple(target.shape) != (*lead, 2):
        raise DataError(
            f"target: expected shape {(*lead, 2)} to match mixture {tuple(mixture.shape)}, "
            f"got {tuple(target.shape)}"
        )
    if mask is not None:
        if tuple(mask.shape) != lead:
            raise DataError(
                f"mask: expected shape {lead} to match mixture {tuple(mixture.shape)}, "
                f"got {tuple(mask.shape)}"
            )
        if mask.dtype != torch.bool:
            raise DataError(f"mask: expected dtype torch.bool, got {mask.dtype}")


def validate(mixture: torch.Tensor, *, atol: float = 1e-5) -> None:
    """Raise ``DataError`` naming the first broken invariant of a ``(..., T, M, 6)`` mixture."""
    parts = unpack(mixture)
    if not torch.isfinite(mixture).all():
        raise DataError("mixture: contains NaN or infinite values")
    if not (parts.sigma > 0).all():
        raise DataError("mixture: sigma_x and sigma_y must be > 0")
    if not (parts.rho.abs() < 1).all():
        raise DataError("mixture: |rho| must be < 1")
    if not (parts.weight >= 0).all():
        raise DataError("mixture: weights must be >= 0")
    total = parts.weight.sum(-1)
    if not torch.allclose(total, torch.ones_like(total), atol=atol):
        raise DataError("mixture: weights of a vehicle and step must sum to 1")
