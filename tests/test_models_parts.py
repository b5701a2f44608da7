"""SAMMP's parts against independent oracles: nn.LSTM, a per-head loop, the paper's formulas."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from sammp_ext.errors import ConfigError, DataError
from sammp_ext.models import (
    LSTM,
    LaneEncoder,
    MixtureDecoder,
    MultiHeadSelfAttention,
    RepeatedInputLSTM,
    TrajectoryEncoder,
)
from sammp_ext.models.features import POINT_CHANNELS, point_features
from sammp_ext.models.frame import last_position
from sammp_ext.models.mixture import RHO_LIMIT, unpack, validate
from sammp_ext.models.packing import Packing


@pytest.fixture(autouse=True)
def _seed() -> None:
    torch.manual_seed(0)


def _nn_lstm_like(mine: LSTM | RepeatedInputLSTM) -> nn.LSTM:
    """An ``nn.LSTM`` with ``mine``'s weights; the bias split at random between its two biases."""
    ref = nn.LSTM(mine.weight_ih.shape[1], mine.hidden_size)
    bias = mine.bias.detach()
    split = torch.rand_like(bias)  # nn.LSTM's two biases only matter through their sum
    state = {"weight_ih_l0": mine.weight_ih.detach(), "weight_hh_l0": mine.weight_hh.detach()}
    ref.load_state_dict(state | {"bias_ih_l0": bias * split, "bias_hh_l0": bias * (1 - split)})
    return ref


def _assert_same_gradients(
    mine: nn.Module, ref: nn.LSTM, x: torch.Tensor, out: torch.Tensor, expected: torch.Tensor
) -> None:
    (gx_mine, *g_mine) = torch.autograd.grad(out.square().sum(), [x, *mine.parameters()])
    (gx_ref, g_ih, g_hh, g_bias, _) = torch.autograd.grad(
        expected.square().sum(), [x, *ref.parameters()]
    )
    for got, want in zip([gx_mine, *g_mine], [gx_ref, g_ih, g_hh, g_bias], strict=True):
        torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("n", [1, 2, 25, 50])
def test_repeated_input_lstm_equals_nn_lstm_on_the_repeated_sequence(n: int) -> None:
    mine = RepeatedInputLSTM(12, 16)
    ref = _nn_lstm_like(mine)
    x = torch.randn(7, 12, requires_grad=True)
    out = mine(x, n)
    expected, _ = ref(x.unsqueeze(0).expand(n, 7, 12))
    assert out.shape == (n, 7, 16)
    torch.testing.assert_close(out, expected, atol=1e-5, rtol=0)
    _assert_same_gradients(mine, ref, x, out, expected)


@pytest.mark.parametrize("steps", [1, 16])
def test_sequence_lstm_equals_nn_lstm(steps: int) -> None:
    mine = LSTM(5, 8)
    ref = _nn_lstm_like(mine)
    x = torch.randn(steps, 6, 5, requires_grad=True) * 3
    out = mine(x)
    expected, _ = ref(x)
    torch.testing.assert_close(out, expected, atol=1e-5, rtol=0)
    _assert_same_gradients(mine, ref, x, out, expected)


@pytest.mark.slow
def test_lstm_backward_passes_gradcheck() -> None:
    seq, rep = LSTM(3, 4).double(), RepeatedInputLSTM(3, 4).double()
    xs = torch.randn(5, 2, 3, dtype=torch.double, requires_grad=True)
    x = torch.randn(2, 3, dtype=torch.double, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x, *_: seq(x), (xs, *seq.parameters()))
    assert torch.autograd.gradcheck(lambda x, *_: rep(x, 6), (x, *rep.parameters()))


def _oracle_attention(
    att: MultiHeadSelfAttention,
    x: torch.Tensor,
    mask: torch.Tensor,
    ext: torch.Tensor | None = None,
    ext_mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """The paper's layer written per scene, per query, per head, over the real keys only."""
    d = x.shape[-1]
    dk = d // att.heads
    wq, wk, wv = att.qkv.weight.split(d)
    bq, bk, bv = att.qkv.bias.split(d)
    out = x.clone()
    for b in range(x.shape[0]):
        keys = x[b, mask[b]]
        ext_keys = ext[b, ext_mask[b]] if ext is not None and ext_mask is not None else None
        for i in range(x.shape[1]):
            heads = []
            for h in range(att.heads):
                rows = slice(h * dk, (h + 1) * dk)
                q = x[b, i] @ wq[rows].T + bq[rows]
                k = keys @ wk[rows].T + bk[rows]
                v = keys @ wv[rows].T + bv[rows]
                if ext_keys is not None and att.kv_ext is not None:
                    wke, wve = att.kv_ext.weight.split(d)
                    bke, bve = att.kv_ext.bias.split(d)
                    k = torch.cat([k, ext_keys @ wke[rows].T + bke[rows]])
                    v = torch.cat([v, ext_keys @ wve[rows].T + bve[rows]])
                if k.shape[0] == 0:
                    heads.append(torch.zeros(dk))
                    continue
                heads.append(torch.softmax(k @ q / math.sqrt(dk), 0) @ v)
            out[b, i] = x[b, i] + att.out(torch.cat(heads))
    return out


def test_attention_equals_a_per_head_per_query_oracle_with_masks() -> None:
    att = MultiHeadSelfAttention(16, 4)
    x = torch.randn(3, 5, 16)
    mask = torch.tensor([[1, 1, 0, 1, 0], [0, 0, 0, 0, 0], [1, 0, 0, 0, 0]], dtype=torch.bool)
    torch.testing.assert_close(att(x, mask), _oracle_attention(att, x, mask), atol=1e-5, rtol=0)


def test_lane_attention_equals_the_concatenated_keys_oracle() -> None:
    att = MultiHeadSelfAttention(16, 4, external=True)
    x, ext = torch.randn(3, 4, 16), torch.randn(3, 6, 16)
    mask = torch.tensor([[1, 1, 0, 1], [1, 0, 0, 0], [0, 0, 0, 0]], dtype=torch.bool)
    ext_mask = torch.rand(3, 6) > 0.4
    ext_mask[0] = False
    got = att(x, mask, ext, ext_mask)
    expected = _oracle_attention(att, x, mask, ext, ext_mask)
    torch.testing.assert_close(got, expected, atol=1e-5, rtol=0)
    assert torch.isfinite(got).all()


def test_lane_attention_with_every_lane_masked_is_exactly_the_vehicle_only_layer() -> None:
    base = MultiHeadSelfAttention(32, 8, layer_norm=True)
    lane = MultiHeadSelfAttention(32, 8, external=True, layer_norm=True)
    missing, unexpected = lane.load_state_dict(base.state_dict(), strict=False)
    assert set(missing) == {"kv_ext.weight", "kv_ext.bias"} and not unexpected
    x, mask = torch.randn(4, 7, 32), torch.rand(4, 7) > 0.3
    ext = torch.randn(4, 5, 32) * 100  # large lane features: any leak would show
    expected = base(x, mask)
    assert torch.equal(lane(x, mask, ext, torch.zeros(4, 5, dtype=torch.bool)), expected)
    assert torch.equal(lane(x, mask, ext[:, :0], torch.zeros(4, 0, dtype=torch.bool)), expected)
    assert torch.equal(lane(x, mask), expected)


def test_attention_over_extra_leading_axes_is_per_slice() -> None:
    att = MultiHeadSelfAttention(16, 2)
    x, mask = torch.randn(6, 3, 5, 16), torch.rand(3, 5) > 0.3  # (T, B, V, D), mask (B, V)
    per_step = torch.stack([att(x[t], mask) for t in range(6)])
    torch.testing.assert_close(att(x, mask), per_step, atol=1e-6, rtol=0)


def test_padded_query_rows_attend_to_nothing_and_stay_finite() -> None:
    att = MultiHeadSelfAttention(8, 2)
    x = torch.randn(1, 3, 8, requires_grad=True)
    out = att(x, torch.zeros(1, 3, dtype=torch.bool))
    torch.testing.assert_close(out, x + att.out.bias, atol=1e-6, rtol=0)
    out.sum().backward()
    assert x.grad is not None and torch.isfinite(x.grad).all()


def test_attention_rejects_heads_that_do_not_divide_the_width() -> None:
    with pytest.raises(ConfigError, match="model.heads"):
        MultiHeadSelfAttention(10, 4)


@pytest.mark.parametrize(
    ("option", "value"), [("means", "cumulative"), ("sigmas", "log"), ("sigma_floor", "hard")]
)
def test_decoder_refuses_an_unknown_form_as_a_config_error(option: str, value: str) -> None:
    with pytest.raises(ConfigError, match=f"{option}: expected"):
        MixtureDecoder(8, 16, 3, sigma_min=0.1, scale_m=10.0, **{option: value})


@pytest.mark.parametrize("floor", ["clamp", "soft"])
@pytest.mark.parametrize("sigmas", ["direct", "cumsum"])
def test_decoder_applies_the_papers_activations_in_metres(floor: str, sigmas: str) -> None:
    dec = MixtureDecoder(8, 16, 3, sigma_min=0.1, scale_m=10.0, sigma_floor=floor, sigmas=sigmas)  # type: ignore[arg-type]
    x, origin = torch.randn(4, 5, 8), torch.randn(5, 2) * 30  # (T, N, D), (N, 2)
    o = dec.out(dec.hidden(x)).view(4, 5, 3, 6).double()
    mix = unpack(dec(x, origin).double())
    # Means: the per-step displacements 10 * o12 summed up to each step, by a Python loop.
    position = origin.double()[:, None].expand(5, 3, 2)
    for t in range(4):
        position = position + 10 * o[t, ..., 0:2]
        torch.testing.assert_close(mix.mean[t], position, atol=1e-5, rtol=1e-6)
    if sigmas == "direct":
        sigma = 10 * torch.exp(o[..., 2:4] / 2)
    else:  # increments of 0.1 exp(o / 2) summed step by step, by a Python loop
        steps, total = [], torch.zeros_like(o[0, ..., 2:4])
        for t in range(4):
            total = total + 0.1 * torch.exp(o[t, ..., 2:4] / 2)
            steps.append(total)
        sigma = torch.stack(steps)
    if floor == "clamp":
        expected_sigma = torch.maximum(sigma, torch.tensor(0.1).double())
    else:  # the floor added: sigma_min + scale exp(o / 2), above it everywhere
        expected_sigma = 0.1 + sigma
    torch.testing.assert_close(mix.sigma, expected_sigma, rtol=1e-6, atol=1e-6)  # float32 sums
    torch.testing.assert_close(mix.rho, RHO_LIMIT * torch.tanh(o[..., 4]))
    w = torch.exp(o[..., 5])
    torch.testing.assert_close(mix.weight, w / w.sum(-1, keepdim=True))


def test_decoder_clips_sigma_and_keeps_rho_strictly_inside_the_unit_interval() -> None:
    dec = MixtureDecoder(4, 4, 2, sigma_min=0.25, scale_m=1.0)
    with torch.no_grad():
        last = dec.out
        last.weight.zero_()
        last.bias.view(2, 6)[:, 2:4] = -50.0  # sigma = exp(-25): far below the floor
        last.bias.view(2, 6)[0, 4] = 100.0  # tanh saturates to exactly 1.0 in float32
        last.bias.view(2, 6)[1, 4] = -100.0
    mix = dec(torch.randn(3, 4), torch.zeros(2))
    validate(mix)
    assert (unpack(mix).sigma == 0.25).all()
    rho = unpack(mix).rho
    assert (rho[:, 0] < 1).all() and (rho[:, 1] > -1).all()
    assert (1 - rho.double() ** 2 > 1e-7).all()


def test_validate_names_the_broken_invariant() -> None:
    good = torch.tensor([0.0, 0.0, 1.0, 1.0, 0.0, 1.0]).view(1, 1, 6)
    validate(good)
    for index, value, message in [(2, 0.0, "sigma"), (4, 1.0, "rho"), (5, 0.5, "sum to 1")]:
        bad = good.clone()
        bad[..., index] = value
        with pytest.raises(DataError, match=message):
            validate(bad)
    with pytest.raises(DataError, match="expected shape"):
        unpack(torch.zeros(3, 5))


def test_point_features_zero_missing_points_whatever_they_hold() -> None:
    points = torch.tensor([[[10.0, -20.0], [float("nan"), 3.0], [0.0, 0.0], [4.0, 1.0]]])
    valid = torch.tensor([[True, False, True, True]])
    feats = point_features(points, valid, 10.0, 2.0)
    # x / 10, y / 10, displacement from the previous point / 2 (0 without one), validity
    expected = torch.tensor(
        [
            [
                [1.0, -2.0, 0.0, 0.0, 1.0],
                [0.0, 0.0, 0.0, 0.0, 0.0],
                [0.0, 0.0, 0.0, 0.0, 1.0],
                [0.4, 0.1, 2.0, 0.5, 1.0],
            ]
        ]
    )
    assert torch.equal(feats, expected)


def test_point_feature_displacements_do_not_depend_on_where_the_track_is() -> None:
    points = torch.randn(3, 6, 2) * 20
    valid = torch.rand(3, 6) > 0.3
    moved = point_features(points + torch.tensor([35.0, -12.0]), valid, 10.0, 2.0)
    torch.testing.assert_close(moved[..., 2:], point_features(points, valid, 10.0, 2.0)[..., 2:])


def test_trajectory_encoder_is_a_causal_conv1d_then_the_lstms_final_state() -> None:
    enc = TrajectoryEncoder(8)
    x = torch.randn(4, 6, POINT_CHANNELS)
    conv = torch.relu(enc.conv(nn.functional.pad(x.transpose(1, 2), (2, 0))))  # (N, D, H)
    ref = _nn_lstm_like(enc.lstm)
    _, (h, _) = ref(conv.permute(2, 0, 1))
    torch.testing.assert_close(enc(x), h[-1], atol=1e-5, rtol=0)


def test_trajectory_encoder_accepts_any_history_length_and_reads_every_point() -> None:
    enc = TrajectoryEncoder(8)
    x = torch.randn(4, 6, POINT_CHANNELS)
    full = enc(x)
    assert full.shape == (4, 8)
    for h in (1, 2, 3):
        assert enc(x[:, :h]).shape == (4, 8)
    for t in (0, 5):  # the first and the current point both matter
        moved = x.clone()
        moved[:, t, :2] += 1.0
        assert (enc(moved) - full).abs().amax(-1).min() > 1e-6


def test_lane_encoder_reads_the_centerline_in_both_directions() -> None:
    enc = LaneEncoder(8)
    lanes = torch.randn(3, 5, POINT_CHANNELS)
    out = enc(lanes)
    assert out.shape == (3, 8)
    # The backward half at point 0 of the reversed lane is the forward half's mirror image.
    mirror = LaneEncoder(8)
    swapped = {
        k.removesuffix("_reverse") if k.endswith("_reverse") else k + "_reverse": w
        for k, w in enc.state_dict().items()
    }
    mirror.load_state_dict(swapped)
    flipped = mirror(lanes.flip(1))
    torch.testing.assert_close(flipped[:, 4:], out[:, :4], atol=1e-6, rtol=0)
    torch.testing.assert_close(flipped[:, :4], out[:, 4:], atol=1e-6, rtol=0)
    with pytest.raises(ConfigError, match="even"):
        LaneEncoder(7)


def test_last_position_takes_the_last_valid_point() -> None:
    points = torch.arange(24, dtype=torch.float32).view(3, 4, 2)
    points[2] = float("nan")  # a vehicle with no valid point: whatever it holds
    valid = torch.tensor([[1, 1, 1, 1], [1, 1, 0, 0], [0, 0, 0, 0]], dtype=torch.bool)
    expected = torch.tensor([[6.0, 7.0], [10.0, 11.0], [0.0, 0.0]])
    assert torch.equal(last_position(points, valid), expected)


def test_packing_round_trip_puts_rows_back_in_place() -> None:
    mask = torch.tensor([[True, False, True], [False, False, True]])
    packing = Packing(mask)
    x = torch.arange(6 * 2, dtype=torch.float32).view(6, 2)
    packed = packing.pack(x)
    assert torch.equal(packed, x[[0, 2, 5]])
    fill = torch.tensor([-1.0, -2.0])
    back = packing.unpack(packed, fill=fill)
    assert torch.equal(back[[0, 2, 5]], packed) and (back[[1, 3, 4]] == fill).all()
    dense = Packing(torch.ones(2, 3, dtype=torch.bool))
    assert dense.pack(x) is x and dense.unpack(x) is x
