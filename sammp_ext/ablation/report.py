"""The ablation's results: one row per variant (mean and standard deviation over seeds),
written as ``results.csv``, ``results.md`` and ``results.png``, each atomically, beside
``base_config.toml``, the config every run starts from (``write_base_config``), which the
report names with the command that trains one run.

The standard deviation is the sample one (``ddof=1``); with one seed it is NaN.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import shlex
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple, cast

import numpy as np

from sammp_ext.ablation.record import SCENES_FILE, RunRecord, read_scene_sums, run_dir
from sammp_ext.ablation.spec import Ablation, Variant, value_text
from sammp_ext.config import dumps, load_config
from sammp_ext.io import atomic_write_text
from sammp_ext.metrics import PAPER_HORIZONS_S
from sammp_ext.metrics.registry import INDICATORS, indicator_named
from sammp_ext.metrics.scores import Group

CSV_FILE, MD_FILE, PLOT_FILE = "results.csv", "results.md", "results.png"
BASE_CONFIG_FILE = "base_config.toml"
GROUP: Group = "ego"  # the paper's protocol: only the ego vehicle is scored
PLOTTED = ("mnll", "rmse")  # at the last horizon

Row = dict[str, Any]


def write_base_config(ablation: Ablation, out: Path) -> Path:
    """``out/base_config.toml``: the ablation's base config with its common overrides (a
    scenario's own keys, the file's ``[set]``, the caller's ``--set``) applied, written in
    full. Loaded on its own with a variant's keys and ``train.seed`` (``train_command``) it
    gives that run's config (``Ablation.config``, the name aside); the base file alone need
    not."""
    path = out / BASE_CONFIG_FILE
    config = load_config(ablation.base, ablation.common)
    common = ", ".join(f"{k} = {value_text(v)}" for k, v in ablation.common) or "nothing"
    head = (
        f"# The base config of ablation {ablation.name} ({ablation.path}): {ablation.base}\n"
        f"# with {common} set; each run adds its variant's keys and train.seed.\n"
    )
    atomic_write_text(path, head + dumps(config))
    return path


def rebased(ablation: Ablation, base_config: Path) -> Ablation:
    """The same ablation with ``base_config`` (``write_base_config``'s file) as its base and no
    common overrides: the same runs, named by a file that reproduces them."""
    return dataclasses.replace(ablation, base=base_config, common=())


def train_command(config_path: Path, variant: Variant, seed: int) -> str:
    """The command that trains one run of ``variant`` from ``write_base_config``'s file."""
    words = ["sammp-ext", "train", str(config_path)]
    for key, value in (*variant.overrides, ("train.seed", seed)):
        words += ["--set", f"{key}={value_text(value)}"]
    return shlex.join(words)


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
        for ind in INDICATORS:
            for i, h in enumerate(horizons):
                values = [r.metrics[GROUP][ind][i] for r in mine]
                mean, std = _mean_std(values)
                row[metric_column(ind.name, h, "mean")] = mean
                row[metric_column(ind.name, h, "std")] = std
        rows.append(row)
    return rows


def csv_text(rows: Sequence[Row]) -> str:
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=list(rows[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return out.getvalue()


def _pm(mean: float, std: float, digits: int) -> str:
    if not math.isfinite(mean):
        return "-"
    text = f"{mean:.{digits}f}"
    return text + (f" ± {std:.{digits}f}" if math.isfinite(std) else "")


def summary_table(rows: Sequence[Row], horizons: Sequence[float]) -> str:
    """Variant, seeds, parameters, training time and the plotted indicators at the last
    horizon (markdown)."""
    last = horizons[-1]
    heads = [f"{indicator_named(k).label} {last:g} s" for k in PLOTTED]
    lines = [
        "| variant | seeds | parameters | training time (s) | " + " | ".join(heads) + " |",
        "|---|---:|---:|---:|" + "---:|" * len(heads),
    ]
    for row in rows:
        time = _pm(row["train_s_mean"], row["train_s_std"], 2)
        cells = [
            _pm(
                row[metric_column(k, last, "mean")],
                row[metric_column(k, last, "std")],
                indicator_named(k).digits,
            )
            for k in PLOTTED
        ]
        lines.append(
            f"| {row['variant']} | {row['seeds']} | {row['params']} | {time} | "
            + " | ".join(cells)
            + " |"
        )
    return "\n".join(lines)


SceneSums = Mapping[tuple[str, int], Mapping[str, np.ndarray]]  # (variant, seed) -> sums


class Comparison(NamedTuple):
    """One variant against the reference at one horizon: the difference of the seed means,
    Welch's p over seeds, the paired scene-bootstrap interval of the difference (NaN
    without scene sums) and whether the difference survives both."""

    difference: float
    p: float
    low: float
    high: float
    significant: bool


def compare(
    records: Sequence[RunRecord],
    reference: str,
    other: str,
    indicator: str,
    horizons: Sequence[float],
    scene_sums: SceneSums | None = None,
    level: float = 0.05,
    resamples: int = 2000,
) -> list[Comparison | None]:
    """``other`` - ``reference`` in ``indicator`` (ego) at each horizon; None where either
    side has fewer than 2 finite seeds. Welch's t-test (unequal variances, two-sided,
    ``scipy.stats.ttest_ind(equal_var=False)``); with ``scene_sums`` (every run's per-scene
    sums, all on the same scenes) also the ``1 - level`` paired percentile bootstrap interval
    over scenes of the same difference of seed means, each seed's indicator recomputed on
    every resample of the scenes (``bootstrap_difference_interval``). Significant: p <
    ``level`` and, with scene sums, an interval that excludes 0."""
    from scipy import stats

    from sammp_ext.metrics.bootstrap import bootstrap_difference_interval

    ind = indicator_named(indicator)

    def values(variant: str, i: int) -> np.ndarray:
        v = np.array([r.metrics[GROUP][ind][i] for r in records if r.variant == variant])
        return cast(np.ndarray, v[np.isfinite(v)])

    def per_seed(sums: SceneSums, variant: str, quantity: str) -> list[np.ndarray] | None:
        """The variant's per-scene sums ``(S, H)``, one per seed; None without them."""
        runs = [sums.get((r.variant, r.seed)) for r in records if r.variant == variant]
        if not runs or any(a is None for a in runs):
            return None
        return [a[quantity] for a in runs if a is not None]

    interval = None
    if scene_sums is not None:
        quantity = ind.quantity
        runs_a = per_seed(scene_sums, other, quantity)
        runs_b = per_seed(scene_sums, reference, quantity)
        counts = per_seed(scene_sums, reference, "count")
        if runs_a and runs_b and counts and len({x.shape for x in (*runs_a, *runs_b)}) == 1:
            interval = bootstrap_difference_interval(
                runs_a, runs_b, counts[0], level=1 - level, resamples=resamples,
                sqrt=ind.sqrt,
            )  # fmt: skip
    out: list[Comparison | None] = []
    for i in range(len(horizons)):
        a, b = values(other, i), values(reference, i)
        if len(a) < 2 or len(b) < 2:
            out.append(None)
            continue
        p = float(stats.ttest_ind(a, b, equal_var=False).pvalue)
        low, high = (math.nan, math.nan) if interval is None else (interval[0][i], interval[1][i])
        excludes_zero = interval is None or low > 0 or high < 0
        out.append(
            Comparison(float(a.mean() - b.mean()), p, low, high, p < level and excludes_zero)
        )
    return out


def p_text(p: float) -> str:
    """``p 0.04``, or ``p < 0.01`` below that (two decimals say all a table needs)."""
    return "p < 0.01" if p < 0.01 else f"p {p:.2f}"


def significant_cells(
    records: Sequence[RunRecord],
    reference: str,
    other: str,
    indicator: str,
    horizons: Sequence[float],
    scene_sums: SceneSums | None = None,
) -> tuple[list[float], list[float]]:
    """The horizons where ``other`` is significantly better (lower) and worse than
    ``reference`` in ``indicator`` (``compare``)."""
    cells = compare(records, reference, other, indicator, horizons, scene_sums)
    better = [
        h for h, c in zip(horizons, cells, strict=True) if c and c.significant and c.difference < 0
    ]
    worse = [
        h for h, c in zip(horizons, cells, strict=True) if c and c.significant and c.difference > 0
    ]
    return better, worse


def significance_table(
    records: Sequence[RunRecord],
    variants: Sequence[str],
    horizons: Sequence[float],
    scene_sums: SceneSums | None = None,
    level: float = 0.05,
) -> str:
    """Every variant against the first, per indicator of ``PLOTTED`` and horizon
    (``compare``): ``difference (p P, [low, high])``, ``*`` where significant, "-" with
    fewer than 2 seeds on a side."""
    reference, others = variants[0], variants[1:]
    heads = [f"{indicator_named(k).label} {h:g} s" for k in PLOTTED for h in horizons]
    lines = [
        f"| variant - {reference} | " + " | ".join(heads) + " |",
        "|---|" + "---:|" * len(heads),
    ]
    for other in others:
        cells = []
        for name in PLOTTED:
            for c in compare(records, reference, other, name, horizons, scene_sums, level):
                if c is None:
                    cells.append("-")
                    continue
                text = f"{c.difference:+.2f} ({p_text(c.p)}"
                if math.isfinite(c.low):
                    text += f", [{c.low:+.2f}, {c.high:+.2f}]"
                cells.append(text + ")" + ("*" if c.significant else ""))
        lines.append(f"| {other} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def markdown_text(
    ablation: Ablation,
    rows: Sequence[Row],
    horizons: Sequence[float],
    failures: Sequence[str],
    records: Sequence[RunRecord] = (),
    scene_sums: SceneSums | None = None,
    base_config: Path | None = None,
) -> str:
    """``results.md``. ``base_config``: ``write_base_config``'s file, which the text names
    (with the command of one run) as the config every run starts from."""
    common = ", ".join(f"`{k} = {value_text(v)}`" for k, v in ablation.common) or "none"
    lines = [f"# Ablation `{ablation.name}`", ""]
    if ablation.description:
        lines += [ablation.description.strip(), ""]
    seeds = ", ".join(map(str, ablation.seeds))
    if base_config is None:
        source = f"base config `{ablation.base}`, seeds {seeds}; set on every variant: {common}."
    else:
        example = ablation.variants[-1]
        source = (
            f"base config `{base_config}` (`{ablation.base}` with {common} set), seeds "
            f"{seeds}; each run is that file with its variant's keys and `train.seed`, e.g. "
            f"`{train_command(base_config, example, ablation.seeds[0])}`."
        )
    lines += [
        f"From `{ablation.path}`: {source}",
        "Test split, ego vehicle; mean ± sample standard deviation over the seeds that "
        "finished; training time is wall time per run.",
        "",
        summary_table(rows, horizons),
        "",
        f"![{indicator_named(PLOTTED[0]).label} at {horizons[-1]:g} s]({PLOT_FILE})",
        "",
    ]
    heads = " | ".join(f"{h:g} s" for h in horizons)
    for ind in INDICATORS:
        lines += [f"## {ind.label}", "", f"| variant | {heads} |"]
        lines.append("|---|" + "---:|" * len(horizons))
        for row in rows:
            cells = [
                _pm(
                    row[metric_column(ind.name, h, "mean")],
                    row[metric_column(ind.name, h, "std")],
                    ind.digits,
                )
                for h in horizons
            ]
            lines.append(f"| {row['variant']} | " + " | ".join(cells) + " |")
        lines.append("")
    if records:
        lines += _significance_section(ablation, records, horizons, scene_sums)
    if failures:
        lines += ["## Failed runs", "", *(f"- {f}" for f in failures), ""]
    return "\n".join(lines)


def _significance_section(
    ablation: Ablation,
    records: Sequence[RunRecord],
    horizons: Sequence[float],
    scene_sums: SceneSums | None,
) -> list[str]:
    names = [v.name for v in ablation.variants]
    if len(names) < 2:
        return []
    scenes = (
        "[low, high]: the 95 % paired bootstrap interval over the test scenes of the same "
        "difference (the indicator averaged over seeds scene by scene, 2 000 resamples). "
        "* where it survives both: p < 0.05 and an interval that excludes 0."
        if scene_sums
        else "* where p < 0.05 (no per-scene sums were found: seeds only)."
    )
    return [
        f"## Against `{names[0]}`",
        "",
        f"Difference of the seed means (variant - {names[0]}); p: Welch's t-test over the "
        f"seeds (two-sided, unequal variances); {scenes} The number of comparisons is not "
        "corrected for: among 10 cells, one * in twenty variants is chance.",
        "",
        significance_table(records, names, horizons, scene_sums),
        "",
    ]


def plot(ablation: Ablation, records: Sequence[RunRecord], rows: Sequence[Row], path: Path) -> None:
    """The plotted indicators at the last horizon per variant: mean with a standard
    deviation error bar, and each seed as a dot."""
    from sammp_ext.canvas import new_figure, save_png

    horizons = horizons_of(records)
    last, i = horizons[-1], len(horizons) - 1
    names = [row["variant"] for row in rows]
    x = np.arange(len(names))
    fig = new_figure((max(4.0, 1.1 * len(names) + 2.0) * len(PLOTTED) / 1.5, 4.0))
    for j, name in enumerate(PLOTTED):
        ind = indicator_named(name)
        ax = fig.add_subplot(1, len(PLOTTED), j + 1)
        mean = np.array([row[metric_column(name, last, "mean")] for row in rows], float)
        std = np.array([row[metric_column(name, last, "std")] for row in rows], float)
        ax.errorbar(x, mean, yerr=np.nan_to_num(std), fmt="o", capsize=5, color="C0", zorder=3)
        for k, variant in enumerate(names):
            seeds = [r.metrics[GROUP][ind][i] for r in records if r.variant == variant]
            ax.plot(np.full(len(seeds), k + 0.12), seeds, ".", color="C1", alpha=0.7)
        tilted = max(map(len, names)) > 8
        ax.set_xticks(x, names, rotation=30 if tilted else 0, ha="right" if tilted else "center")
        ax.set_xlim(-0.5, len(names) - 0.5)
        ax.set_ylabel(f"{ind.label} at {last:g} s")
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(f"{ablation.name}: mean ± std over seeds (dots: seeds)")
    fig.tight_layout()
    save_png(fig, path, dpi=120)


def scene_sums_of(records: Sequence[RunRecord], out: Path) -> dict[tuple[str, int], Any] | None:
    """The ego group's per-scene sums of every run under ``out``; None if one is missing (runs
    scored before they were kept)."""
    sums = {}
    for r in records:
        folder = run_dir(out, r.variant, r.seed)
        if not (folder / SCENES_FILE).is_file():
            return None
        sums[r.variant, r.seed] = read_scene_sums(folder, GROUP)
    return sums


def write_reports(
    ablation: Ablation, records: Sequence[RunRecord], out: Path, failures: Sequence[str] = ()
) -> tuple[list[Row], tuple[Path, Path, Path]]:
    """Write ``results.csv``, ``results.md``, ``results.png`` and ``base_config.toml`` into
    ``out``; return the rows and the first three paths."""
    rows = summarize(ablation, records)
    horizons = horizons_of(records)
    paths = (out / CSV_FILE, out / MD_FILE, out / PLOT_FILE)
    atomic_write_text(paths[0], csv_text(rows))
    base_config = write_base_config(ablation, out)
    sums = scene_sums_of(records, out)
    text = markdown_text(ablation, rows, horizons, failures, records, sums, base_config)
    atomic_write_text(paths[1], text)
    plot(ablation, records, rows, paths[2])
    return rows, paths
