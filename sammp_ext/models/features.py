"""Point features shared by the trajectory and lane encoders."""

from __future__ import annotations

import torch
import torch.nn.functional as F

POINT_CHANNELS = 5  # x / scale, y / scale, dx / step scale, dy / step scale, validity
# Per-step displacements are divided by this [m]: 5 Hz highway steps of 0-6 m become 0-3,
# the range the encoder's initial weights suit (10 m, the position scale, trained worse).
STEP_SCALE_M = 2.0


def point_features(
    points: torch.Tensor,
    valid: torch.Tensor,
    scale_m: float,
    step_scale_m: float = STEP_SCALE_M,
) -> torch.Tensor:
    """``(N, S, 2)`` points [m] and ``(N, S)`` validity -> ``(N, S, 5)`` encoder inputs.

    Channels: the position divided by ``scale_m``, the displacement from the previous point
    divided by ``step_scale_m`` (0 for the first point and next to a missing point), validity.
    The displacement gives the encoder each vehicle's velocity directly, the same wherever
    the vehicle is in the scene; from positions alone a small encoder learns it slowly (see
    docs/model.md). Missing points become zeros whatever the caller left in them; the last
    channel tells the encoder which zeros are missing points and which are points at 0.
    """
    keep = valid.unsqueeze(-1)
    scaled = torch.where(keep, points / scale_m, 0.0)  # where, not a product: NaN * 0 is NaN
    both = (valid[:, 1:] & valid[:, :-1]).unsqueeze(-1)
    step = torch.where(both, (points[:, 1:] - points[:, :-1]) / step_scale_m, 0.0)
    step = F.pad(step, (0, 0, 1, 0))  # the first point has no predecessor
    return torch.cat([scaled, step, keep.to(points.dtype)], dim=-1)
