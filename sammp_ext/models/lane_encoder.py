"""The lane encoder of the lane variant: a bidirectional LSTM over a centerline's points."""

from __future__ import annotations

import torch
from torch import nn

from sammp_ext.errors import ConfigError
from sammp_ext.models.features import POINT_CHANNELS


class LaneEncoder(nn.Module):
    """Bidirectional LSTM with ``D / 2`` units per direction; both final states concatenated."""

    def __init__(self, feature_size: int, in_channels: int = POINT_CHANNELS) -> None:
        super().__init__()
        if feature_size % 2:
            raise ConfigError(
                f"model.feature_size: the lane encoder needs an even value, got {feature_size}"
            )
        self.lstm = nn.LSTM(in_channels, feature_size // 2, bidirectional=True)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        """``(N, P, C)`` point features of N centerlines -> ``(N, D)``."""
        if points.is_cuda or not torch.is_autocast_enabled("cpu"):
            _, (h, _) = self.lstm(points.transpose(0, 1))  # h: (2, N, D / 2), fwd then bwd
        else:  # oneDNN's CPU LSTM has no bf16 / fp16 kernel under autocast: run it in fp32
            with torch.autocast("cpu", enabled=False):
                _, (h, _) = self.lstm(points.float().transpose(0, 1))
        return torch.cat([h[0], h[1]], dim=-1)
