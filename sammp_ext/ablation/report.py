"""The ablation's results: one row per variant (mean and standard deviation over seeds),
written as ``results.csv``, ``results.md`` and ``results.png``, each atomically.

The standard deviation is the sample one (``ddof=1``); with one seed it is NaN.
"""

from __future__ import annotations

import csv
import io
import math
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sammp_ext.ablation.record import RunRecord
from sammp_ext.ablation.spec import Ablation, value_text
from sammp_ext.config import atomic_write_text
from sammp_ext.evaluation import INDICATORS
from sammp_ext.metrics import PAPER_HORIZONS_S

CSV_FILE, MD_FILE, PLOT_FILE = "results.csv", "results.md", "results.png"
GROUP = "ego"  # the paper's protocol: only the ego vehicle is scored
PLOTTED = ("mnll", "rmse")  # at the last horizon
_LABELS = {"mnll": "MNLL", "rmse": "RMSE (m)", "fde": "FDE (m)", "mr": "MR"}

Row = dict[str, Any]


def horizon_label(h: float) -> str:
    return f"{h:g}s"


def metric_column(indicator: str, h: float, stat: str) -> str:
    """``mnll_5s_mean``: the column of an indicator at a horizon, ``stat`` mean or std."""
    return f"{indicator}_{horizon_label(h)}_{stat}"


def _mean_std(values: Sequence[float]) -> tuple[float, float]:
    if not values:
        return math.nan, math.nan
    array = np.asarray(values, dtype=float)
    return float(array.mean()), float(array.std(ddof=1)) if len(array) > 1 else math.nan


def horizons_of(records: Sequence[RunRecord]) -> tuple[float, ...]:
    horizons = {r.horizons_s for r in records} or {PAPER_HORIZONS_S}
    if len(horizons) > 1:
        raise ValueError(f"runs scored at different horizons: {sorted(horizons)}")
    (only,) = horizons
    return only


def varied_keys(ablation: Ablation) -> list[str]:
    """The ``section.key``s any variant sets, in order of first appearance."""
    return list(dict.fromkeys(k for v in ablation.variants for k, _ in v.overrides))


def summarize(ablation: Ablation, records: Sequence[RunRecord]) -> list[Row]:
    """One row per variant (file order), over its finished seeds: the varied keys' values,
    ``seeds``, ``params``, ``train_s_mean``/``_std`` and ``metric_column`` for each
    indicator and horizon (ego vehicle)."""
    horizons = horizons_of(records)
    keys = varied_keys(ablation)
    rows = []
    for variant in ablation.variants:
        mine = [r for r in records if r.variant == variant.name]
        overrides = dict(variant.overrides)
        row: Row = {"variant": variant.name}
        row.update({k: value_text(overrides[k]) if k in overrides else "" for k in keys})
        row["seeds"] = len(mine)
        row["params"] = mine[0].params if mine else ""
        row["train_s_mean"], row["train_s_std"] = _mean_std([r.train_s for r in mine])
        for indicator in INDICATORS:
            for i, h in enumerate(horizons):
                values = [r.metrics[GROUP][indicator][i] for r in mine]
                mean, std = _mean_std(values)
                row[metric_column(indicator, h, "mean")] = mean
                row[metric_column(indicator, h, "std")] = std
        rows.append(row)
    return rows


def csv_text(rows: Sequence[Row]) -> str:
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=list(rows[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return out.getvalue()


def _pm(mean: float, std: float, indicator: str) -> str:
    if not math.isfinite(mean):
        return "-"
    digits = 3 if indicator == "mr" else 2
    text = f"{mean:.{digits}f}"
    return text + (f" ± {std:.{digits}f}" if math.isfinite(std) else "")


def summary_table(rows: Sequence[Row], horizons: Sequence[float]) -> str:
    """Variant, seeds, parameters, training time and the plotted indicators at the last
    horizon (markdown)."""
    last = horizons[-1]
    heads = [f"{_LABELS[k]} {last:g} s" for k in PLOTTED]
    lines = [
        "| variant | seeds | parameters | training time (s) | " + " | ".join(heads) + " |",
        "|---|---:|---:|---:|" + "---:|" * len(heads),
    ]
    for row in rows:
        time = _pm(row["train_s_mean"], row["train_s_std"], "time")
        cells = [
            _pm(row[metric_column(k, last, "mean")], row[metric_column(k, last, "std")], k)
            for k in PLOTTED
        ]
        lines.append(
            f"| {row['variant']} | {row['seeds']} | {row['params']} | {time} | "
            + " | ".join(cells)
            + " |"
        )
    return "\n".join(lines)


def welch_table(
    records: Sequence[RunRecord],
    variants: Sequence[str],
    horizons: Sequence[float],
    level: float = 0.05,
) -> str:
    """Every variant against the first, per indicator of ``PLOTTED`` and horizon: the
    difference of the seed means and Welch's t-test over seeds (unequal variances, two-sided,
    ``scipy.stats.ttest_ind(equal_var=False)``); ``*`` where p < ``level``. Needs >= 2 seeds
    on both sides ("-" otherwise). Seeds only: the scenes' own spread is not in it."""
    from scipy import stats

    reference, others = variants[0], variants[1:]
    heads = [f"{_LABELS[k]} {h:g} s" for k in PLOTTED for h in horizons]
    lines = [
        f"| variant - {reference} | " + " | ".join(heads) + " |",
        "|---|" + "---:|" * len(heads),
    ]

    def values(variant: str, indicator: str, i: int) -> np.ndarray:
        return np.array(
            [r.metrics[GROUP][indicator][i] for r in records if r.variant == variant], float
        )

    for other in others:
        cells = []
        for indicator in PLOTTED:
            for i in range(len(horizons)):
                a, b = values(other, indicator, i), values(reference, indicator, i)
                a, b = a[np.isfinite(a)], b[np.isfinite(b)]
                if len(a) < 2 or len(b) < 2:
                    cells.append("-")
                    continue
                p = float(stats.ttest_ind(a, b, equal_var=False).pvalue)
                mark = "*" if p < level else ""
                cells.append(f"{a.mean() - b.mean():+.2f} (p {p:.2f}){mark}")
        lines.append(f"| {other} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def markdown_text(
    ablation: Ablation,
    rows: Sequence[Row],
    horizons: Sequence[float],
    failures: Sequence[str],
    records: Sequence[RunRecord] = (),
) -> str:
    common = ", ".join(f"`{k} = {value_text(v)}`" for k, v in ablation.common) or "none"
    lines = [f"# Ablation `{ablation.name}`", ""]
    if ablation.description:
        lines += [ablation.description.strip(), ""]
    lines += [
        f"From `{ablation.path}`: base config `{ablation.base}`, seeds "
        f"{', '.join(map(str, ablation.seeds))}; set on every variant: {common}.",
        "Test split, ego vehicle; mean ± sample standard deviation over the seeds that "
        "finished; training time is wall time per run.",
        "",
        summary_table(rows, horizons),
        "",
        f"![{_LABELS[PLOTTED[0]]} at {horizons[-1]:g} s]({PLOT_FILE})",
        "",
    ]
    heads = " | ".join(f"{h:g} s" for h in horizons)
    for indicator in INDICATORS:
        lines += [f"## {_LABELS[indicator]}", "", f"| variant | {heads} |"]
        lines.append("|---|" + "---:|" * len(horizons))
        for row in rows:
            cells = [
                _pm(
                    row[metric_column(indicator, h, "mean")],
                    row[metric_column(indicator, h, "std")],
                    indicator,
                )
                for h in horizons
            ]
            lines.append(f"| {row['variant']} | " + " | ".join(cells) + " |")
        lines.append("")
    if records:
        lines += _significance_section(ablation, records, horizons)
    if failures:
        lines += ["## Failed runs", "", *(f"- {f}" for f in failures), ""]
    return "\n".join(lines)


def _significance_section(
    ablation: Ablation, records: Sequence[RunRecord], horizons: Sequence[float]
) -> list[str]:
    names = [v.name for v in ablation.variants]
    if len(names) < 2:
        return []
    return [
        f"## Against `{names[0]}`",
        "",
        f"Difference of the seed means (variant - {names[0]}) and Welch's t-test over the seeds "
        "(two-sided); * where p < 0.05. The seeds' spread only: a difference within the test "
        "scenes' own spread (`sammp-ext evaluate --ci`) is not a result either.",
        "",
        welch_table(records, names, horizons),
        "",
    ]


def _atomic_png(fig: Any, path: Path) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        os.fchmod(fd, 0o644)
        with os.fdopen(fd, "wb") as fh:
            fig.savefig(fh, format="png", dpi=120)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def plot(ablation: Ablation, records: Sequence[RunRecord], rows: Sequence[Row], path: Path) -> None:
    """The plotted indicators at the last horizon per variant: mean with a standard
    deviation error bar, and each seed as a dot."""
    from matplotlib.figure import Figure  # no pyplot: no global state, no display needed

    horizons = horizons_of(records)
    last, i = horizons[-1], len(horizons) - 1
    names = [row["variant"] for row in rows]
    x = np.arange(len(names))
    fig = Figure(figsize=(max(4.0, 1.1 * len(names) + 2.0) * len(PLOTTED) / 1.5, 4.0))
    for j, indicator in enumerate(PLOTTED):
        ax = fig.add_subplot(1, len(PLOTTED), j + 1)
        mean = np.array([row[metric_column(indicator, last, "mean")] for row in rows], float)
        std = np.array([row[metric_column(indicator, last, "std")] for row in rows], float)
        ax.errorbar(x, mean, yerr=np.nan_to_num(std), fmt="o", capsize=5, color="C0", zorder=3)
        for k, name in enumerate(names):
            seeds = [r.metrics[GROUP][indicator][i] for r in records if r.variant == name]
            ax.plot(np.full(len(seeds), k + 0.12), seeds, ".", color="C1", alpha=0.7)
        tilted = max(map(len, names)) > 8
        ax.set_xticks(x, names, rotation=30 if tilted else 0, ha="right" if tilted else "center")
        ax.set_xlim(-0.5, len(names) - 0.5)
        ax.set_ylabel(f"{_LABELS[indicator]} at {last:g} s")
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(f"{ablation.name}: mean ± std over seeds (dots: seeds)")
    fig.tight_layout()
    _atomic_png(fig, path)


def write_reports(
    ablation: Ablation, records: Sequence[RunRecord], out: Path, failures: Sequence[str] = ()
) -> tuple[list[Row], tuple[Path, Path, Path]]:
    """Write ``results.csv``, ``results.md`` and ``results.png`` into ``out``; return the
    rows and the three paths."""
    rows = summarize(ablation, records)
    horizons = horizons_of(records)
    paths = (out / CSV_FILE, out / MD_FILE, out / PLOT_FILE)
    atomic_write_text(paths[0], csv_text(rows))
    atomic_write_text(paths[1], markdown_text(ablation, rows, horizons, failures, records))
    plot(ablation, records, rows, paths[2])
    return rows, paths
