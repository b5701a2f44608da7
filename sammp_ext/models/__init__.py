"""SAMMP and its lane-attention variant (PyTorch). ``build_model(config.model)`` is the entry
point; ``model_for(config)`` builds the model a whole run config describes."""

from sammp_ext.models.attention import MultiHeadSelfAttention
from sammp_ext.models.decoder import MixtureDecoder
from sammp_ext.models.encoder import TrajectoryEncoder
from sammp_ext.models.lane_encoder import LaneEncoder
from sammp_ext.models.lstm import LSTM, RepeatedInputLSTM
from sammp_ext.models.sammp import SAMMP, build_model, model_for

__all__ = [
    "LSTM",
    "SAMMP",
    "LaneEncoder",
    "MixtureDecoder",
    "MultiHeadSelfAttention",
    "RepeatedInputLSTM",
    "TrajectoryEncoder",
    "build_model",
    "model_for",
]
