"""The trajectory encoder of SAMMP: a 1-D convolution over time, then an LSTM."""

from __future__ import annotations

from typing import cast

import torch
import torch.nn.functional as F
from torch import nn

from sammp_ext.models.features import POINT_CHANNELS
from sammp_ext.models.lstm import LSTM

KERNEL = 3


class TrajectoryEncoder(nn.Module):
    """Conv1d (kernel 3, causal) + ReLU + LSTM over one history; the LSTM's final hidden state.

    The convolution is padded with two missing points (zeros, validity 0) on the past side, so
    step ``t`` sees points ``t-2 .. t`` and any history length ``H >= 1`` works. It is computed
    as one linear map of each time-major window ``[p_{t-2}, p_{t-1}, p_t]`` with ``conv``'s
    weights (the same numbers as ``conv`` applied to the padded sequence), which keeps every
    wide tensor time-major for the LSTM and saves two transposes.
    """

    def __init__(self, feature_size: int, in_channels: int = POINT_CHANNELS) -> None:
        super().__init__()
        self.conv = nn.Conv1d(in_channels, feature_size, kernel_size=KERNEL)
        self.lstm = LSTM(feature_size, feature_size)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        """``(N, H, C)`` point features -> ``(N, D)``, one feature per sequence."""
        h = points.shape[1]
        padded = F.pad(points.transpose(0, 1), (0, 0, 0, 0, KERNEL - 1, 0))  # (H + 2, N, C)
        windows = torch.cat([padded[k : k + h] for k in range(KERNEL)], dim=-1)  # (H, N, 3C)
        weight = self.conv.weight.permute(0, 2, 1).flatten(1)  # (D, 3C), tap-major like windows
        y = torch.relu(F.linear(windows, weight, self.conv.bias))
        return cast(torch.Tensor, self.lstm(y)[-1])
