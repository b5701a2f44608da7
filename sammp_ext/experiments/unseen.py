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
BASELINE = "cv"  # the CV Kalman row: what the roads' own difficulty adds to a model's gap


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


def _values(entry: dict[str, Any], model: str, score: str) -> np.ndarray:
    """(H, seeds) per-seed values of a model's score at one location (CV: one "seed")."""
    value = entry[model][score]
    if model == BASELINE:
        return np.asarray(value, dtype=np.float64)[:, None]
    return np.array([h["values"] for h in value], dtype=np.float64)


def _counts(entry: dict[str, Any], model: str) -> np.ndarray:
    """(H,) egos scored at one location."""
    count = entry[model]["count"]
    if model == BASELINE:
        return np.asarray(count, dtype=np.float64)
    return np.array([h["mean"] for h in count], dtype=np.float64)


def family_of(road: str) -> str:
    """The family of a generated road's name ``<family>-<seed>``."""
    return road.rsplit("-", 1)[0]


def _pooled(target: dict[str, Any], model: str, score: str, family: str | None) -> np.ndarray:
    """(H, seeds) values over the whole target, or over its roads of one family (each
    road weighted by its egos scored, as the pooled row weighs them)."""
    if family is None:
        return _values(target[POOLED], model, score)
    roads = [e for where, e in target.items() if where != POOLED and family_of(where) == family]
    counts = np.stack([_counts(e, model) for e in roads])[:, :, None]  # (R, H, 1)
    values = np.stack([_values(e, model, score) for e in roads])  # (R, H, seeds)
    return np.asarray((values * counts).sum(0) / counts.sum(0))


def _gap(seen: np.ndarray, unseen: np.ndarray, kind: str) -> np.ndarray:
    gap: np.ndarray = unseen / seen - 1 if kind == "relative" else unseen - seen
    return gap


def gaps(experiment: Experiment) -> tuple[dict[str, Any], dict[str, Any]]:
    """model (each variant, and CV) -> score -> {seen, unseen, gap}: each a list over
    horizons of {mean, low, high, values}, the gap per seed as ``SCORES`` says; and
    family -> model -> score -> the gap over that family's roads alone."""
    seen = experiment.summary["targets"][SEEN_TEST]
    unseen = experiment.summary["targets"][experiment.unseen]
    models = (*experiment.variants, BASELINE)
    out: dict[str, Any] = {}
    for model in models:
        out[model] = {}
        for score, kind in SCORES.items():
            a, b = _pooled(seen, model, score, None), _pooled(unseen, model, score, None)
            out[model][score] = {
                name: [_interval(row) for row in values]
                for name, values in (("seen", a), ("unseen", b), ("gap", _gap(a, b, kind)))
            }
    families = sorted(
        {family_of(w) for w in unseen if w != POOLED} & {family_of(w) for w in seen if w != POOLED}
    )
    by_family = {
        family: {
            model: {
                score: [
                    _interval(row)
                    for row in _gap(
                        _pooled(seen, model, score, family),
                        _pooled(unseen, model, score, family),
                        kind,
                    )
                ]
                for score, kind in SCORES.items()
            }
            for model in models
        }
        for family in families
    }
    return out, by_family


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
    found: dict[str, dict[str, Any]] = {}
    for e in experiments:
        models, families = gaps(e)
        found[e.name] = {"roads": e.roads, "frame": e.frame, "models": models, "families": families}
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
                            by_frame["ego_heading"]["models"][variant][score],
                            by_frame["world"]["models"][variant][score],
                        )
                    ]
                }
                for variant in by_frame["world"]["models"]
                if variant != BASELINE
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
    if not math.isfinite(half):  # one value (CV): no interval
        return f"{mean:+.1f}{unit}" if percent else f"{mean:.3f}"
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
            for variant, scores in e["models"].items():
                cells = []
                for h in range(len(horizons)):
                    s = scores[score]
                    cells += [_cell(s["seen"][h]), _cell(s["unseen"][h])]
                    cells.append(_cell(s["gap"][h], percent) if percent else _nats(s["gap"][h]))
                lines.append(
                    f"| {e['roads']} | {e['frame']} | {variant} | " + " | ".join(cells) + " |"
                )
        lines.append("")
    last = len(horizons) - 1
    lines += [
        f"## The gap per family at {horizons[last]:g} s",
        "",
        "Each family's roads alone (the seen roads of a family against its unseen ones); "
        "CV's gap is what the roads' own difficulty adds, learnt nothing.",
        "",
        "| N | frame | family | model | minFDE6 gap | MNLL gap |",
        "|---|---|---|---|---|---|",
    ]
    for e in summary["experiments"].values():
        for family, models in e["families"].items():
            for model, scores in models.items():
                fde, nll = scores["min_fde"][last], scores["mnll"][last]
                lines.append(
                    f"| {e['roads']} | {e['frame']} | {family} | {model} | "
                    f"{_cell(fde, True)} | {_nats(nll)} |"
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


def _nats(value: dict[str, Any]) -> str:
    half = (value["high"] - value["low"]) / 2
    if not math.isfinite(half):
        return f"{value['mean']:+.3f}"
    star = "*" if value["low"] > 0 or value["high"] < 0 else ""
    return f"{value['mean']:+.3f} ± {half:.3f}{star}"


def plot(summary: dict[str, Any], path: Path) -> Path:
    """minFDE6's relative gap at the last horizon against the number of training roads, per
    variant and frame (mean and 95 % interval over seeds)."""
    fig = new_figure((6.4, 4.2))
    ax = fig.add_subplot(1, 1, 1)
    series: dict[tuple[str, str], list[tuple[int, dict[str, Any]]]] = {}
    for e in summary["experiments"].values():
        for model, scores in e["models"].items():
            frame = "" if model == BASELINE else e["frame"]  # CV has no frame
            points = series.setdefault((model, frame), [])
            if all(n != e["roads"] for n, _ in points):
                points.append((e["roads"], scores["min_fde"]["gap"][-1]))
    for k, ((variant, frame), points) in enumerate(sorted(series.items())):
        points.sort(key=lambda p: p[0])
        xs = np.array([p[0] for p in points], dtype=np.float64) * (1 + 0.04 * (k - 1.5))
        ys = np.array([100 * p[1]["mean"] for p in points])
        err = np.array([100 * (p[1]["high"] - p[1]["low"]) / 2 for p in points])
        label = f"{variant}, {frame.replace('_', '-')}" if frame else variant
        ax.errorbar(xs, ys, yerr=np.nan_to_num(err), marker="o", capsize=3, label=label)
    ax.axhline(10.0, color="0.6", linestyle="--", linewidth=1, label="goal: within 10 %")
    ax.axhline(0.0, color="0.3", linewidth=0.8)
    ax.set_xscale("log", base=2)
    ax.set_yscale("symlog", linthresh=10.0)  # gaps of a few % to several 100 %
    ax.set_xlabel("training roads N")
    ax.set_ylabel(f"minFDE6 at {summary['horizons_s'][-1]:g} s: unseen / seen - 1 [%]")
    ax.grid(True, color="0.9")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_png(fig, path)
