"""The attention's softmax path (no external keys, a real key for every query) with autograd
and padding: the reference layer's output and gradients; ``weights`` keeps the lane columns
when every lane is masked."""

from __future__ import annotations

import torch

from sammp_ext.models.attention import MultiHeadSelfAttention
from sammp_ext.models.reference import ReferenceAttention


def test_softmax_path_with_padding_matches_reference_gradients() -> None:
    torch.manual_seed(0)
    fast = MultiHeadSelfAttention(16, 4)
    ref = ReferenceAttention(fast)
    x = torch.randn(3, 5, 16, requires_grad=True)
    mask = torch.tensor([[1, 1, 0, 0, 0], [1, 1, 1, 1, 1], [1, 0, 1, 0, 1]], dtype=torch.bool)
    out, expected = fast(x, mask), ref(x, mask)
    torch.testing.assert_close(out, expected, atol=1e-6, rtol=0)
    g = torch.randn_like(out)
    grads = torch.autograd.grad(out, (x, *fast.parameters()), g)
    ref_grads = torch.autograd.grad(expected, (x, *ref.parameters()), g)
    for a, b in zip(grads, ref_grads, strict=True):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)


def test_weights_keep_masked_lane_columns() -> None:
    torch.manual_seed(1)
    layer = MultiHeadSelfAttention(16, 4, external=True)
    x, ext = torch.randn(2, 3, 16), torch.randn(2, 4, 16)
    mask = torch.ones(2, 3, dtype=torch.bool)
    w = layer.weights(x, mask, ext, torch.zeros(2, 4, dtype=torch.bool))
    assert w.shape == (2, 4, 3, 7)
    assert (w[..., 3:] == 0).all()
    torch.testing.assert_close(w.sum(-1), torch.ones(2, 4, 3))
