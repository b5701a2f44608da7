"""Inference: everything that runs a trained model.

``load_trained`` (the typed model, its config and the data protocol it was trained on, from
one read of the checkpoint), ``load_model`` (model and config only), ``resolve_device``, and
``Forecaster`` (forecasts from world-coordinate tracks, docs/forecasting.md). Evaluation,
tracking, prediction and the figures import this package; none of them imports
``sammp_ext.training``. Names are imported on first use, so that training, which reads
only the checkpoint module, does not load the trajectory code (numba, POT) at start-up.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sammp_ext.inference.checkpoint import Checkpoint, CheckpointError, CheckpointMismatch
    from sammp_ext.inference.device import resolve_device
    from sammp_ext.inference.forecaster import Forecast, Forecaster, predict_file, write_forecast
    from sammp_ext.inference.loading import TrainedModel, load_model, load_trained

_WHERE = {
    "Checkpoint": "checkpoint",
    "CheckpointError": "checkpoint",
    "CheckpointMismatch": "checkpoint",
    "resolve_device": "device",
    "Forecast": "forecaster",
    "Forecaster": "forecaster",
    "predict_file": "forecaster",
    "write_forecast": "forecaster",
    "TrainedModel": "loading",
    "load_model": "loading",
    "load_trained": "loading",
}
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


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
