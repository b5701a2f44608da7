"""The readable SAMMP: the model's mathematics written as the paper writes it, no speed tricks.

``ReferenceSAMMP(fast)`` copies the weights of a ``SAMMP`` and computes the same forecast the
plain way: ``nn.LSTM`` for the encoder and the predictor (on the repeated input), one
attention per head as ``softmax(q [K, K_ext]^T / sqrt(d_k)) [V, V_ext]`` with the lanes' keys
and values concatenated explicitly, the second attention looped over forecast steps, every
vehicle computed (padding included, masked as keys and replaced by the placeholder mixture
at the end), the decoder's outputs turned into the mixture formula by formula. It is the
oracle of the fast model's tests (tests/test_models_reference.py: same output, same
gradients) and its documentation; ``benchmarks/model_efficiency.py`` times the two.
"""

from __future__ import annotations

import copy
import math
from typing import cast

import torch
from torch import nn

from sammp_ext.mixture import RHO_LIMIT
from sammp_ext.models.attention import MultiHeadSelfAttention
from sammp_ext.models.features import point_features
from sammp_ext.models.frame import (
    ego_heading_rotation,
    last_position,
    rotate_mixture,
    rotate_points,
)
from sammp_ext.models.lstm import LSTM, RepeatedInputLSTM
from sammp_ext.models.sammp import SAMMP, SceneForecaster, last_velocity


def torch_lstm(fast: LSTM | RepeatedInputLSTM) -> nn.LSTM:
    """``nn.LSTM`` with the weights of the fast LSTM (its one bias is ``b_ih + b_hh``)."""
    lstm = nn.LSTM(fast.weight_ih.shape[1], fast.hidden_size)
    lstm.load_state_dict(
        {
            "weight_ih_l0": fast.weight_ih.detach().clone(),
            "weight_hh_l0": fast.weight_hh.detach().clone(),
            "bias_ih_l0": fast.bias.detach().clone(),
            "bias_hh_l0": torch.zeros_like(fast.bias),
        }
    )
    return lstm


class ReferenceAttention(nn.Module):
    """One residual multi-head attention layer, head by head (weights of a fast layer)."""

    def __init__(self, fast: MultiHeadSelfAttention) -> None:
        super().__init__()
        self.heads = fast.heads
        self.qkv = copy.deepcopy(fast.qkv)
        self.kv_ext = copy.deepcopy(fast.kv_ext)
        self.out = copy.deepcopy(fast.out)
        self.norm = copy.deepcopy(fast.norm)

    def forward(
        self,
        x: torch.Tensor,
        mask: torch.Tensor,
        ext: torch.Tensor | None = None,
        ext_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """x (B, S, D), mask (B, S); ext (B, L, D) external features, ext_mask (B, L)."""
        d = x.shape[-1]
        d_k = d // self.heads
        q, k, v = self.qkv(x).split(d, dim=-1)  # (B, S, D) each, heads side by side
        key_mask = mask
        if ext is not None and self.kv_ext is not None and ext.shape[1] > 0:
            k_ext, v_ext = self.kv_ext(ext).split(d, dim=-1)
            k = torch.cat([k, k_ext], dim=1)  # K = [K, K_ext]: (B, S + L, D)
            v = torch.cat([v, v_ext], dim=1)
            ext_real = ext_mask if ext_mask is not None else mask.new_ones(ext.shape[:2])
            key_mask = torch.cat([mask, ext_real], dim=1)
        outputs = []
        for h in range(self.heads):
            cols = slice(h * d_k, (h + 1) * d_k)
            logits = q[..., cols] @ k[..., cols].transpose(1, 2) / math.sqrt(d_k)
            logits = logits.masked_fill(~key_mask[:, None, :], -math.inf)
            weights = torch.softmax(logits, dim=-1).nan_to_num(0.0)  # no key: attend to none
            outputs.append(weights @ v[..., cols])
        y = x + self.out(torch.cat(outputs, dim=-1))
        return cast(torch.Tensor, self.norm(y) if self.norm is not None else y)


class ReferenceSAMMP(SceneForecaster):
    """SAMMP's forecast, written plainly, with the weights of ``fast`` (a copy)."""

    def __init__(self, fast: SAMMP) -> None:
        super().__init__()
        self.n_pred = fast.n_pred
        self.frame = fast.frame
        self.scale_m, self.step_scale_m = fast.scale_m, fast.step_scale_m
        self.conv = copy.deepcopy(fast.encoder.conv)
        self.encoder_lstm = torch_lstm(fast.encoder.lstm)
        self.lane_lstm = (
            None if fast.lane_encoder is None else copy.deepcopy(fast.lane_encoder.lstm)
        )
        self.interactor = ReferenceAttention(fast.interactor)
        self.predictor_lstm = torch_lstm(fast.predictor)
        second = fast.forecast_attention
        self.forecast_attention = None if second is None else ReferenceAttention(second)
        self.decoder_hidden = copy.deepcopy(fast.decoder.hidden)
        self.decoder_out = copy.deepcopy(fast.decoder.out)
        self.n_mix, self.means = fast.decoder.n_mix, fast.decoder.means
        self.sigma_min, self.sigma_floor = fast.decoder.sigma_min, fast.decoder.sigma_floor
        self.sigmas = fast.decoder.sigmas

    def forecast(
        self,
        hist: torch.Tensor,
        hist_mask: torch.Tensor,
        agent_mask: torch.Tensor,
        lanes: torch.Tensor | None = None,
        lane_mask: torch.Tensor | None = None,
        n_pred: int | None = None,
        *,
        log_weights: bool = False,
    ) -> torch.Tensor:
        """hist (B, V, H, 2) [m], hist_mask (B, V, H), agent_mask (B, V); lanes (B, L, P, 2),
        lane_mask (B, L, P) -> ``(B, V, T, M, 6)``, as ``SAMMP.forecast``."""
        t = self.n_pred if n_pred is None else n_pred
        b, v, h, _ = hist.shape
        valid = hist_mask & agent_mask[..., None]
        rotation = None
        if self.frame == "ego_heading":  # turn the scene so that the ego heads along +y
            rotation = ego_heading_rotation(hist, valid, lanes, lane_mask)
            hist = rotate_points(hist, rotation)
            lanes = None if lanes is None else rotate_points(lanes, rotation)

        # encoder: causal conv1d (kernel 3) + ReLU, then an LSTM; its last hidden state
        feats = point_features(
            hist.reshape(b * v, h, 2), valid.reshape(b * v, h), self.scale_m, self.step_scale_m
        )
        y = torch.relu(self.conv(nn.functional.pad(feats.transpose(1, 2), (2, 0))))
        _, (state, _) = self.encoder_lstm(y.permute(2, 0, 1))
        x = state[-1].view(b, v, -1)  # (B, V, D)

        # first attention, over the vehicles and (lane variant) the lanes' keys and values
        ext = ext_mask = None
        if self.lane_lstm is not None and lanes is not None and lanes.shape[1] > 0:
            n_lanes, p = lanes.shape[1:3]
            lane_valid = (
                lane_mask if lane_mask is not None else lanes.new_ones(lanes.shape[:-1]).bool()
            )
            lane_feats = point_features(
                lanes.reshape(b * n_lanes, p, 2),
                lane_valid.reshape(b * n_lanes, p),
                self.scale_m,
                self.step_scale_m,
            )
            _, (lane_state, _) = self.lane_lstm(lane_feats.transpose(0, 1))
            ext = torch.cat([lane_state[0], lane_state[1]], dim=-1).view(b, n_lanes, -1)
            ext_mask = lane_valid.any(-1)  # a lane without points is padding
        x = self.interactor(x, agent_mask, ext, ext_mask)

        # predictor: an LSTM fed the same feature at every forecast step
        seq, _ = self.predictor_lstm(x.reshape(1, b * v, -1).expand(t, -1, -1).contiguous())
        seq = seq.view(t, b, v, -1)
        if self.forecast_attention is not None:  # second attention, at every forecast step
            seq = torch.stack([self.forecast_attention(s, agent_mask) for s in seq])

        origin = last_position(hist, valid)  # (B, V, 2)
        mixture = self._mixture(seq, origin, last_velocity(hist, valid), log_weights)
        placeholder = self._mixture(
            torch.zeros_like(seq[:, :1, :1]),
            torch.zeros_like(origin[:1, :1]),
            torch.zeros_like(origin[:1, :1]),
            log_weights,
        )
        mixture = torch.where(agent_mask[:, :, None, None, None], mixture, placeholder)
        if rotation is not None:
            mixture = rotate_mixture(mixture, rotation.transpose(-1, -2))
        return mixture

    def _mixture(
        self, seq: torch.Tensor, origin: torch.Tensor, velocity: torch.Tensor, log_weights: bool
    ) -> torch.Tensor:
        """Predictor states (T, B, V, D), last positions and velocities (B, V, 2) -> the
        mixture (B, V, T, M, 6): ``[mu_x, mu_y, sigma_x, sigma_y, rho, weight]`` (the log of
        the weight with ``log_weights``)."""
        t = seq.shape[0]
        o = self.decoder_out(self.decoder_hidden(seq)).unflatten(-1, (self.n_mix, 6))
        o = o.permute(1, 2, 0, 3, 4)  # (B, V, T, M, 6)
        steps = torch.arange(1, t + 1, dtype=seq.dtype, device=seq.device)[:, None, None]
        if self.means == "cumsum":  # each step moves on from the previous one
            mean = origin[:, :, None, None] + self.scale_m * o[..., 0:2].cumsum(dim=2)
        else:  # offsets from the constant-velocity path
            cv_path = origin[:, :, None, None] + steps * velocity[:, :, None, None]
            mean = cv_path + self.scale_m * o[..., 0:2]
        if self.sigmas == "cumsum":  # sigma_min a step at o = 0, summed over the steps
            sigma = self.sigma_min * torch.exp(o[..., 2:4] / 2).cumsum(dim=2)
        else:
            sigma = self.scale_m * torch.exp(o[..., 2:4] / 2)
        if self.sigma_floor == "soft":  # a floor the gradient passes through
            sigma = self.sigma_min + sigma
        else:
            sigma = sigma.clamp_min(self.sigma_min)
        rho = RHO_LIMIT * torch.tanh(o[..., 4:5])
        logits = o[..., 5:6]  # softmax over the M components
        weight = torch.log_softmax(logits, dim=-2) if log_weights else torch.softmax(logits, -2)
        return torch.cat([mean, sigma, rho, weight], dim=-1)
