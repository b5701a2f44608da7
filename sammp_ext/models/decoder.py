"""The mixture decoder: an MLP from the forecast features to the ``M`` components' sextuples."""

from __future__ import annotations

import torch
from torch import nn

from sammp_ext.models.mixture import N_PARAMS, RHO_LIMIT


class MixtureDecoder(nn.Module):
    """Two linear + ReLU layers, a linear layer to ``6 M`` outputs, the paper's activations.

    It works in normalised units (metres / ``scale_m``) and returns metres. The means are
    accumulated per-step displacements: component ``m`` moves by ``scale_m * (o1, o2)`` at
    each step, ``mu_t = origin + scale_m * sum_{s <= t} o12_s``, so a constant output is
    constant velocity and each component's means form a trajectory (docs/model.md has the
    measurements behind this choice). The rest is per step: ``sigma = max(scale_m *
    exp(o34 / 2), sigma_min)``, ``rho = RHO_LIMIT * tanh(o5)``, ``weight = softmax_m(o6)``.
    """

    def __init__(
        self,
        dim: int,
        hidden: int,
        n_mix: int,
        *,
        sigma_min: float,
        scale_m: float,
        dropout: float = 0.0,
    ) -> None:
        super().__init__()
        self.n_mix = n_mix
        self.sigma_min = sigma_min
        self.scale_m = scale_m
        self.hidden = nn.Sequential(
            nn.Linear(dim, hidden),
            nn.ReLU(),
            nn.Dropout(dropout),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Dropout(dropout),
        )
        self.out = nn.Linear(hidden, N_PARAMS * n_mix)

    def forward(self, x: torch.Tensor, origin: torch.Tensor) -> torch.Tensor:
        """``(T, ..., D)`` time-major features, ``origin`` broadcastable to ``(..., 2)`` [m]
        -> ``(T, ..., M, 6)`` [m]."""
        o = self.out(self.hidden(x)).unflatten(-1, (self.n_mix, N_PARAMS))
        mean = origin.unsqueeze(-2) + torch.cumsum(o[..., 0:2], dim=0) * self.scale_m
        sigma = (torch.exp(0.5 * o[..., 2:4]) * self.scale_m).clamp_min(self.sigma_min)
        rho = torch.tanh(o[..., 4:5]) * RHO_LIMIT
        weight = torch.softmax(o[..., 5:6], dim=-2)
        return torch.cat([mean, sigma, rho, weight], dim=-1)
