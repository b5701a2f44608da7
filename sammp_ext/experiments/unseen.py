"""Seen against unseen roads: what a model loses on roads it was not trained on.

Reads the ``results.json`` of held-out experiments on generated roads (``run_interaction``
on ``configs/roads/unseen_*.toml``: the training roads' test split is the target
``seen-test``, the roads of other seeds a held-out group) and reports, per experiment
(its number of training roads N and its frame) and variant, for minFDE6 and MNLL at each
horizon: the score on the seen roads' test split, on the unseen roads, and the **gap**
between them, computed per seed (the same model on both) and summarised with a 95 % t
interval over seeds: minFDE6 as ``unseen / seen - 1`` (relative), MNLL as
``unseen - seen`` (nats). Then, across experiments of the same N, the base model's gap in
the ego-heading frame against the world frame (Welch over seeds): does turning the scene to
the ego's heading make the base model generalise better.

Writes ``unseen.md``, ``unseen.json`` and ``unseen.png`` (minFDE6's gap at the last
horizon against N, per variant and frame).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sammp_ext.canvas import new_figure, save_png
from sammp_ext.errors import ConfigError
from sammp_ext.experiments.interaction import (
    HORIZONS_S,
    POOLED,
    SEEN_TEST,
    load_interaction,
    run_config,
    training_config,
    welch_interval,
)
from sammp_ext.io import atomic_write_text
from sammp_ext.metrics.intervals import seed_interval

SCORES = {"min_fde": "relative", "mnll": "difference"}  # score -> how its gap is taken


@dataclass(frozen=True)
class Experiment:
    """One experiment's results: its name, training roads N, frame and held-out target."""

    name: str
    roads: int
    frame: str
    unseen: str
    summary: dict[str, Any]
    variants: tuple[str, ...]


def _load(path: Path) -> Experiment:
    experiment = load_interaction(path)
    results = experiment.out / "results.json"
    if not results.is_file():
        raise ConfigError(f"{path}: no {results}; run `sammp-ext interaction {path}` first")
    summary = json.loads(results.read_text())
    if SEEN_TEST not in summary["targets"] or len(experiment.held_out) != 1:
        raise ConfigError(
            f"{path}: expected a split by id (a {SEEN_TEST!r} target) and one held-out target"
        )
    frames = {
        run_config(experiment, v, experiment.seeds[0]).model.frame for v in experiment.variants
    }
    if len(frames) != 1:
        raise ConfigError(f"{path}: the variants use several frames {sorted(frames)}; expected one")
    return Experiment(
        name=path.stem,
        roads=len(training_config(experiment).data.locations),
        frame=frames.pop(),
        unseen=next(iter(experiment.held_out)),
        summary=summary,
        variants=tuple(experiment.variants),
    )


def _values(entry: dict[str, Any], variant: str, score: str) -> np.ndarray:
    """(H, seeds) per-seed values of a variant's score."""
    return np.array([h["values"] for h in entry[variant][score]], dtype=np.float64)


def gaps(experiment: Experiment) -> dict[str, dict[str, Any]]:
    """variant -> score -> {seen, unseen, gap}: each a list over horizons of
    {mean, low, high, values}, the gap per seed as ``SCORES`` says."""
    seen = experiment.summary["targets"][SEEN_TEST][POOLED]
    unseen = experiment.summary["targets"][experiment.unseen][POOLED]
    out: dict[str, dict[str, Any]] = {}
    for variant in experiment.variants:
        out[variant] = {}
        for score, kind in SCORES.items():
            a, b = _values(seen, variant, score), _values(unseen, variant, score)
            gap = b / a - 1 if kind == "relative" else b - a
            out[variant][score] = {
                name: [_interval(row) for row in values]
                for name, values in (("seen", a), ("unseen", b), ("gap", gap))
            }
    return out


def _interval(values: np.ndarray) -> dict[str, Any]:
    got = seed_interval(values.tolist())
    return {"mean": got.mean, "low": got.low, "high": got.high, "values": values.tolist()}


@dataclass(frozen=True)
class UnseenReport:
    out: Path
    table: str
    files: tuple[Path, ...]


def unseen_report(paths: Sequence[str | Path], out: str | Path) -> UnseenReport:
    """The seen-against-unseen report of the experiment files ``paths`` into ``out``."""
    experiments = [_load(Path(p)) for p in paths]
    found: dict[str, dict[str, Any]] = {
        e.name: {"roads": e.roads, "frame": e.frame, "variants": gaps(e)} for e in experiments
    }
    frames: dict[str, Any] = {}
    for n in sorted({e.roads for e in experiments}):
        by_frame = {e.frame: found[e.name] for e in experiments if e.roads == n}
        if {"world", "ego_heading"} <= set(by_frame):
            frames[str(n)] = {
                variant: {
                    score: [
                        welch_interval(ego["gap"][h]["values"], world["gap"][h]["values"])
                        for h in range(len(HORIZONS_S))
                    ]
                    for score in SCORES
                    for ego, world in [
                        (
                            by_frame["ego_heading"]["variants"][variant][score],
                            by_frame["world"]["variants"][variant][score],
                        )
                    ]
                }
                for variant in by_frame["world"]["variants"]
            }
    summary = {"horizons_s": list(HORIZONS_S), "experiments": found, "ego_minus_world": frames}
    table = markdown(summary)
    out = Path(out)
    files = (
        _write(out / "unseen.json", json.dumps(summary, indent=2) + "\n"),
        _write(out / "unseen.md", table),
        plot(summary, out / "unseen.png"),
    )
    return UnseenReport(out, table, files)


def _write(path: Path, text: str) -> Path:
    atomic_write_text(path, text)
    return path


def _cell(value: dict[str, Any], percent: bool = False) -> str:
    scale, unit = (100.0, " %") if percent else (1.0, "")
    half = (value["high"] - value["low"]) / 2 * scale
    mean = value["mean"] * scale
    if not math.isfinite(half):
        return f"{mean:.2f}{unit}"
    star = "*" if value["low"] > 0 or value["high"] < 0 else ""
    return f"{mean:+.1f} ± {half:.1f}{unit}{star}" if percent else f"{mean:.3f} ± {half:.3f}"


def markdown(summary: dict[str, Any]) -> str:
    horizons = summary["horizons_s"]
    lines = [
        "# Seen against unseen roads",
        "",
        "Per experiment (training roads N, frame) and variant: the score on the training "
        "roads' test split (seen), on the 8 roads of other seeds (unseen), and the gap "
        "computed per seed (minFDE6: unseen / seen - 1; MNLL: unseen - seen, nats), mean "
        "± 95 % t interval over seeds; `*` where the interval excludes 0.",
        "",
    ]
    for score, what in (("min_fde", "minFDE6 [m]"), ("mnll", "MNLL [nats]")):
        percent = SCORES[score] == "relative"
        lines += [f"## {what}", ""]
        head = " | ".join(f"seen {h:g} s | unseen {h:g} s | gap {h:g} s" for h in horizons)
        lines += [f"| N | frame | model | {head} |", "|" + "---|" * (3 + 3 * len(horizons))]
        for e in summary["experiments"].values():
            for variant, scores in e["variants"].items():
                cells = []
                for h in range(len(horizons)):
                    s = scores[score]
                    cells += [_cell(s["seen"][h]), _cell(s["unseen"][h])]
                    cells.append(_cell(s["gap"][h], percent) if percent else _gap(s["gap"][h]))
                lines.append(
                    f"| {e['roads']} | {e['frame']} | {variant} | " + " | ".join(cells) + " |"
                )
        lines.append("")
    if summary["ego_minus_world"]:
        lines += [
            "## The gap in the ego-heading frame minus the gap in the world frame",
            "",
            "Welch's interval over seeds of (ego-heading gap) - (world gap); negative: the "
            "ego-heading frame loses less from seen to unseen roads.",
            "",
            "| N | model | score | " + " | ".join(f"{h:g} s" for h in horizons) + " |",
            "|" + "---|" * (3 + len(horizons)),
        ]
        for n, variants in summary["ego_minus_world"].items():
            for variant, scores in variants.items():
                for score, values in scores.items():
                    scale = 100.0 if SCORES[score] == "relative" else 1.0
                    unit = " pp" if scale == 100.0 else ""
                    cells = [
                        f"{v['diff'] * scale:+.2f}{unit} [{v['low'] * scale:+.2f}, "
                        f"{v['high'] * scale:+.2f}]"
                        + ("*" if v["low"] > 0 or v["high"] < 0 else "")
                        for v in values
                    ]
                    lines.append(f"| {n} | {variant} | {score} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines) + "\n"


def _gap(value: dict[str, Any]) -> str:
    half = (value["high"] - value["low"]) / 2
    star = "*" if value["low"] > 0 or value["high"] < 0 else ""
    return f"{value['mean']:+.3f} ± {half:.3f}{star}"


def plot(summary: dict[str, Any], path: Path) -> Path:
    """minFDE6's relative gap at the last horizon against the number of training roads, per
    variant and frame (mean and 95 % interval over seeds)."""
    fig = new_figure((6.4, 4.2))
    ax = fig.add_subplot(1, 1, 1)
    series: dict[tuple[str, str], list[tuple[int, dict[str, Any]]]] = {}
    for e in summary["experiments"].values():
        for variant, scores in e["variants"].items():
            series.setdefault((variant, e["frame"]), []).append(
                (e["roads"], scores["min_fde"]["gap"][-1])
            )
    for k, ((variant, frame), points) in enumerate(sorted(series.items())):
        points.sort(key=lambda p: p[0])
        xs = np.array([p[0] for p in points], dtype=np.float64) * (1 + 0.04 * (k - 1.5))
        ys = np.array([100 * p[1]["mean"] for p in points])
        err = np.array([100 * (p[1]["high"] - p[1]["low"]) / 2 for p in points])
        ax.errorbar(xs, ys, yerr=np.nan_to_num(err), marker="o", capsize=3,
                    label=f"{variant}, {frame.replace('_', '-')}")  # fmt: skip
    ax.axhline(10.0, color="0.6", linestyle="--", linewidth=1, label="goal: within 10 %")
    ax.axhline(0.0, color="0.3", linewidth=0.8)
    ax.set_xscale("log", base=2)
    ax.set_xlabel("training roads N")
    ax.set_ylabel(f"minFDE6 at {summary['horizons_s'][-1]:g} s: unseen / seen - 1 [%]")
    ax.grid(True, color="0.9")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_png(fig, path)
