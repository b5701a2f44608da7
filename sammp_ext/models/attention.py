"""Multi-head self-attention across vehicles, with optional external keys and values (lanes).

Per head ``h``: ``q = L_q x``, ``k = L_k x``, ``v = L_v x`` (all heads in one fused linear map),
``out_h = softmax(q [k, k_ext]^T / sqrt(d_k)) [v, v_ext]`` with ``k_ext = L_k_ext e``,
``v_ext = L_v_ext e`` of the external features ``e`` (lanes); queries are only the vehicles'.
Heads are concatenated, combined by a linear map and added to the input (residual).

Masked keys get weight exactly 0. Without external keys (none given, or every one masked:
then the arithmetic is the vehicle-only layer's, bit for bit) and with a real key for every
query, it is torch's softmax over ``-inf``-masked logits, forward and backward one op each.
Otherwise the softmax is written out over the two key sets (vehicles, externals) without
concatenating them, and a query whose keys are all masked (a scene without a real vehicle)
attends to nothing: its attention output is 0 instead of NaN.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from sammp_ext.errors import ConfigError
from sammp_ext.models.derived import Derived, no_grad_needed


def _mask_keys(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``(..., heads, S_q, S_k)`` logits with -inf at masked keys (``mask`` ``(..., S_k)``)."""
    if bool(mask.all()):  # nothing to mask: spare a pass over the logits
        return logits
    return logits.masked_fill(~mask[..., None, None, :], -math.inf)


class MultiHeadSelfAttention(nn.Module):
    """Residual multi-head self-attention over a set axis, heads batched in one matmul.

    ``external=True`` adds the lane variant's maps ``L_k_ext``, ``L_v_ext`` (fused in ``kv_ext``).
    """

    qkv_scale: torch.Tensor

    def __init__(
        self,
        dim: int,
        heads: int,
        *,
        external: bool = False,
        dropout: float = 0.0,
        layer_norm: bool = False,
    ) -> None:
        super().__init__()
        if heads < 1 or dim % heads:
            raise ConfigError(f"model.heads: must divide model.feature_size={dim}, got {heads}")
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.kv_ext = nn.Linear(dim, 2 * dim) if external else None
        self.out = nn.Linear(dim, dim)
        self.dropout = nn.Dropout(dropout)
        self.norm = nn.LayerNorm(dim) if layer_norm else None
        scale = torch.ones(3 * dim)
        scale[:dim] = 1.0 / math.sqrt(dim // heads)
        self.register_buffer("qkv_scale", scale, persistent=False)
        self._scaled_qkv = Derived()  # the scaled map, kept for calls without autograd

    def _split(self, y: torch.Tensor, parts: int) -> list[torch.Tensor]:
        """``(..., S, parts * D)`` -> ``parts`` tensors ``(..., heads, S, d_k)``."""
        chunks = y.chunk(parts, dim=-1)  # chunk, not select: one concatenation in backward
        return [
            c.unflatten(-1, (self.heads, -1)).transpose(-2, -3)  # type: ignore[no-untyped-call]
            for c in chunks
        ]

    def _logits(
        self,
        x: torch.Tensor,
        mask: torch.Tensor,
        ext: torch.Tensor | None,
        ext_mask: torch.Tensor | None,
        drop_masked_ext: bool = True,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        """Masked logits and values ``(..., heads, S, S)``, ``(..., heads, S, d_k)`` of the
        vehicles, and of the external elements (None without them, or, with
        ``drop_masked_ext``, when every one is masked)."""
        scale = self.qkv_scale  # 1 / sqrt(d_k) on the query rows, folded into the weights
        sources: tuple[torch.Tensor, torch.Tensor] = (self.qkv.weight, self.qkv.bias)
        weight, bias = self._scaled_qkv.get(
            sources,
            lambda: (self.qkv.weight * scale[:, None], self.qkv.bias * scale),
            keep=no_grad_needed(x, *sources),
        )
        q, k, v = self._split(F.linear(x, weight, bias), 3)
        logits = _mask_keys(q @ k.transpose(-1, -2), mask)
        no_ext_key = drop_masked_ext and ext_mask is not None and not bool(ext_mask.any())
        if ext is None or self.kv_ext is None or ext.shape[-2] == 0 or no_ext_key:
            return logits, v, None, None  # every external key masked: none at all
        k_ext, v_ext = self._split(self.kv_ext(ext), 2)
        logits_ext = q @ k_ext.transpose(-1, -2)
        if ext_mask is not None:
            logits_ext = _mask_keys(logits_ext, ext_mask)
        return logits, v, logits_ext, v_ext

    def forward(
        self,
        x: torch.Tensor,
        mask: torch.Tensor,
        ext: torch.Tensor | None = None,
        ext_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Attend over axis -2.

        x: ``(..., S, D)``; mask: ``(..., S)`` bool, True for real elements, broadcastable to
        x's leading axes; ext: ``(..., L, D)`` external features (ignored without ``external``),
        ext_mask: ``(..., L)`` bool (None: all real).
        Returns ``(..., S, D)``.
        """
        logits, v, logits_ext, v_ext = self._logits(x, mask, ext, ext_mask)
        if logits_ext is None and bool(mask.any(-1).all()):
            # no externals and a real key for every query: torch's softmax (and its fused
            # backward), the same numbers to float rounding in two ops instead of eight;
            # masked keys hold -inf, weight 0
            y = torch.softmax(logits, -1) @ v
            y = y.transpose(-2, -3).flatten(-2)
            x = x + self.dropout(self.out(y))
            return self.norm(x) if self.norm is not None else x
        # Shift by the row maximum (a constant per row: no gradient); rows with no key at all
        # keep -inf logits, exp() = 0 everywhere. In place: the logits are not needed again.
        with torch.no_grad():
            m = logits.amax(-1)
            if logits_ext is not None:
                m = torch.maximum(m, logits_ext.amax(-1))
            m = torch.where(torch.isfinite(m), m, 0.0).unsqueeze(-1)
        p = logits.sub_(m).exp_()
        total = p.sum(-1, keepdim=True)
        y = p @ v
        if logits_ext is not None and v_ext is not None:
            p_ext = logits_ext.sub_(m).exp_()
            total = total + p_ext.sum(-1, keepdim=True)
            y = y + p_ext @ v_ext
        # A row with a key holds exp(0) = 1 at its maximum, so total >= 1 there and the clamp
        # only turns 0 / 0 into 0 for rows without keys.
        y = y / total.clamp_min(1.0)
        y = y.transpose(-2, -3).flatten(-2)  # (..., S, D): heads concatenated
        x = x + self.dropout(self.out(y))
        return self.norm(x) if self.norm is not None else x

    def weights(
        self,
        x: torch.Tensor,
        mask: torch.Tensor,
        ext: torch.Tensor | None = None,
        ext_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """The attention coefficients ``forward`` applies to the same arguments (for figures).

        Returns ``(..., heads, S, S + L)``: entry ``[h, i, j]`` is query i's weight on element
        j (j < S) or on external element ``j - S`` (L = 0 without externals). Masked keys get
        0; a row sums to 1, or is all 0 for a query without any key.
        """
        logits, _, logits_ext, _ = self._logits(x, mask, ext, ext_mask, drop_masked_ext=False)
        if logits_ext is not None:
            logits = torch.cat([logits, logits_ext], dim=-1)
        return torch.softmax(logits, dim=-1).nan_to_num(0.0)  # all -inf rows: NaN -> 0
