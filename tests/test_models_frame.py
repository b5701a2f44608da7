"""The decoder's mean forms and prior path, and the ego-heading scene frame: hand-worked cases,
scipy's Gaussian density as the oracle of a rotated mixture, and rotation equivariance."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from scipy.stats import multivariate_normal

from sammp_ext.config import ModelConfig
from sammp_ext.errors import ConfigError
from sammp_ext.models import build_model
from sammp_ext.models.frame import ego_heading_rotation, rotate_mixture, rotate_points
from sammp_ext.models.mixture import MEAN, unpack, validate
from sammp_ext.models.sammp import last_velocity

SMALL = ModelConfig(feature_size=16, heads=4, n_mix=3, decoder_hidden=16)


def _rotation(angle: float, b: int = 1) -> torch.Tensor:
    c, s = math.cos(angle), math.sin(angle)
    return torch.tensor([[c, -s], [s, c]], dtype=torch.float64).expand(b, 2, 2)


def _moving_batch(seed: int, b: int = 3, v: int = 4, h: int = 6) -> dict[str, torch.Tensor]:
    """Vehicles moving at 2-10 m per step in random directions, some points and vehicles missing."""
    g = torch.Generator().manual_seed(seed)
    start = torch.randn(b, v, 1, 2, generator=g, dtype=torch.float64) * 20
    step = torch.randn(b, v, 1, 2, generator=g, dtype=torch.float64)
    step = step / step.norm(dim=-1, keepdim=True) * (2 + 8 * torch.rand(b, v, 1, 1, generator=g))
    hist_mask = torch.rand(b, v, h, generator=g) > 0.2
    hist_mask[..., -2:] = True
    agent_mask = torch.rand(b, v, generator=g) > 0.25
    agent_mask[:, 0] = True
    hist = (start + torch.arange(h, dtype=torch.float64)[:, None] * step) * hist_mask[..., None]
    lanes = torch.randn(b, 2, 5, 2, generator=g, dtype=torch.float64) * 20
    return {"hist": hist, "hist_mask": hist_mask, "agent_mask": agent_mask, "lanes": lanes}


def test_last_velocity_averages_the_last_two_steps_and_falls_back_to_one() -> None:
    points = torch.tensor([[0.0, 0.0], [1.0, 2.0], [2.0, 4.0], [3.0, 6.5]])
    full = torch.tensor([True, True, True, True])
    # (p3 - p1) / 2 = (1, 2.25)
    torch.testing.assert_close(last_velocity(points, full), torch.tensor([1.0, 2.25]))
    gap = torch.tensor([True, False, True, True])  # p1 missing: one step, p3 - p2
    torch.testing.assert_close(last_velocity(points, gap), torch.tensor([1.0, 2.5]))
    alone = torch.tensor([False, False, False, True])
    torch.testing.assert_close(last_velocity(points, alone), torch.zeros(2))
    torch.testing.assert_close(
        last_velocity(points, torch.zeros(4, dtype=torch.bool)), torch.zeros(2)
    )


@pytest.mark.parametrize("means", ["cumsum", "direct"])
def test_cumsum_accumulates_and_direct_offsets_the_constant_velocity_path(means: str) -> None:
    """With the decoder's output fixed to o, step t (from 1) is at ``last + 10 t o`` (cumsum)
    or ``last + t v + 10 o`` (direct), v the last two steps' mean displacement."""
    config = dataclasses.replace(SMALL, means=means)
    model = build_model(config, n_pred=4).eval()
    o = torch.tensor([[0.0, 0.05], [0.1, 0.0], [-0.2, 0.0]])  # (M, 2), in 10 m units
    with torch.no_grad():
        model.decoder.out.weight.zero_()
        model.decoder.out.bias.zero_()
        model.decoder.out.bias.view(3, 6)[:, 0:2] = o
    batch = _moving_batch(1)
    batch = {k: v.float() if v.is_floating_point() else v for k, v in batch.items()}
    mean = model.forecast(**batch)[..., MEAN]  # (B, V, T, M, 2)
    hist = batch["hist"]
    velocity = (hist[:, :, -1] - hist[:, :, -3]) / 2  # the last two points are always valid
    velocity = torch.where(
        batch["hist_mask"][:, :, -3, None], velocity, hist[:, :, -1] - hist[:, :, -2]
    )
    t = torch.arange(1, 5, dtype=torch.float32)[:, None, None]  # (T, 1, 1)
    if means == "cumsum":
        expected = hist[:, :, -1, None, None] + 10 * t * o
    else:
        expected = hist[:, :, -1, None, None] + t * velocity[:, :, None, None] + 10 * o
    real = batch["agent_mask"]
    torch.testing.assert_close(mean[real], expected[real], atol=1e-4, rtol=0)


def test_ego_heading_rotation_turns_the_egos_heading_to_plus_y_with_its_fallbacks() -> None:
    h = 16
    t = torch.arange(h, dtype=torch.float64)
    hist = torch.zeros(4, 2, h, 2, dtype=torch.float64)
    hist[0, 0, :, 0] = 2.0 * t  # ego along +x
    hist[1, 0, :, 1] = -0.05 * t  # ego crawling along -y: 0.25 m in its last second, 0.75 m in all
    hist[2, 1, :, 0] = -2.0 * t  # ego stopped, the other vehicle along -x
    # scene 3: everything stopped
    valid = torch.ones(4, 2, h, dtype=torch.bool)
    rotation = ego_heading_rotation(hist, valid)
    expected = [
        [[0.0, -1.0], [1.0, 0.0]],  # +x -> +y: a quarter turn anticlockwise
        [[-1.0, 0.0], [0.0, -1.0]],  # -y -> +y: a half turn (the whole history's heading)
        [[0.0, 1.0], [-1.0, 0.0]],  # -x -> +y: the scene's direction
        [[1.0, 0.0], [0.0, 1.0]],  # no heading: identity
    ]
    torch.testing.assert_close(rotation, torch.tensor(expected, dtype=torch.float64))
    heading = hist[0, 0, -1] - hist[0, 0, -6]
    torch.testing.assert_close(rotation[0] @ heading, torch.tensor([0.0, heading.norm()]).double())


@pytest.mark.parametrize("moved", [0.99, 1.0, 1.01])
def test_the_last_second_heading_needs_at_least_1_m(moved: float) -> None:
    """The ego drives 20 m along +y, stops a step, then moves ``moved`` m along +x in its
    last four steps (its last second holds no other motion). From 1 m on (``>=``) the last
    second's heading (+x) wins: a quarter turn; below, the whole history's (moved, 20)."""
    h = 16
    ego = torch.zeros(h, 2, dtype=torch.float64)
    ego[:11, 1] = torch.linspace(-20.0, 0.0, 11, dtype=torch.float64)  # points 0 .. 10
    ego[12:, 0] = moved * torch.arange(1, 5, dtype=torch.float64) / 4  # points 12 .. 15
    hist = torch.zeros(1, 2, h, 2, dtype=torch.float64)
    hist[0, 0] = ego
    hist[0, 1, :, 1] = 5.0  # a stopped neighbour
    rotation = ego_heading_rotation(hist, torch.ones(1, 2, h, dtype=torch.bool))[0]
    if moved >= 1.0:
        expected = [[0.0, -1.0], [1.0, 0.0]]
    else:
        ux, uy = moved / math.hypot(moved, 20.0), 20.0 / math.hypot(moved, 20.0)
        expected = [[uy, -ux], [ux, uy]]
    torch.testing.assert_close(rotation, torch.tensor(expected, dtype=torch.float64))


def test_rotated_mixture_has_the_density_of_the_rotated_gaussians() -> None:
    """Oracle: scipy's density of ``N(R mu, R S R^T)`` at ``R x`` equals the original's at x."""
    g = torch.Generator().manual_seed(4)
    mix = torch.cat(
        [
            torch.randn(2, 3, 2, generator=g, dtype=torch.float64) * 5,
            0.5 + torch.rand(2, 3, 2, generator=g, dtype=torch.float64) * 3,
            torch.rand(2, 3, 1, generator=g, dtype=torch.float64) * 1.8 - 0.9,
            torch.softmax(torch.randn(2, 3, 1, generator=g, dtype=torch.float64), dim=1),
        ],
        dim=-1,
    ).unsqueeze(0)  # (1, T=2, M=3, 6)
    rotation = _rotation(2.1)
    turned = rotate_mixture(mix, rotation)
    validate(turned)
    x = np.array([1.0, -2.0])
    rx = rotation[0].numpy() @ x
    p, q = unpack(mix[0]), unpack(turned[0])
    for t in range(2):
        for m in range(3):
            sx, sy = q.sigma[t, m].tolist()
            cov = [[sx * sx, q.rho[t, m] * sx * sy], [q.rho[t, m] * sx * sy, sy * sy]]
            rotated_pdf = multivariate_normal(q.mean[t, m].numpy(), np.array(cov, dtype=float)).pdf(
                rx
            )
            sx, sy = p.sigma[t, m].tolist()
            cov = [[sx * sx, p.rho[t, m] * sx * sy], [p.rho[t, m] * sx * sy, sy * sy]]
            pdf = multivariate_normal(p.mean[t, m].numpy(), np.array(cov, dtype=float)).pdf(x)
            assert rotated_pdf == pytest.approx(pdf, rel=1e-9)
    torch.testing.assert_close(q.weight, p.weight)
    torch.testing.assert_close(rotate_mixture(turned, rotation.transpose(-1, -2)), mix)


@pytest.mark.parametrize("means", ["cumsum", "direct"])
@pytest.mark.parametrize("lanes", [False, True])
def test_under_ego_heading_rotating_every_input_rotates_every_output(
    means: str, lanes: bool
) -> None:
    config = dataclasses.replace(SMALL, means=means, lanes=lanes, frame="ego_heading")
    torch.manual_seed(5)
    model = build_model(config, n_pred=5).double().eval()
    batch = _moving_batch(6)
    rotation = _rotation(0.9, 3)
    turned = {**batch, "hist": rotate_points(batch["hist"], rotation)}
    turned["lanes"] = rotate_points(batch["lanes"], rotation)
    out, out_turned = model.forecast(**batch), model.forecast(**turned)
    real = batch["agent_mask"]
    expected = rotate_mixture(out, rotation)
    torch.testing.assert_close(out_turned[real], expected[real], atol=1e-8, rtol=1e-7)
    # The world frame is not rotation equivariant: the property is the frame's doing.
    world = build_model(dataclasses.replace(config, frame="world"), n_pred=5).double().eval()
    world.load_state_dict(model.state_dict())
    gap = (world.forecast(**turned) - rotate_mixture(world.forecast(**batch), rotation))[real][
        ..., MEAN
    ]
    assert gap.abs().max() > 1e-3


def test_a_bad_frame_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="model.frame"):
        build_model(dataclasses.replace(SMALL, frame="north_up"))  # type: ignore[arg-type]
