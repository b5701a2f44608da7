"""A single-layer LSTM with a hand-written backward pass, for the encoder and the predictor.

``nn.LSTM``'s gate layout (i, f, g, o), zero initial state. The input term ``W_ih x + b`` is
computed outside the recurrence: once per sequence (all steps in one matmul), or once in total
when every step has the same input (the predictor). The recurrence runs without autograd and
writes into preallocated buffers; its backward pass does one matmul per step for ``dh`` and
accumulates ``dW_hh`` of all steps in a single matmul at the end.

Without autograd (``torch.inference_mode`` / ``no_grad``: ``Forecaster``, evaluation) the fused
recurrence runs a leaner loop (``_recurrence_no_grad``: 8 small ops a step, nothing saved for
a backward pass) with the scaled weights built once and kept (``sammp_ext.models.derived``);
``"auto"`` then also picks torch's kernel where that is faster on a CPU (the figures:
docs/benchmarks.md, "One scene").
"""

from __future__ import annotations

import math
from typing import Any, Literal, cast

import torch
import torch.nn.functional as F
from torch import nn

from sammp_ext.models.derived import Derived, no_grad_needed


class _Recurrence(torch.autograd.Function):
    """Hidden states ``(T, N, D)`` from the input term ``gx`` (``(T, N, 4D)`` or, constant over
    steps, ``(N, 4D)``) and the recurrent weight ``w_hh`` ``(4D, D)``.

    The g rows of ``gx`` and ``w_hh`` come doubled, so that one sigmoid over all four gates
    gives tanh(g) as ``2 sigmoid(2 g) - 1`` (tanh is twice as slow as sigmoid on CPU); tanh(c)
    is computed the same way.
    """

    @staticmethod
    def forward(ctx: Any, gx: torch.Tensor, w_hh: torch.Tensor, steps: int) -> torch.Tensor:
        d = w_hh.shape[1]
        n = gx.shape[-2]
        acts = gx.new_empty(steps, n, 4 * d)  # activated gates: sig(i), sig(f), tanh(g), sig(o)
        cells = gx.new_empty(steps, n, d)
        tanh_c = gx.new_empty(steps, n, d)
        hs = gx.new_empty(steps, n, d)
        w_t = w_hh.t()
        for t in range(steps):
            a = acts[t]
            g_in = gx[t] if gx.dim() == 3 else gx
            if t == 0:
                a.copy_(g_in)  # h = 0: no recurrent term
            else:
                torch.addmm(g_in, hs[t - 1], w_t, out=a)
            i, f, g, o = a.split(d, dim=1)  # type: ignore[no-untyped-call]
            a.sigmoid_()
            g.mul_(2.0).sub_(1.0)  # tanh(x) = 2 sigmoid(2x) - 1: the g inputs come doubled
            torch.mul(i, g, out=cells[t])
            if t:
                cells[t].addcmul_(f, cells[t - 1])
            tc = tanh_c[t]
            torch.mul(cells[t], 2.0, out=tc).sigmoid_().mul_(2.0).sub_(1.0)
            torch.mul(o, tc, out=hs[t])
        ctx.save_for_backward(acts, cells, tanh_c, hs, w_hh)
        ctx.constant_input = gx.dim() == 2
        return hs

    @staticmethod
    def backward(ctx: Any, d_hs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, None]:
        acts, cells, tanh_c, hs, w_hh = ctx.saved_tensors
        steps, n, d = hs.shape
        d_gates = torch.empty_like(acts)
        dh_buf = hs.new_empty(n, d)
        tmp = hs.new_empty(n, d)
        half = hs.new_full((n, d), 0.5)
        dc_bufs = (hs.new_empty(n, d), hs.new_empty(n, d))  # dL/dc of this and the next step
        dc_next = dc_bufs[1]
        for k, t in enumerate(reversed(range(steps))):
            if t + 1 < steps:
                dh = torch.addmm(d_hs[t], d_gates[t + 1], w_hh, out=dh_buf)
            else:
                dh = d_hs[t]
            a, tc, dc = acts[t], tanh_c[t], dc_bufs[k % 2]
            i, _, g, o = a.split(d, dim=1)
            dgt = d_gates[t]
            di, df, dg, do = dgt.split(d, dim=1)  # type: ignore[no-untyped-call]
            # dL/dc_t = dh o (1 - tanh(c)^2) + dL/dc_{t+1} f_{t+1}
            dho = torch.mul(dh, o, out=dc)
            torch.addcmul(dho, dho, torch.mul(tc, tc, out=tmp), value=-1.0, out=dc)
            if t + 1 < steps:
                dc.addcmul_(dc_next, acts[t + 1, :, d : 2 * d])
            # activation derivatives: sigmoid' = s (1 - s); g = 2 sigmoid(z) - 1 of the
            # doubled input z: dg/dz = (1 - g^2) / 2
            torch.addcmul(a, a, a, value=-1.0, out=dgt)
            torch.addcmul(half, g, g, value=-0.5, out=dg)
            # d_gates = [dc g, dc c_{t-1}, dc i, dh tanh(c)] * activation derivatives
            dgt.view(n, 4, d)[:, :3].mul_(dc.unsqueeze(1))
            di.mul_(g)
            if t:
                df.mul_(cells[t - 1])
            else:
                df.zero_()
            dg.mul_(i)
            do.mul_(dh).mul_(tc)
            dc_next = dc
        d_w_hh = d_gates[1:].flatten(0, 1).t() @ hs[:-1].flatten(0, 1)
        d_gx = d_gates.sum(0) if ctx.constant_input else d_gates
        return d_gx, d_w_hh, None


def _recurrence_no_grad(gx: torch.Tensor, w_t: torch.Tensor, steps: int) -> torch.Tensor:
    """``_Recurrence.forward``'s hidden states without autograd: ``gx`` ``(T, N, 4D)`` or
    ``(N, 4D)`` (g rows doubled), ``w_t`` the scaled ``W_hh`` transposed, ``(D, 4D)``."""
    d = w_t.shape[0]
    n = gx.shape[-2]
    gates = gx.new_empty(n, 4 * d)
    i, f, g, o = gates.split(d, dim=1)  # type: ignore[no-untyped-call]
    c = gx.new_empty(n, d)
    tanh_c = gx.new_empty(n, d)
    hs = gx.new_empty(steps, n, d)
    out = hs.unbind(0)
    inputs = gx.unbind(0) if gx.dim() == 3 else (gx,) * steps
    for t in range(steps):
        if t == 0:
            torch.sigmoid(inputs[0], out=gates)  # h = 0: no recurrent term
        else:
            torch.addmm(inputs[t], out[t - 1], w_t, out=gates)
            gates.sigmoid_()
        g.mul_(2.0).sub_(1.0)  # tanh(x) = 2 sigmoid(2x) - 1: the g inputs come doubled
        if t == 0:
            torch.mul(i, g, out=c)
        else:
            c.mul_(f).addcmul_(i, g)
        torch.tanh(c, out=tanh_c)
        torch.mul(o, tanh_c, out=out[t])
    return hs


Recurrence = Literal["auto", "fused", "torch"]
RECURRENCES: tuple[Recurrence, ...] = ("auto", "fused", "torch")
# What "auto" runs: torch's kernel (cuDNN) on a GPU, where a Python loop of small kernels
# would cost most; on a CPU the fused recurrence when a gradient is needed (its hand-written
# backward makes training faster: docs/benchmarks.md, "LSTM recurrence"), and without
# autograd torch's kernel (oneDNN) for a sequence input (the encoder: as fast or faster at
# every size) and for a repeated input of fewer than TORCH_BELOW_ROWS rows (the predictor of
# a small scene, where the fused loop's per-step Python cost shows), else the lean fused loop
# (torch's kernel recomputes W_ih x at every step of a repeated input). docs/benchmarks.md,
# "One scene".
TORCH_BELOW_ROWS = 16


class _LSTMWeights(nn.Module):
    """``nn.LSTM``'s parameters and initialisation; ``bias`` stands for ``b_ih + b_hh``.

    ``recurrence`` picks the implementation of the same function: ``"fused"`` (this module's
    recurrence and hand-written backward), ``"torch"`` (torch's LSTM kernel and autograd) or
    ``"auto"`` (torch's on CUDA tensors; on a CPU the fused one for training, and without
    autograd whichever is faster for the input's kind and size, see ``TORCH_BELOW_ROWS``).
    ``model.lstm`` sets
    it for both LSTMs of a model (``SAMMP.set_recurrence``); the weights are the same.
    """

    gate_scale: torch.Tensor

    def __init__(self, input_size: int, hidden_size: int) -> None:
        super().__init__()
        self.hidden_size = hidden_size
        self.recurrence: Recurrence = "auto"
        self.weight_ih = nn.Parameter(torch.empty(4 * hidden_size, input_size))
        self.weight_hh = nn.Parameter(torch.empty(4 * hidden_size, hidden_size))
        self.bias = nn.Parameter(torch.empty(4 * hidden_size))
        bound = 1.0 / math.sqrt(hidden_size)
        for p in self.parameters():
            nn.init.uniform_(p, -bound, bound)
        scale = torch.ones(4 * hidden_size)
        scale[2 * hidden_size : 3 * hidden_size] = 2.0
        self.register_buffer("gate_scale", scale, persistent=False)
        self._no_bias = Derived()  # torch's kernel's b_hh
        self._fused = Derived()  # _scaled()

    def _choose(self, x: torch.Tensor, grad_free: bool) -> Recurrence:
        """The implementation ``recurrence`` stands for on ``x`` (see TORCH_BELOW_ROWS)."""
        if self.recurrence != "auto":
            return self.recurrence
        if x.is_cuda:
            return "torch"
        if not grad_free or torch.is_autocast_enabled("cpu"):
            return "fused"
        return "torch" if x.dim() == 3 or x.shape[-2] < TORCH_BELOW_ROWS else "fused"

    def _scaled(self) -> tuple[torch.Tensor, ...]:
        """The fused recurrence's weights, g rows doubled: ``W_ih``, bias, ``W_hh^T``."""
        scale = self.gate_scale
        return (
            self.weight_ih * scale[:, None],
            self.bias * scale,
            (self.weight_hh * scale[:, None]).t(),
        )

    def _run(self, x: torch.Tensor, steps: int) -> torch.Tensor:
        params = (self.weight_ih, self.weight_hh, self.bias)
        grad_free = no_grad_needed(x, *params)
        recurrence = self._choose(x, grad_free)
        if recurrence == "torch":
            seq = x if x.dim() == 3 else x.expand(steps, *x.shape)
            zero = x.new_zeros(1, x.shape[-2], self.hidden_size)
            (no_bias,) = self._no_bias.get(
                params, lambda: (torch.zeros_like(self.bias),), keep=grad_free
            )
            weights = [self.weight_ih, self.weight_hh, self.bias, no_bias]
            hs, _, _ = torch.lstm(seq, (zero, zero), weights, True, 1, 0.0, False, False, False)
            return hs
        if grad_free and not torch.is_autocast_enabled(x.device.type):
            w_ih, bias, w_t = self._fused.get(params, self._scaled)
            return _recurrence_no_grad(F.linear(x, w_ih, bias), w_t, steps)
        scale = self.gate_scale
        gx = F.linear(x, self.weight_ih * scale[:, None], self.bias * scale)
        # under autocast gx comes in bf16 / fp16: the recurrence runs in that dtype
        w_hh = (self.weight_hh * scale[:, None]).to(gx.dtype)
        hs = _Recurrence.apply(gx, w_hh, steps)  # type: ignore[no-untyped-call]
        return cast(torch.Tensor, hs)


class LSTM(_LSTMWeights):
    """LSTM over a time-major sequence."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(T, N, I)`` -> hidden states ``(T, N, D)``."""
        return self._run(x, x.shape[0])


class RepeatedInputLSTM(_LSTMWeights):
    """LSTM over ``[x, x, ..., x]`` (n times): ``W_ih x + b`` is computed once, not n times."""

    def forward(self, x: torch.Tensor, n: int) -> torch.Tensor:
        """``(N, I)`` -> hidden states ``(n, N, D)``, time-major."""
        return self._run(x, n)
