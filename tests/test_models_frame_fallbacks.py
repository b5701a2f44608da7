"""The ego-heading frame of a scene where nothing moved: the nearest lane's direction
(shapely as the oracle of the nearest segment), rotation equivariance there, and what stays
unturned without lanes."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import shapely
import torch

from sammp_ext.config import ModelConfig
from sammp_ext.models import build_model
from sammp_ext.models.frame import (
    ego_heading_rotation,
    nearest_lane_direction,
    rotate_mixture,
    rotate_points,
)

SMALL = ModelConfig(feature_size=16, heads=4, n_mix=3, decoder_hidden=16, frame="ego_heading")


def _rotation(angle: float, b: int) -> torch.Tensor:
    c, s = math.cos(angle), math.sin(angle)
    return torch.tensor([[c, -s], [s, c]], dtype=torch.float64).expand(b, 2, 2)


def test_the_nearest_segment_is_shapelys_nearest() -> None:
    g = torch.Generator().manual_seed(3)
    lanes = torch.randn(20, 3, 6, 2, generator=g, dtype=torch.float64) * 10
    mask = torch.rand(20, 3, 6, generator=g) > 0.2
    point = torch.randn(20, 2, generator=g, dtype=torch.float64) * 5
    found = nearest_lane_direction(lanes, mask, point)
    for b in range(20):
        segments = []  # (distance, unit direction) of every segment of two valid points
        for lane, ok in zip(lanes[b].numpy(), mask[b].numpy(), strict=True):
            for i in range(len(lane) - 1):
                if ok[i] and ok[i + 1]:
                    d = shapely.LineString(lane[i : i + 2]).distance(shapely.Point(point[b]))
                    step = lane[i + 1] - lane[i]
                    segments.append((d, step / np.linalg.norm(step)))
        best = min(d for d, _ in segments)
        # the two segments meeting at a nearest vertex are equally near: either is right
        nearest = [u for d, u in segments if d <= best + 1e-9]
        assert min(np.abs(found[b].numpy() - u).max() for u in nearest) < 1e-12


def test_a_scene_without_a_lane_segment_has_no_lane_direction() -> None:
    lanes = torch.zeros(2, 1, 4, 2)
    mask = torch.tensor([[[True, False, True, False]], [[False] * 4]])  # no two in a row
    assert nearest_lane_direction(lanes, mask, torch.zeros(2, 2)).abs().max() == 0
    empty = nearest_lane_direction(torch.zeros(2, 0, 4, 2), torch.zeros(2, 0, 4, dtype=torch.bool),
                                   torch.zeros(2, 2))  # fmt: skip
    assert empty.shape == (2, 2) and empty.abs().max() == 0


def _stopped_scene(b: int = 3, v: int = 3, h: int = 8) -> dict[str, torch.Tensor]:
    """Vehicles standing still (the ego at the origin), two lanes: one along -x through
    (0, 1) near the ego, one along +y 30 m away."""
    g = torch.Generator().manual_seed(11)
    hist = (torch.randn(b, v, 1, 2, generator=g, dtype=torch.float64) * 8).expand(b, v, h, 2)
    hist = hist.clone()
    hist[:, 0] = 0.0
    x = torch.linspace(20, -20, 9, dtype=torch.float64)
    near = torch.stack([x, torch.ones_like(x)], -1)
    far = torch.stack([torch.full_like(x, 30.0), -x], -1)
    lanes = torch.stack([near, far]).expand(b, 2, 9, 2).clone()
    return {
        "hist": hist,
        "hist_mask": torch.ones(b, v, h, dtype=torch.bool),
        "agent_mask": torch.ones(b, v, dtype=torch.bool),
        "lanes": lanes,
        "lane_mask": torch.ones(b, 2, 9, dtype=torch.bool),
    }


def test_a_stopped_scene_is_turned_to_its_nearest_lane() -> None:
    s = _stopped_scene()
    rotation = ego_heading_rotation(s["hist"], s["hist_mask"], s["lanes"], s["lane_mask"])
    # the near lane runs along -x: a quarter turn clockwise takes -x to +y
    expected = torch.tensor([[0.0, -1.0], [1.0, 0.0]], dtype=torch.float64).T
    torch.testing.assert_close(rotation, expected.expand(3, 2, 2))
    # without lanes the stopped scene keeps its orientation (no heading to be had)
    unturned = ego_heading_rotation(s["hist"], s["hist_mask"])
    torch.testing.assert_close(unturned, torch.eye(2, dtype=torch.float64).expand(3, 2, 2))


@pytest.mark.parametrize("angle", [0.4, 2.5, -1.9])
def test_a_stopped_scene_with_lanes_is_rotation_equivariant(angle: float) -> None:
    torch.manual_seed(2)
    model = build_model(dataclasses.replace(SMALL, lanes=True), n_pred=4).double().eval()
    s = _stopped_scene()
    rotation = _rotation(angle, 3)
    turned = {**s, "hist": rotate_points(s["hist"], rotation),
              "lanes": rotate_points(s["lanes"], rotation)}  # fmt: skip
    out, out_turned = model.forecast(**s), model.forecast(**turned)
    torch.testing.assert_close(out_turned, rotate_mixture(out, rotation), atol=1e-8, rtol=1e-7)
