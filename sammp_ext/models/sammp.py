"""SAMMP (Mercat et al., ICRA 2020) and its lane-attention variant, assembled from named parts.

    hist ──encoder──▶ (B,V,D) ──interactor (+ lanes)──▶ ──predictor──▶ (T,B,V,D)
         ──forecast_attention──▶ ──decoder──▶ mixture (B,V,T,M,6)

See docs/model.md for the choices the paper leaves open.
"""

from __future__ import annotations

import abc
import typing

import torch
from torch import nn

from sammp_ext.config import Config, Frame, ModelConfig
from sammp_ext.data.batch import SceneBatch
from sammp_ext.errors import ConfigError, DataError
from sammp_ext.models.attention import MultiHeadSelfAttention
from sammp_ext.models.decoder import MixtureDecoder
from sammp_ext.models.encoder import TrajectoryEncoder
from sammp_ext.models.features import STEP_SCALE_M, point_features
from sammp_ext.models.frame import (
    ego_heading_rotation,
    last_position,
    rotate_mixture,
    rotate_points,
)
from sammp_ext.models.lane_encoder import LaneEncoder
from sammp_ext.models.lstm import RECURRENCES, Recurrence, RepeatedInputLSTM
from sammp_ext.models.mixture import N_PARAMS
from sammp_ext.models.packing import Packing


def last_velocity(points: torch.Tensor, valid: torch.Tensor, span: int = 2) -> torch.Tensor:
    """``(..., H, 2)`` points, ``(..., H)`` validity -> ``(..., 2)`` displacement per step over
    the last ``span`` steps before the last valid point (fewer where those are missing; 0 with
    no valid pair). Two steps rather than one halve the position noise's share of it."""
    h = valid.shape[-1]
    last = h - 1 - valid.flip(-1).to(torch.uint8).argmax(-1)
    end = points.gather(-2, last[..., None, None].expand(*last.shape, 1, 2)).squeeze(-2)
    velocity = torch.zeros_like(end)
    found = torch.zeros_like(last, dtype=torch.bool)
    for k in range(min(span, h - 1), 0, -1):  # the longest span whose start is valid wins
        start = (last - k).clamp_min(0)
        ok = ~found & (last - k >= 0) & valid.gather(-1, start[..., None]).squeeze(-1)
        ok &= valid.any(-1)
        begin = points.gather(-2, start[..., None, None].expand(*start.shape, 1, 2)).squeeze(-2)
        velocity = torch.where(ok[..., None], (end - begin) / k, velocity)
        found |= ok
    return velocity


def _check_inputs(
    hist: torch.Tensor,
    hist_mask: torch.Tensor,
    agent_mask: torch.Tensor,
    lanes: torch.Tensor | None,
    lane_mask: torch.Tensor | None,
    n_pred: int,
) -> None:
    def fail(name: str, expected: str, got: object) -> DataError:
        return DataError(f"SAMMP.forward: {name}: expected {expected}, got {got}")

    if hist.ndim != 4 or hist.shape[-1] != 2 or not hist.is_floating_point():
        raise fail("hist", "a float tensor (B, V, H, 2)", f"{hist.dtype} {tuple(hist.shape)}")
    b, v, h, _ = hist.shape
    if h < 1:
        raise fail("hist", "at least one history point (H >= 1)", tuple(hist.shape))
    if hist_mask.dtype != torch.bool or hist_mask.shape != (b, v, h):
        raise fail(
            "hist_mask",
            f"bool (B, V, H) = {(b, v, h)}",
            f"{hist_mask.dtype} {tuple(hist_mask.shape)}",
        )
    if agent_mask.dtype != torch.bool or agent_mask.shape != (b, v):
        raise fail(
            "agent_mask", f"bool (B, V) = {(b, v)}", f"{agent_mask.dtype} {tuple(agent_mask.shape)}"
        )
    if lanes is not None:
        if lanes.ndim != 4 or lanes.shape[0] != b or lanes.shape[-1] != 2:
            raise fail("lanes", f"(B, L, P, 2) with B = {b}", tuple(lanes.shape))
        if lane_mask is not None and (
            lane_mask.dtype != torch.bool or lane_mask.shape != lanes.shape[:-1]
        ):
            raise fail(
                "lane_mask",
                f"bool (B, L, P) = {tuple(lanes.shape[:-1])}",
                f"{lane_mask.dtype} {tuple(lane_mask.shape)}",
            )
    if isinstance(n_pred, bool) or not isinstance(n_pred, int) or n_pred < 1:
        raise fail("n_pred", "an integer >= 1", repr(n_pred))


class SceneForecaster(nn.Module, abc.ABC):
    """A model of scenes: ``forward(batch)`` forecasts a ``SceneBatch`` through the
    tensor-level ``forecast`` (``SAMMP``, ``ReferenceSAMMP``)."""

    def forward(
        self, batch: SceneBatch, n_pred: int | None = None, *, log_weights: bool = False
    ) -> torch.Tensor:
        """Forecast mixtures of every vehicle of ``batch``: ``(B, V, T, M, 6)`` in the batch's
        ego-centred frame (``forecast`` with the batch's ``hist`` (B, V, H, 2), ``hist_mask``
        (B, V, H), ``agent_mask`` (B, V) and, when present, ``lanes`` (B, L, P, 2) and
        ``lane_mask`` (B, L, P)). ``n_pred`` steps (default: the configured future);
        ``log_weights``: log-weights in the last field (the training loss's input)."""
        return self.forecast(
            batch.hist,
            batch.hist_mask,
            batch.agent_mask,
            batch.lanes,
            batch.lane_mask,
            n_pred,
            log_weights=log_weights,
        )

    @abc.abstractmethod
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
        """``(B, V, T, M, 6)`` mixtures from the batch's tensors."""


class SAMMP(SceneForecaster):
    """Joint multi-modal forecast of every vehicle of a scene.

    Parts: ``encoder``, ``lane_encoder`` (lane variant, else None), ``interactor`` (attention
    layer 1, with lane keys/values in the lane variant), ``predictor``, ``forecast_attention``
    (attention layer 2, None when switched off) and ``decoder``.
    """

    def __init__(
        self,
        config: ModelConfig,
        *,
        n_pred: int = 25,
        step_scale_m: float = STEP_SCALE_M,
    ) -> None:
        super().__init__()
        frame = config.frame
        if frame not in typing.get_args(Frame):
            raise ConfigError(f"model.frame: expected 'world' or 'ego_heading', got {frame!r}")
        if not step_scale_m > 0:
            raise ConfigError(f"step_scale_m: expected a number > 0 [m], got {step_scale_m!r}")
        d = config.feature_size
        self.n_pred = n_pred
        self.frame = frame
        self.feature_size = d
        self.scale_m = config.input_scale_m
        self.step_scale_m = step_scale_m
        self.encoder = TrajectoryEncoder(d)
        self.lane_encoder = LaneEncoder(d) if config.lanes else None
        self.interactor = MultiHeadSelfAttention(
            d,
            config.heads,
            external=config.lanes,
            dropout=config.dropout,
            layer_norm=config.layer_norm,
        )
        self.predictor = RepeatedInputLSTM(d, d)
        self.set_recurrence(config.lstm)
        self.forecast_attention = (
            MultiHeadSelfAttention(
                d, config.heads, dropout=config.dropout, layer_norm=config.layer_norm
            )
            if config.second_attention
            else None
        )
        self.decoder = MixtureDecoder(
            d,
            config.decoder_hidden,
            config.n_mix,
            sigma_min=config.sigma_min,
            scale_m=config.input_scale_m,
            means=config.means,
            sigma_floor=config.sigma_floor,
            sigmas=config.sigmas,
            dropout=config.dropout,
        )

    def set_recurrence(self, recurrence: Recurrence) -> SAMMP:
        """Run the encoder's and the predictor's LSTMs with ``recurrence`` (``"auto"``,
        ``"fused"`` or ``"torch"``: the same function, another implementation, see
        ``sammp_ext.models.lstm``); ``model.lstm`` sets it at construction. Returns self."""
        if recurrence not in RECURRENCES:
            raise ConfigError(f"recurrence: expected one of {RECURRENCES}, got {recurrence!r}")
        self.encoder.lstm.recurrence = self.predictor.recurrence = recurrence
        return self

    def _encode_lanes(
        self, lanes: torch.Tensor | None, lane_mask: torch.Tensor | None
    ) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """``(B, L, P, 2)`` lanes -> ``(B, L, D)`` features and ``(B, L)`` real-lane mask."""
        if self.lane_encoder is None or lanes is None or lanes.shape[1] == 0:
            return None, None
        b, n_lanes, p, _ = lanes.shape
        if lane_mask is None:
            lane_mask = lanes.new_ones(lanes.shape[:-1], dtype=torch.bool)
        real = lane_mask.any(-1)  # a lane with no point is padding
        packing = Packing(real)
        feats = point_features(
            packing.pack(lanes.reshape(b * n_lanes, p, 2)),
            packing.pack(lane_mask.reshape(b * n_lanes, p)),
            self.scale_m,
            self.step_scale_m,
        )
        encoded = packing.unpack(self.lane_encoder(feats))
        return encoded.view(b, n_lanes, self.feature_size), real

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
        """The tensor-level forward (``forward`` unpacks a ``SceneBatch`` into it).

        hist: ``(B, V, H, 2)`` [m], ego-centred, zero-filled where ``hist_mask`` (B, V, H) is
        False; agent_mask: ``(B, V)``, False for padding vehicles; lanes: ``(B, L, P, 2)`` [m]
        with lane_mask ``(B, L, P)`` (the base model ignores them). Returns ``(B, V, T, M, 6)``
        in the canonical mixture format (``sammp_ext.mixture``), in the same frame;
        padding vehicles get a fixed placeholder mixture (finite, valid; mask it out).
        With ``frame = "ego_heading"`` the model turns each scene so that its ego (vehicle 0)
        heads along +y (``sammp_ext.models.frame``) and turns the mixture back.
        """
        n = self.n_pred if n_pred is None else n_pred
        _check_inputs(hist, hist_mask, agent_mask, lanes, lane_mask, n)
        b, v, h, _ = hist.shape
        d = self.feature_size
        if b * v == 0:
            return hist.new_zeros(b, v, n, self.decoder.n_mix, N_PARAMS)
        valid = hist_mask & agent_mask.unsqueeze(-1)
        rotation = None
        if self.frame == "ego_heading":
            rotation = ego_heading_rotation(hist, valid, lanes, lane_mask)
            hist = rotate_points(hist, rotation)
            lanes = None if lanes is None else rotate_points(lanes, rotation)
        origin = last_position(hist, valid).reshape(b * v, 2)
        # direct means are offsets from the constant-velocity path (MixtureDecoder)
        direct = self.decoder.means == "direct"
        velocity = last_velocity(hist, valid).reshape(b * v, 2) if direct else None
        vehicles = Packing(agent_mask)

        feats = point_features(
            vehicles.pack(hist.reshape(b * v, h, 2)),
            vehicles.pack(valid.reshape(b * v, h)),
            self.scale_m,
            self.step_scale_m,
        )
        x = vehicles.unpack(self.encoder(feats)).view(b, v, d)
        x = self.interactor(x, agent_mask, *self._encode_lanes(lanes, lane_mask))
        seq = self.predictor(vehicles.pack(x.view(b * v, d)), n)  # (T, N_real, D)
        if self.forecast_attention is not None:
            full = vehicles.unpack(seq, dim=1).view(n, b, v, d)
            seq = vehicles.pack(self.forecast_attention(full, agent_mask).view(n, b * v, d), 1)
        packed_velocity = None if velocity is None else vehicles.pack(velocity)
        mixture: torch.Tensor = self.decoder(
            seq, vehicles.pack(origin), packed_velocity, log_weights=log_weights
        )
        if not vehicles.dense:  # padding vehicles get the placeholder (T, 1, M, 6)
            placeholder = self.decoder(
                seq.new_zeros(n, 1, d), origin.new_zeros(1, 2), log_weights=log_weights
            )
            mixture = vehicles.unpack(mixture, dim=1, fill=placeholder)
        mixture = mixture.view(n, b, v, *mixture.shape[-2:]).permute(1, 2, 0, 3, 4)
        if rotation is not None:
            mixture = rotate_mixture(mixture, rotation.transpose(-1, -2))
        return mixture.contiguous()


def build_model(config: ModelConfig, *, n_pred: int = 25) -> SAMMP:
    """SAMMP, or its lane variant when ``config.lanes``, forecasting in ``config.frame``;
    ``n_pred`` is forward's default T."""
    if isinstance(n_pred, bool) or not isinstance(n_pred, int) or n_pred < 1:
        raise ConfigError(f"n_pred: expected an integer >= 1, got {n_pred!r}")
    return SAMMP(config, n_pred=n_pred)


def model_for(config: Config) -> SAMMP:
    """The model a run's config describes: ``config.model``, forecasting ``scenes.future``
    steps."""
    return build_model(config.model, n_pred=config.scenes.future)
