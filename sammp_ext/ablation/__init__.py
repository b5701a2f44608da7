"""Ablations: ``load_ablation`` reads a file of variants and seeds, ``run_ablation`` trains and
scores every run and writes ``results.csv``, ``results.md`` and ``results.png``.

See docs/ablations.md for the file format and the shipped ablations (configs/ablations/).
"""

from sammp_ext.ablation.record import EVAL_FILE, RunRecord, run_dir
from sammp_ext.ablation.report import metric_column, summarize
from sammp_ext.ablation.runner import AblationResult, RunFailure, run_ablation
from sammp_ext.ablation.spec import Ablation, EvaluateOptions, Run, Variant, load_ablation

__all__ = [
    "EVAL_FILE",
    "Ablation",
    "AblationResult",
    "EvaluateOptions",
    "Run",
    "RunFailure",
    "RunRecord",
    "Variant",
    "load_ablation",
    "metric_column",
    "run_ablation",
    "run_dir",
    "summarize",
]
