"""Inference: everything that runs a trained model.

``load_trained`` (the typed model, its config and the data protocol it was trained on, from
one read of the checkpoint), ``load_model`` (model and config only), ``resolve_device``, and
``Forecaster`` (forecasts from world-coordinate tracks, docs/forecasting.md). Evaluation,
tracking, prediction and the figures import this package; none of them imports
``sammp_ext.training``.
"""

from sammp_ext.inference.checkpoint import Checkpoint, CheckpointError, CheckpointMismatch
from sammp_ext.inference.device import resolve_device
from sammp_ext.inference.forecaster import Forecast, Forecaster, predict_file, write_forecast
from sammp_ext.inference.loading import TrainedModel, load_model, load_trained

__all__ = [
    "Checkpoint",
    "CheckpointError",
    "CheckpointMismatch",
    "Forecast",
    "Forecaster",
    "TrainedModel",
    "load_model",
    "load_trained",
    "predict_file",
    "resolve_device",
    "write_forecast",
]
