"""Evaluation throughput: scenes/s of ``evaluate`` with and without the CV row, against the
model's own inference, in one run (issue 26, item 3; goal: with CV at least half the model's
rate).

Measured on one split of a cache for one trained run (``--run``, ``--data``):

* the model alone: the split's batches loaded beforehand, then only ``model(batch)`` under
  ``torch.no_grad`` (the model's own inference rate, the baseline of the ratios);
* the parts of an evaluation, per batch, on the same batches: loading them
  (``iter_batches``), the metrics of the model's forecast and of the CV's
  (``MetricAccumulator.update``), the CV forecast (``CVKalman.predict_batch``); and the CV
  fit on the training split (``fit_baseline``, once per evaluation);
* ``evaluate`` without the baseline and with it (``baseline=True``: fitted on the training
  split, as ``sammp-ext evaluate RUN --data CACHE --baseline cv`` does; the process's memo of
  fits is emptied first, so the fit is paid as a fresh command pays it).

Run: ``.venv/bin/python benchmarks/evaluation_throughput.py --run RUN --data CACHE --split
val`` (``--max-batches``, ``--batch-size``, ``--threads``, ``--repeats``: the best of each
measure kept, ``--out``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
from report import write_report

REPO = Path(__file__).resolve().parents[1]


def _best(repeats: int, run) -> float:  # type: ignore[no-untyped-def]
    """The least wall-clock seconds of ``repeats`` calls of ``run()``."""
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        best = min(best, time.perf_counter() - start)
    return best


def measure(args: argparse.Namespace) -> str:
    from sammp_ext.data.dataset import SceneDataset, iter_batches
    from sammp_ext.evaluation import evaluate, fit_baseline, scoring
    from sammp_ext.metrics import MetricAccumulator
    from sammp_ext.metrics.horizons import whole_seconds
    from sammp_ext.runs import load_trained

    trained = load_trained(args.run, map_location=torch.device("cpu"))
    model, cfg = trained.model, trained.config
    model.eval()
    if cfg.model.lanes:
        dataset = SceneDataset.for_model(args.data, args.split, cfg)
    else:
        dataset = SceneDataset(args.data, args.split)
    rate_hz, future = dataset.scenes_config.rate_hz, dataset.scenes_config.future
    horizons = whole_seconds(future, rate_hz)

    def load() -> list:  # type: ignore[type-arg]
        return list(iter_batches(dataset, args.batch_size, limit=args.max_batches, progress=False))

    load_s = _best(args.repeats, load)
    batches = load()
    scenes = sum(len(b) for b in batches)

    def infer() -> None:
        with torch.no_grad():
            for batch in batches:
                model(batch)

    model_s = _best(args.repeats, infer)
    getattr(scoring, "_FITS", {}).clear()
    start = time.perf_counter()
    cv = fit_baseline(args.data, progress=False)
    fit_s = time.perf_counter() - start

    rule, sigma_min = cfg.evaluation.most_probable, cfg.model.sigma_min

    def accumulate(forecasts: list[torch.Tensor]) -> float:
        acc = MetricAccumulator(horizons, rate_hz=rate_hz, rule="last", sigma_min=0.1)
        start = time.perf_counter()
        for batch, mixture in zip(batches, forecasts, strict=True):
            acc.update(mixture, batch.fut, batch.fut_mask, batch.agent_mask, batch.ego_index)
        return time.perf_counter() - start

    predict_s = _best(args.repeats, lambda: [cv.predict_batch(b, future) for b in batches])
    cv_forecasts = [cv.predict_batch(b, future) for b in batches]
    cv_metrics_s = min(accumulate(cv_forecasts) for _ in range(args.repeats))
    del cv_forecasts
    model_metrics_s = float("inf")
    for _ in range(args.repeats):  # the model's forecasts one batch at a time (memory)
        total = 0.0
        acc = MetricAccumulator(horizons, rate_hz=rate_hz, rule=rule, sigma_min=sigma_min)
        with torch.no_grad():
            for batch in batches:
                mixture = model(batch)
                start = time.perf_counter()
                acc.update(mixture, batch.fut, batch.fut_mask, batch.agent_mask, batch.ego_index)
                total += time.perf_counter() - start
        model_metrics_s = min(model_metrics_s, total)

    def run_evaluate(baseline: bool) -> None:
        getattr(scoring, "_FITS", {}).clear()  # a fresh command fits the baseline
        evaluate(
            [args.run],
            cache=args.data,
            split=args.split,
            baseline=baseline,
            batch_size=args.batch_size,
            max_batches=args.max_batches,
            device="cpu",
            progress=False,
        )

    plain_s = _best(args.repeats, lambda: run_evaluate(False))
    with_cv_s = _best(args.repeats, lambda: run_evaluate(True))

    def row(name: str, seconds: float) -> str:
        rate = scenes / seconds
        cells = [f"{seconds:.3g}", f"{rate:,.0f}", f"{seconds / model_s:.3g}"]
        return "| " + " | ".join([name, *cells]) + " |"

    lines = [
        f"Run `{args.run}` ({'lane' if cfg.model.lanes else 'base'} model), "
        f"`{args.data}` split {args.split}: {scenes:,} scenes in {len(batches)} batches of "
        f"{args.batch_size}; {torch.get_num_threads()} torch thread(s), best of "
        f"{args.repeats}.",
        "",
        "| measure | s | scenes/s | time / the model's |",
        "|---|---:|---:|---:|",
        row("model inference alone (batches pre-loaded)", model_s),
        row("`evaluate`, without CV", plain_s),
        row("`evaluate --baseline cv` (fit included)", with_cv_s),
        "",
        "Parts (the same batches):",
        "",
        "| part | s | scenes/s | time / the model's |",
        "|---|---:|---:|---:|",
        row("loading the batches (`iter_batches`)", load_s),
        row("metrics of the model's forecast", model_metrics_s),
        row("CV forecast (`predict_batch`)", predict_s),
        row("metrics of the CV forecast", cv_metrics_s),
        row("CV fit on the training split (once)", fit_s),
        "",
        f"Rate of `evaluate` without CV / the model's: {model_s / plain_s:.2f}; with CV: "
        f"{model_s / with_cv_s:.2f} (goal >= 0.5).",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", type=Path, required=True, help="a trained run folder")
    parser.add_argument("--data", type=Path, required=True, help="its scene cache")
    parser.add_argument("--split", default="test", choices=["train", "val", "test"])
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--max-batches", type=int, default=0, help="0: the whole split")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--repeats", type=int, default=1, help="runs per measure (best kept)")
    parser.add_argument(
        "--out", type=Path, default=REPO / "benchmarks/results/evaluation_throughput.md"
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    write_report("evaluation_throughput.py", measure(args), args.out, argv)


if __name__ == "__main__":
    main()
