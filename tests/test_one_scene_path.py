"""The path without autograd (``torch.inference_mode``, ``no_grad``: ``Forecaster``, evaluation)
forecasts what the training path forecasts, to float rounding: its lean LSTM loop, torch's
LSTM kernel where ``model.lstm = "auto"`` picks it, the kept scaled weights, the two-op
softmax and the skipped placeholder. And the kept weights follow the parameters."""

from __future__ import annotations

import copy
import dataclasses

import pytest
import torch

from sammp_ext.config import ModelConfig
from sammp_ext.models import build_model
from sammp_ext.models.attention import MultiHeadSelfAttention
from sammp_ext.models.lstm import TORCH_BELOW_ROWS, RepeatedInputLSTM

pytestmark = pytest.mark.usefixtures("one_thread")

SIZES = ModelConfig(feature_size=32, heads=4, n_mix=3, decoder_hidden=24)


def _scene(v: int, *, padded: bool = False, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    hist = torch.cumsum(torch.randn(1, v, 8, 2, generator=g), dim=2) * 3
    hist_mask = torch.ones(1, v, 8, dtype=torch.bool)
    hist_mask[:, 1:, :2] = False  # some short histories
    hist = torch.where(hist_mask[..., None], hist, 0.0)
    agent_mask = torch.ones(1, v, dtype=torch.bool)
    if padded and v > 1:
        agent_mask[:, -1] = False
    lanes = torch.randn(1, 3, 6, 2, generator=g) * 10
    lane_mask = torch.ones(1, 3, 6, dtype=torch.bool)
    lane_mask[:, 2, 4:] = False
    return {
        "hist": hist,
        "hist_mask": hist_mask,
        "agent_mask": agent_mask,
        "lanes": lanes,
        "lane_mask": lane_mask,
    }


@pytest.mark.parametrize("v", [1, 5, 30])
@pytest.mark.parametrize("lanes", [False, True], ids=["base", "lanes"])
@pytest.mark.parametrize("frame", ["world", "ego_heading"])
@pytest.mark.parametrize("lstm", ["auto", "fused"])
def test_the_path_without_autograd_forecasts_what_the_training_path_does(
    v: int, lanes: bool, frame: str, lstm: str
) -> None:
    torch.manual_seed(1)
    config = dataclasses.replace(SIZES, lanes=lanes, frame=frame, lstm=lstm)  # type: ignore[arg-type]
    model = build_model(config, n_pred=6).eval()
    for padded in (False, True):
        scene = _scene(v, padded=padded, seed=v)
        standard = model.forecast(**scene)  # autograd on: the training path
        assert standard.requires_grad
        with torch.inference_mode():
            fast = model.forecast(**scene)
        with torch.no_grad():
            fast_no_grad = model.forecast(**scene)
        torch.testing.assert_close(fast, standard.detach(), atol=2e-5, rtol=1e-5)
        torch.testing.assert_close(fast_no_grad, fast, atol=0, rtol=0)


def test_auto_picks_torch_s_kernel_only_without_autograd_and_by_size() -> None:
    lstm = RepeatedInputLSTM(8, 8)
    small, large = torch.randn(TORCH_BELOW_ROWS - 1, 8), torch.randn(TORCH_BELOW_ROWS, 8)
    assert lstm._choose(small, grad_free=False) == "fused"  # training: the fused backward
    assert lstm._choose(small, grad_free=True) == "torch"
    assert lstm._choose(large, grad_free=True) == "fused"
    assert lstm._choose(torch.randn(4, 2, 8), grad_free=True) == "torch"  # a sequence
    lstm.recurrence = "fused"
    assert lstm._choose(small, grad_free=True) == "fused"  # forced stays forced


def test_kept_weights_follow_an_update_a_load_and_a_copy() -> None:
    torch.manual_seed(0)
    model = build_model(SIZES, n_pred=4).eval()
    scene = _scene(20)

    def both() -> tuple[torch.Tensor, torch.Tensor]:
        with torch.inference_mode():
            fast = model.forecast(**scene)
        return fast, model.forecast(**scene).detach()

    fast, standard = both()
    torch.testing.assert_close(fast, standard, atol=2e-5, rtol=1e-5)
    with torch.no_grad():  # an optimizer-like in-place step
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    fast2, standard2 = both()
    assert not torch.allclose(fast2, fast)
    torch.testing.assert_close(fast2, standard2, atol=2e-5, rtol=1e-5)
    other = build_model(SIZES, n_pred=4).eval()
    model.load_state_dict(other.state_dict())
    fast3, standard3 = both()
    torch.testing.assert_close(fast3, standard3, atol=2e-5, rtol=1e-5)
    copied = copy.deepcopy(model)
    with torch.no_grad():
        copied.predictor.weight_hh.mul_(0.5)
    with torch.inference_mode():
        torch.testing.assert_close(copied.forecast(**scene), copied.forecast(**scene))
        torch.testing.assert_close(model.forecast(**scene), fast3)  # the original is unchanged
    torch.testing.assert_close(
        copied.forecast(**scene).detach(), _inference(copied, scene), atol=2e-5, rtol=1e-5
    )


def _inference(model: torch.nn.Module, scene: dict[str, torch.Tensor]) -> torch.Tensor:
    with torch.inference_mode():
        return model.forecast(**scene)  # type: ignore[operator, no-any-return]


def test_attention_without_autograd_equals_it_with_padding_and_lanes() -> None:
    torch.manual_seed(2)
    att = MultiHeadSelfAttention(16, 4, external=True).eval()
    x, ext = torch.randn(3, 5, 16), torch.randn(3, 4, 16)
    for mask in (torch.ones(3, 5, dtype=torch.bool), torch.rand(3, 5) > 0.4):
        for e, e_mask in ((None, None), (ext, torch.rand(3, 4) > 0.5)):
            expected = att(x, mask, e, e_mask)
            with torch.inference_mode():
                got = att(x, mask, e, e_mask)
            torch.testing.assert_close(got, expected.detach(), atol=1e-6, rtol=1e-6)


def test_a_model_loaded_inside_inference_mode_forecasts_as_one_loaded_outside() -> None:
    """Parameters created under torch.inference_mode have no version counter: the kept
    weights must not need one (a model loaded and run inside the block, as users do)."""
    from sammp_ext.config import ModelConfig
    from sammp_ext.models import build_model

    config = ModelConfig(feature_size=16, heads=2, n_mix=3, decoder_hidden=16)
    torch.manual_seed(0)
    outside = build_model(config, n_pred=4).eval()
    state = outside.state_dict()
    g = torch.Generator().manual_seed(1)
    hist = torch.cumsum(torch.rand(1, 5, 6, 2, generator=g), 2)
    args = (hist, torch.ones(1, 5, 6, dtype=torch.bool), torch.ones(1, 5, dtype=torch.bool))
    with torch.inference_mode():
        expected = outside.forecast(*args)
        inside = build_model(config, n_pred=4).eval()
        inside.load_state_dict(state)
        first, second = inside.forecast(*args), inside.forecast(*args)
    torch.testing.assert_close(first, expected, rtol=0, atol=0)
    torch.testing.assert_close(second, expected, rtol=0, atol=0)
