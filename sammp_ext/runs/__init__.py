"""Runs: the contract between training and inference.

A run folder holds the resolved ``config.toml``, the checkpoints (``last.pt``, ``best.pt``:
``checkpoint``), the training log (``metrics.jsonl``: ``metrics_log``) and, through the
checkpoint, the identity of the cache it was trained on (``agreement``). Training writes
them; ``load_trained`` (``loading``) reads a trained model back for inference, evaluation
and the figures; ``resolve_device`` turns ``train.device`` into a device for both.
The models that ship with the library are runs too (``pretrained``: slim checkpoints in
``shipped/``, checked against their list before they are read).
Training and inference both stand on this room and never import each other.
"""

from sammp_ext.runs.checkpoint import Checkpoint, CheckpointError, CheckpointMismatch
from sammp_ext.runs.device import resolve_device
from sammp_ext.runs.loading import TrainedModel, load_model, load_trained

__all__ = [
    "Checkpoint",
    "CheckpointError",
    "CheckpointMismatch",
    "TrainedModel",
    "load_model",
    "load_trained",
    "resolve_device",
]
