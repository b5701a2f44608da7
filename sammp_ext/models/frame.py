"""The scene frame: rotate a scene so that the ego heads along +y, and its forecasts back.

``model.frame = "ego_heading"`` makes every scene look the same whatever the road's
orientation: on a curve, the same manoeuvre at another heading, or a tracker's output in
another orientation, gives the model the same inputs. The rotation is a function of the
ego's history alone (vehicle 0 of the scene), so it needs no stored state: the model rotates
its inputs, forecasts, and rotates the mixture back into the caller's frame.

The heading is the ego's displacement over its last ``RECENT_STEPS`` points (4 steps: 0.8 s at
the NGSIM protocol's 5 Hz, 0.4 s at INTERACTION's 10 Hz) when that
is at least ``MIN_RECENT_M``, else over its whole history when at least ``MIN_HISTORY_M``,
else the sum of every vehicle's history displacement in the scene (the traffic's direction)
when at least ``MIN_HISTORY_M``, else the direction of the lane segment nearest to the ego
(the lane variant's tokens, which run the way traffic goes), else none: a scene of stopped
vehicles without lanes keeps its orientation, and only there is the frame not equivariant.
"""

from __future__ import annotations

import torch

from sammp_ext.models.mixture import RHO_LIMIT, unpack

RECENT_STEPS = 5  # points: the displacement over the last 4 steps (0.8 s at 5 Hz)
MIN_RECENT_M = 1.0
MIN_HISTORY_M = 0.5


def _span(points: torch.Tensor, valid: torch.Tensor, steps: int | None) -> torch.Tensor:
    """``(..., H, 2)``, ``(..., H)`` -> ``(..., 2)``: last valid point minus the first valid
    point among the last ``steps`` (all when None); 0 without a valid point."""
    h = valid.shape[-1]
    window = valid if steps is None else valid & (torch.arange(h, device=valid.device) >= h - steps)
    idx = torch.arange(h, device=valid.device).expand_as(valid)
    first = torch.where(window, idx, h).amin(-1).clamp_max(h - 1)
    last = torch.where(valid, idx, -1).amax(-1).clamp_min(0)

    def at(i: torch.Tensor) -> torch.Tensor:
        return points.gather(-2, i[..., None, None].expand(*i.shape, 1, 2)).squeeze(-2)

    ok = (window.any(-1) & valid.any(-1))[..., None]
    return torch.where(ok, at(last) - at(first), 0.0)


def last_position(points: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """``(..., H, 2)`` points, ``(..., H)`` validity -> ``(..., 2)`` last valid point (else 0)."""
    h = valid.shape[-1]
    last = h - 1 - valid.flip(-1).to(torch.uint8).argmax(-1)  # argmax: first True from the end
    pos = points.gather(-2, last[..., None, None].expand(*last.shape, 1, 2)).squeeze(-2)
    return torch.where(valid.any(-1, keepdim=True), pos, 0.0)


def nearest_lane_direction(
    lanes: torch.Tensor, lane_mask: torch.Tensor, point: torch.Tensor
) -> torch.Tensor:
    """``(B, L, P, 2)`` lane points, ``(B, L, P)`` their validity, ``(B, 2)`` a point per
    scene -> ``(B, 2)`` the unit direction of the lane segment (two consecutive valid points)
    nearest to the point; 0 where a scene has no segment."""
    b = lanes.shape[0]
    start, end = lanes[:, :, :-1], lanes[:, :, 1:]
    ok = lane_mask[:, :, :-1] & lane_mask[:, :, 1:]
    step = end - start
    length2 = (step * step).sum(-1)
    ok = ok & (length2 > 0)
    rel = point[:, None, None, :] - start
    along = ((rel * step).sum(-1) / length2.clamp_min(1e-12)).clamp(0.0, 1.0)
    gap = rel - along[..., None] * step
    distance = torch.where(ok, (gap * gap).sum(-1), torch.inf).reshape(b, -1)
    if distance.shape[1] == 0:
        return point.new_zeros(b, 2)
    nearest = distance.argmin(-1)
    direction = step.reshape(b, -1, 2)[torch.arange(b, device=point.device), nearest]
    found = torch.isfinite(distance.amin(-1))[:, None]
    return torch.where(
        found, direction / direction.norm(dim=-1, keepdim=True).clamp_min(1e-12), 0.0
    )


def ego_heading_rotation(
    hist: torch.Tensor,
    valid: torch.Tensor,
    lanes: torch.Tensor | None = None,
    lane_mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """``(B, V, H, 2)`` histories, ``(B, V, H)`` validity (and the lane variant's ``(B, L, P,
    2)`` lanes with their ``(B, L, P)`` validity) -> ``(B, 2, 2)`` rotations ``R`` with
    ``R @ heading = (0, |heading|)``: the ego (vehicle 0) heads along +y afterwards."""
    recent = _span(hist[:, 0], valid[:, 0], RECENT_STEPS)
    whole = _span(hist[:, 0], valid[:, 0], None)
    scene = _span(hist, valid, None).sum(1)
    heading = torch.zeros_like(recent)
    heading[..., 1] = 1.0  # no usable heading: keep the orientation
    fallbacks: list[tuple[torch.Tensor, float]] = []
    if lanes is not None and lane_mask is not None:
        ego_now = last_position(hist[:, 0], valid[:, 0])
        fallbacks.append((nearest_lane_direction(lanes, lane_mask, ego_now), 0.5))
    fallbacks += [(scene, MIN_HISTORY_M), (whole, MIN_HISTORY_M), (recent, MIN_RECENT_M)]
    for candidate, least in fallbacks:  # the last that is long enough wins
        norm = candidate.norm(dim=-1, keepdim=True)
        heading = torch.where(norm >= least, candidate / norm.clamp_min(1e-9), heading)
    ux, uy = heading.unbind(-1)
    return torch.stack([torch.stack([uy, -ux], -1), torch.stack([ux, uy], -1)], -2)


def rotate_points(points: torch.Tensor, rotation: torch.Tensor) -> torch.Tensor:
    """``(B, ..., 2)`` points, ``(B, 2, 2)`` rotations -> ``R @ p`` for every point of scene b."""
    r = rotation.view(rotation.shape[0], *[1] * (points.ndim - 2), 2, 2)
    return (r @ points.unsqueeze(-1)).squeeze(-1)


def rotate_mixture(mixture: torch.Tensor, rotation: torch.Tensor) -> torch.Tensor:
    """``(B, ..., T, M, 6)`` mixtures, ``(B, 2, 2)`` rotations -> the mixtures seen after
    ``p -> R p``: means ``R mu``, covariances ``R S R^T`` (as sigmas and rho, rho kept within
    ``RHO_LIMIT``), weights unchanged."""
    parts = unpack(mixture)
    sx, sy = parts.sigma.unbind(-1)
    cxy = parts.rho * sx * sy
    cov = torch.stack([torch.stack([sx * sx, cxy], -1), torch.stack([cxy, sy * sy], -1)], -2)
    r = rotation.view(rotation.shape[0], *[1] * (mixture.ndim - 2), 2, 2)
    cov = r @ cov @ r.transpose(-1, -2)
    sigma = torch.stack([cov[..., 0, 0], cov[..., 1, 1]], -1).clamp_min(0).sqrt()
    rho = (cov[..., 0, 1] / (sigma[..., 0] * sigma[..., 1])).clamp(-RHO_LIMIT, RHO_LIMIT)
    mean = rotate_points(parts.mean, rotation)
    return torch.cat([mean, sigma, rho[..., None], parts.weight[..., None]], dim=-1)
