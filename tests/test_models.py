"""The assembled SAMMP and lane variant: masks, frames, equivariance, sizes, exact lane fallback."""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from sammp_ext.config import ModelConfig
from sammp_ext.errors import ConfigError, DataError
from sammp_ext.models import SAMMP, build_model
from sammp_ext.models.mixture import MEAN, SIGMA, unpack, validate

SMALL = ModelConfig(feature_size=16, heads=4, n_mix=3, decoder_hidden=16)
LANES = dataclasses.replace(SMALL, lanes=True)
H, P = 6, 5
ATOL = 2e-5


def _model(config: ModelConfig, seed: int = 0, n_pred: int = 4) -> SAMMP:
    torch.manual_seed(seed)
    return build_model(config, n_pred=n_pred).eval()


def _batch(seed: int, b: int, v: int, n_lanes: int = 3, h: int = H) -> dict[str, torch.Tensor]:
    """A random batch: positions within ~50 m, some missing points, some padding everywhere."""
    g = torch.Generator().manual_seed(seed)
    hist_mask = torch.rand(b, v, h, generator=g) > 0.2
    hist_mask[..., -1] = True
    agent_mask = torch.rand(b, v, generator=g) > 0.25
    agent_mask[:, 0] = True
    lane_mask = torch.rand(b, n_lanes, P, generator=g) > 0.2
    return {
        "hist": torch.randn(b, v, h, 2, generator=g) * 20 * hist_mask.unsqueeze(-1),
        "hist_mask": hist_mask,
        "agent_mask": agent_mask,
        "lanes": torch.randn(b, n_lanes, P, 2, generator=g) * 20 * lane_mask.unsqueeze(-1),
        "lane_mask": lane_mask,
    }


models = st.sampled_from(
    [
        SMALL,
        LANES,
        dataclasses.replace(LANES, layer_norm=True),
        dataclasses.replace(SMALL, second_attention=False),
    ]
)


@pytest.mark.slow
@settings(max_examples=15, deadline=None)
@given(config=models, seed=st.integers(0, 2**16), v=st.integers(1, 8), data=st.data())
def test_equivariant_to_any_permutation_of_vehicles_and_invariant_to_lane_order(
    config: ModelConfig, seed: int, v: int, data: st.DataObject
) -> None:
    model = _model(config, seed)
    batch = _batch(seed, 2, v)
    perm = torch.tensor(data.draw(st.permutations(range(v))))
    lane_perm = torch.tensor(data.draw(st.permutations(range(3))))
    out = model.forecast(**batch)
    permuted = dict(batch)
    for key in ("hist", "hist_mask", "agent_mask"):
        permuted[key] = batch[key][:, perm]
    for key in ("lanes", "lane_mask"):
        permuted[key] = batch[key][:, lane_perm]
    torch.testing.assert_close(model.forecast(**permuted), out[:, perm], atol=ATOL, rtol=0)


@pytest.mark.slow
@settings(max_examples=15, deadline=None)
@given(
    config=models,
    seed=st.integers(0, 2**16),
    v=st.integers(1, 6),
    extra=st.integers(1, 4),
    extra_lanes=st.integers(0, 3),
    data=st.data(),
)
def test_padding_vehicles_and_lanes_do_not_change_real_outputs(
    config: ModelConfig, seed: int, v: int, extra: int, extra_lanes: int, data: st.DataObject
) -> None:
    model = _model(config, seed)
    batch = _batch(seed, 2, v)
    out = model.forecast(**batch)
    # Garbage padding (huge values, "valid" history points) inserted at random places.
    junk = _batch(seed + 1, 2, extra + extra_lanes, n_lanes=extra_lanes)
    order = torch.tensor(data.draw(st.permutations(range(v + extra))))
    padded = {
        "hist": torch.cat([batch["hist"], junk["hist"][:, :extra] * 1e3], 1)[:, order],
        "hist_mask": torch.cat([batch["hist_mask"], junk["hist_mask"][:, :extra]], 1)[:, order],
        "agent_mask": torch.cat([batch["agent_mask"], torch.zeros(2, extra, dtype=torch.bool)], 1)[
            :, order
        ],
        "lanes": torch.cat([batch["lanes"], junk["lanes"] * 1e3], 1),
        "lane_mask": torch.cat([batch["lane_mask"], torch.zeros_like(junk["lane_mask"])], 1),
    }
    got = model.forecast(**padded)
    real = batch["agent_mask"]
    where = torch.argsort(order)[:v]  # position of each original vehicle after the shuffle
    torch.testing.assert_close(got[:, where][real], out[real], atol=ATOL, rtol=0)
    validate(got)


@pytest.mark.slow
@settings(max_examples=12, deadline=None)
@given(
    config=st.sampled_from([SMALL, LANES, dataclasses.replace(LANES, dropout=0.3)]),
    v=st.integers(1, 40),
    n_pred=st.integers(1, 50),
    b=st.integers(1, 3),
    seed=st.integers(0, 2**16),
)
def test_any_scene_size_and_horizon_gives_a_valid_mixture_and_finite_gradients(
    config: ModelConfig, v: int, n_pred: int, b: int, seed: int
) -> None:
    model = _model(config, seed).train()
    batch = _batch(seed, b, v)
    out = model.forecast(**batch, n_pred=n_pred)
    assert out.shape == (b, v, n_pred, 3, 6)
    validate(out)
    mix = unpack(out)
    assert (mix.sigma >= SMALL.sigma_min).all()
    out.sum().backward()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)


def _grad_wrt(model: SAMMP, batch: dict[str, torch.Tensor], key: str) -> torch.Tensor:
    leaf = batch[key].clone().requires_grad_(True)
    out = model.forecast(**{**batch, key: leaf})
    out[batch["agent_mask"]].sum().backward()
    assert leaf.grad is not None
    return leaf.grad


def test_padding_has_exactly_zero_influence_on_real_vehicles() -> None:
    model = _model(LANES)
    batch = _batch(3, 3, 6)
    grad = _grad_wrt(model, batch, "hist")
    real = batch["agent_mask"]
    assert (grad[~real] == 0).all()
    assert (grad[real].abs().sum((-1, -2)) > 0).all()
    assert (grad[~batch["hist_mask"]] == 0).all()  # missing points are not read
    lane_grad = _grad_wrt(model, batch, "lanes")
    assert (lane_grad[~batch["lane_mask"]] == 0).all()
    assert lane_grad[batch["lane_mask"]].abs().sum() > 0


def test_missing_points_are_ignored_whatever_they_hold() -> None:
    model = _model(LANES)
    batch = _batch(4, 2, 5)
    dirty = dict(batch)
    for junk in (1e6, float("nan")):
        dirty["hist"] = torch.where(batch["hist_mask"].unsqueeze(-1), batch["hist"], junk)
        dirty["lanes"] = torch.where(batch["lane_mask"].unsqueeze(-1), batch["lanes"], -junk)
        assert torch.equal(model.forecast(**dirty), model.forecast(**batch))


def test_lane_variant_with_no_lane_is_exactly_the_base_model() -> None:
    base, lane = _model(SMALL, seed=1), _model(LANES, seed=2)
    missing, unexpected = lane.load_state_dict(base.state_dict(), strict=False)
    assert not unexpected
    assert missing and all(k.startswith(("lane_encoder.", "interactor.kv_ext.")) for k in missing)
    batch = _batch(5, 3, 7)
    expected = base.forecast(**batch)
    no_lanes = {**batch, "lane_mask": torch.zeros_like(batch["lane_mask"])}
    assert torch.equal(lane.forecast(**no_lanes), expected)
    assert torch.equal(lane.forecast(**{**batch, "lanes": None, "lane_mask": None}), expected)
    empty = {**batch, "lanes": batch["lanes"][:, :0], "lane_mask": batch["lane_mask"][:, :0]}
    assert torch.equal(lane.forecast(**empty), expected)
    # ...and the lanes do change the forecast when present; the base model ignores them.
    assert not torch.allclose(lane.forecast(**batch), expected)
    assert torch.equal(base.forecast(**no_lanes), expected)


def test_lone_vehicles_empty_scenes_and_no_lanes_never_give_nan() -> None:
    model = _model(LANES)
    batch = _batch(6, 4, 5)
    batch["agent_mask"][0] = torch.tensor([True, False, False, False, False])  # alone
    batch["agent_mask"][1] = False  # a fully padded scene
    batch["lane_mask"][2] = False  # a scene without lanes
    batch["hist_mask"][3, 0] = False  # a real vehicle with no valid history point
    out = model.forecast(**batch)
    validate(out)
    out.sum().backward()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)
    vehicle_keys = ("hist", "hist_mask", "agent_mask")
    alone = {k: t[:1, :1] if k in vehicle_keys else t[:1] for k, t in batch.items()}
    torch.testing.assert_close(model.forecast(**alone)[0, 0], out[0, 0], atol=ATOL, rtol=0)
    no_vehicle = {k: t[:, :0] if k in vehicle_keys else t for k, t in batch.items()}
    assert model.forecast(**no_vehicle).shape == (4, 0, 4, 3, 6)


def test_a_constant_decoder_output_is_constant_velocity_from_the_last_observed_position() -> None:
    """Means accumulate per-step displacements: with the decoder's output fixed, step t (from
    1) is at ``last + t * displacement``. The old absolute-offset decoder put every step at
    ``last + offset``, so it had to learn each step's distance separately (the demo's
    training failure, docs/model.md)."""
    model = _model(SMALL)
    with torch.no_grad():
        last = model.decoder.out
        last.weight.zero_()
        last.bias.zero_()
        last.bias.view(3, 6)[:, 0] = torch.tensor([0.0, 0.1, -0.2])  # x steps / scale
        last.bias.view(3, 6)[:, 1] = torch.tensor([0.05, 0.0, 0.0])
    batch = _batch(7, 2, 4)
    batch["hist_mask"][0, 1, -2:] = False  # vehicle whose last point is missing
    batch["hist"][0, 1, -2:] = 0.0
    mean = model.forecast(**batch)[..., MEAN]  # (B, V, T, M, 2)
    last_seen = batch["hist"][:, :, -1].clone()
    last_seen[0, 1] = batch["hist"][0, 1, -3]
    step = torch.tensor([[0.0, 0.5], [1.0, 0.0], [-2.0, 0.0]])  # times input_scale_m = 10
    t = torch.arange(1, 5, dtype=torch.float32)[:, None, None]  # (T, 1, 1)
    expected = last_seen[:, :, None, None] + t * step  # (B, V, T, M, 2)
    real = batch["agent_mask"]
    torch.testing.assert_close(mean[real], expected[real], atol=1e-5, rtol=0)


def test_forecast_scales_with_the_input_scale() -> None:
    """Positions x k with both input scales x k give means and sigmas x k (below the clip
    floor)."""
    tiny_floor = dataclasses.replace(LANES, sigma_min=1e-6)
    a = _model(tiny_floor)
    b = SAMMP(dataclasses.replace(tiny_floor, input_scale_m=30.0), n_pred=4, step_scale_m=6.0)
    b.load_state_dict(a.state_dict())
    b.eval()
    batch = _batch(8, 2, 5)
    scaled = {**batch, "hist": batch["hist"] * 3, "lanes": batch["lanes"] * 3}
    out_a, out_b = a.forecast(**batch), b.forecast(**scaled)
    torch.testing.assert_close(out_b[..., MEAN], 3 * out_a[..., MEAN], atol=1e-4, rtol=1e-5)
    torch.testing.assert_close(out_b[..., SIGMA], 3 * out_a[..., SIGMA], atol=1e-4, rtol=1e-5)
    torch.testing.assert_close(out_b[..., 4:], out_a[..., 4:], atol=1e-5, rtol=0)


def test_named_parts_and_default_horizon() -> None:
    model = build_model(LANES, n_pred=7)
    for name in (
        "encoder",
        "lane_encoder",
        "interactor",
        "predictor",
        "forecast_attention",
        "decoder",
    ):
        assert isinstance(getattr(model, name), torch.nn.Module)
    no_second = build_model(dataclasses.replace(SMALL, second_attention=False))
    assert no_second.forecast_attention is None
    batch = _batch(9, 1, 2)
    assert model.forecast(**batch).shape == (1, 2, 7, 3, 6)
    assert build_model(ModelConfig()).decoder.n_mix == 6


@pytest.mark.parametrize(
    ("change", "key"),
    [
        ({"heads": 5}, "model.heads"),
        ({"lanes": True, "feature_size": 15, "heads": 5}, "model.feature_size"),
        ({"sigma_min": 0.0}, "model.sigma_min"),
        ({"dropout": 1.0}, "model.dropout"),
        ({"input_scale_m": -1.0}, "model.input_scale_m"),
    ],
)
def test_bad_config_is_a_config_error_naming_the_key(change: dict, key: str) -> None:
    with pytest.raises(ConfigError, match=key):
        build_model(dataclasses.replace(SMALL, **change))


def test_bad_inputs_are_data_errors_naming_the_argument() -> None:
    model = _model(LANES)
    batch = _batch(10, 2, 3)
    cases: list[tuple[dict[str, Any], str]] = [
        ({"hist": batch["hist"][..., :1]}, "hist"),
        ({"hist_mask": batch["hist_mask"].float()}, "hist_mask"),
        ({"agent_mask": batch["agent_mask"][:, :2]}, "agent_mask"),
        ({"lanes": batch["lanes"][:1]}, "lanes"),
        ({"lane_mask": batch["lane_mask"][..., :2]}, "lane_mask"),
        ({"n_pred": 0}, "n_pred"),
    ]
    for change, name in cases:
        with pytest.raises(DataError, match=f"{name}: expected"):
            model.forecast(**(batch | change))
