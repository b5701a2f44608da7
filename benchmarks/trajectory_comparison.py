"""OT mode tracking against component-chaining baselines on synthetic futures with known modes.

Prints markdown tables (one per regime) and writes an example figure. Reproducible:

    .venv/bin/python benchmarks/trajectory_comparison.py --agents 2000 --seed 0

Regimes: the same scenario kinds (lane keep, lane change, three-way split, braking) turned
into 6-component mixtures in three ways: persistent components in their original order (a
decoder whose indices are tied over time), the same shuffled at every step, and components
that change branch with probability 0.1 per step (shuffled). Methods: OT mode tracking
(gated, and without the gate); the baselines (index identity, greedy nearest mean,
Hungarian on W2) with all 6 chains, and with only their K most probable chains, K the
number of OT trajectories of that agent (``@K``: the same number of guesses).

With ``--run RUN --data CACHE`` it also scores the test forecasts of trained runs (the
ego vehicles of the first ``--scenes`` test scenes, rounded up to whole batches of 256,
whose 5 s future is complete), where the true modes are unknown: the same columns without
the branch ones, plus the probability mass off the road (points farther than half a lane
from every centerline, ``sammp_ext.metrics.off_road``) and the methods again with the
components below ``--min-weight`` pruned (``TrackingParams.min_weight``). ``--run`` repeats: one
run per seed gives each cell as the mean ± 95 % t half-width over the runs.

    .venv/bin/python benchmarks/trajectory_comparison.py --agents 2000 --seed 0 \
        --data data/cache/merge --run runs/merge/seed-0 --run runs/merge/seed-1 ...
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from sammp_ext.trajectories import (
    BASELINES,
    TrackingParams,
    TrajectoryBatch,
    track_baseline,
    track_modes_batch,
)

sys.path.append(str(Path(__file__).resolve().parents[1] / "tests"))
from trajectory_cases import SyntheticSet, branch_scores, score, synthetic_set

REGIMES = {
    "persistent, original order": dict(shuffle=False, role_swap=0.0),
    "persistent, shuffled": dict(shuffle=True, role_swap=0.0),
    "role swaps (0.1 / step), shuffled": dict(shuffle=True, role_swap=0.1),
}
COLUMNS = (
    "method",
    "minADE",
    "minFDE",
    "MR(2 m)",
    "top-1 FDE",
    "switches",
    "K",
    "K = modes",
    "branch recall",
    "prob. TV",
)


@dataclass(frozen=True)
class Row:
    method: str
    values: tuple[float, ...]


def top_k(batch: TrajectoryBatch, k: np.ndarray) -> TrajectoryBatch:
    """Each agent's k[agent] most probable trajectories (rows are sorted by probability)."""
    rank = np.arange(len(batch.agent)) - batch.offsets[batch.agent]
    keep = rank < k[batch.agent]
    return TrajectoryBatch(
        agent=batch.agent[keep],
        probability=batch.probability[keep],
        positions=batch.positions[keep],
        covariances=batch.covariances[keep],
        components=batch.components[keep],
        members=batch.members[keep],
        n_agents=batch.n_agents,
    )


def evaluate(method: str, batch: TrajectoryBatch, data: SyntheticSet) -> Row:
    s = score(batch, data.truth)
    recall, tv = branch_scores(
        batch, [x.branches for x in data.scenarios], [x.probabilities for x in data.scenarios]
    )
    n_modes = np.array([len(x.probabilities) for x in data.scenarios])
    return Row(
        method,
        (
            s.min_ade.mean(),
            s.min_fde.mean(),
            s.miss.mean(),
            s.top_fde.mean(),
            s.switches.mean(),
            s.count.mean(),
            (s.count == n_modes).mean(),
            recall.mean(),
            tv.mean(),
        ),
    )


def methods(mixtures: np.ndarray, min_weight: float = 0.0) -> dict[str, TrajectoryBatch]:
    """Every method's trajectories of ``(N, T, M, 6)`` mixtures; with ``min_weight``, also
    OT and the chains with the components below it pruned."""
    out = {
        "OT modes (gate 1.5 m)": track_modes_batch(mixtures, progress=False),
        "OT modes (no gate)": track_modes_batch(
            mixtures, TrackingParams(gate_lateral=None), progress=False
        ),
    }
    if min_weight > 0:
        out[f"OT modes, pruned < {min_weight:g}"] = track_modes_batch(
            mixtures, TrackingParams(min_weight=min_weight), progress=False
        )
    k = out["OT modes (gate 1.5 m)"].counts
    for name in BASELINES:
        chains = track_baseline(mixtures, name)
        out[f"{name} (all 6)"] = chains
        out[f"{name} @K"] = top_k(chains, k)
        if min_weight > 0:
            out[f"{name}, pruned < {min_weight:g}"] = track_baseline(
                mixtures, name, min_weight=min_weight
            )
    return out


@dataclass(frozen=True)
class Forecasts:
    """Ego forecasts of one run: ``mixtures`` (N, T, M, 6), ``truth`` (N, T, 2), and the
    lanes ``(N, L, P, 2)`` / ``lane_mask`` (N, L, P) around each ego, all in the scene frame."""

    mixtures: np.ndarray
    truth: np.ndarray
    lanes: np.ndarray
    lane_mask: np.ndarray
    lane_width_m: float


def model_forecasts(run: Path, cache: Path, scenes: int) -> Forecasts:
    """The ego vehicles of the first ``scenes`` test scenes of ``cache`` with a complete
    future, forecast by ``run``; lane windows reach 200 m ahead (5 s at 40 m/s), so that
    a forecast point is off the road only where it leaves the road."""
    import dataclasses

    import torch

    from sammp_ext.data.dataset import SceneDataset, iter_batches
    from sammp_ext.inference import load_model

    model, config = load_model(run)
    dataset = SceneDataset(cache, "test", lanes=config.model.lanes, lanes_config=config.lanes)
    long_lanes = dataclasses.replace(config.lanes, ahead_m=200.0, points=60, max_lanes=16)
    road = SceneDataset(cache, "test", lanes=True, lanes_config=long_lanes)
    parts: dict[str, list[np.ndarray]] = {"mix": [], "truth": [], "lanes": [], "mask": []}
    start = 0
    with torch.no_grad():
        for batch in iter_batches(dataset, 256, limit=-(-scenes // 256)):
            indices = np.arange(start, start + len(batch))
            start += len(batch)
            ego = batch.fut_mask[:, 0].all(dim=1)
            around = road.__getitems__(indices)
            assert around.lanes is not None and around.lane_mask is not None
            parts["mix"].append(model(batch)[:, 0][ego].double().numpy())
            parts["truth"].append(batch.fut[:, 0][ego].double().numpy())
            parts["lanes"].append(around.lanes[ego].double().numpy())
            parts["mask"].append(around.lane_mask[ego].numpy())
    width = max(a.shape[1] for a in parts["lanes"])

    def padded(arrays: list[np.ndarray]) -> np.ndarray:
        return np.concatenate(
            [np.pad(a, [(0, 0), (0, width - a.shape[1])] + [(0, 0)] * (a.ndim - 2)) for a in arrays]
        )

    return Forecasts(
        np.concatenate(parts["mix"]),
        np.concatenate(parts["truth"]),
        padded(parts["lanes"]),
        padded(parts["mask"]),
        config.lanes.lane_width_m,
    )


MODEL_COLUMNS = (*COLUMNS[:7], "off-road mass", "off-road share")


def model_rows(run: Path, cache: Path, scenes: int, min_weight: float) -> list[Row]:
    """One run's row per method: the first columns of ``COLUMNS`` and the off-road ones
    (probability mass off the road, and the share of trajectories' points off it)."""
    from sammp_ext.metrics.off_road import off_road_mass, off_road_points

    f = model_forecasts(run, cache, scenes)
    rows = []
    for name, batch in methods(f.mixtures, min_weight).items():
        s = score(batch, f.truth)
        off = off_road_points(
            batch.positions, batch.agent, f.lanes, f.lane_mask, f.lane_width_m / 2
        )
        mass = off_road_mass(off, batch.probability, batch.agent, batch.n_agents)
        values = (s.min_ade, s.min_fde, s.miss, s.top_fde, s.switches, s.count)
        rows.append(
            Row(name, (*(float(np.mean(v)) for v in values), float(np.nanmean(mass)), off.mean()))
        )
    return rows


def seed_markdown(per_run: list[list[Row]], columns: tuple[str, ...]) -> str:
    """Each method's cells as mean ± 95 % t half-width over the runs (``seed_interval``)."""
    from sammp_ext.metrics.intervals import seed_interval

    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for i, row in enumerate(per_run[0]):
        cells = []
        for j in range(len(row.values)):
            iv = seed_interval([rows[i].values[j] for rows in per_run])
            cells.append(
                iv.format(
                    3 if columns[j + 1] in ("MR(2 m)", "off-road mass", "off-road share") else 2
                )
            )
        lines.append(f"| {row.method} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def markdown(rows: list[Row], columns: tuple[str, ...] = COLUMNS) -> str:
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for r in rows:
        cells = [f"{v:.2f}" if i != 2 else f"{v:.3f}" for i, v in enumerate(r.values)]
        lines.append(f"| {r.method} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def by_kind(batch: TrajectoryBatch, other: TrajectoryBatch, data: SyntheticSet) -> str:
    kinds = np.array([x.kind for x in data.scenarios])
    a, b = score(batch, data.truth), score(other, data.truth)
    lines = [
        "| kind | agents | OT minFDE | Hungarian @K minFDE | OT MR | Hungarian @K MR |",
        "|---|---|---|---|---|---|",
    ]
    for kind in np.unique(kinds):
        m = kinds == kind
        lines.append(
            f"| {kind} | {m.sum()} | {a.min_fde[m].mean():.2f} | {b.min_fde[m].mean():.2f} | "
            f"{a.miss[m].mean():.3f} | {b.miss[m].mean():.3f} |"
        )
    return "\n".join(lines)


def figure(
    data: SyntheticSet, results: dict[str, TrajectoryBatch], agents: list[int], path: Path
) -> None:
    """Example agents: component means (dot size ~ weight), true branches (dashed), the OT
    trajectories (line width ~ probability) and the Hungarian chains."""
    fig, axes = plt.subplots(2, len(agents), figsize=(3.2 * len(agents), 7.5), sharey=False)
    for col, i in enumerate(agents):
        mix = data.mixtures[i]
        for row, name in enumerate(("OT modes (gate 1.5 m)", "hungarian (all 6)")):
            ax = axes[row, col]
            ax.scatter(
                mix[..., 0].ravel(), mix[..., 1].ravel(), s=40 * mix[..., 5].ravel(), c="0.7", lw=0
            )
            for br in data.scenarios[i].branches:
                ax.plot(br[:, 0], br[:, 1], "k--", lw=0.8)
            tr = results[name][i]
            for k in range(len(tr)):
                ax.plot(
                    tr.positions[k, :, 0], tr.positions[k, :, 1], lw=0.5 + 4 * tr.probability[k]
                )
            ax.plot(data.truth[i, :, 0], data.truth[i, :, 1], "r:", lw=1.2)
            ax.set_title(f"{data.scenarios[i].kind}: {name.split(' (')[0]}", fontsize=8)
            ax.set_xlim(-6, 6)
            ax.set_xlabel("x (lateral) [m]", fontsize=7)
            ax.tick_params(labelsize=6)
        axes[0, col].set_ylabel("y [m]", fontsize=7)
    fig.suptitle(
        "grey: component means (size ~ weight); dashed: true branches; red: realised", fontsize=8
    )
    fig.tight_layout()
    save_figure(fig, path)


def save_figure(fig: plt.Figure, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".png", dir=path.parent)
    os.close(fd)
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.chmod(tmp, 0o644)  # mkstemp makes the file private
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--figure", type=Path, default=Path("docs/figures/trajectories_examples.png")
    )
    parser.add_argument(
        "--run", type=Path, action="append", help="a trained run (repeat: one per seed)"
    )
    parser.add_argument("--data", type=Path, help="the runs' scene cache")
    parser.add_argument("--scenes", type=int, default=4000, help="test scenes of --run")
    parser.add_argument("--min-weight", type=float, default=0.02, help="pruning threshold")
    parser.add_argument("--no-synthetic", action="store_true", help="only the runs")
    args = parser.parse_args(argv)
    print(f"`benchmarks/trajectory_comparison.py --agents {args.agents} --seed {args.seed}`\n")
    if args.run:
        if args.data is None:
            parser.error("--run needs --data")
        names = ", ".join(str(r) for r in args.run)
        print(f"### test forecasts of {names} (ego, complete 5 s futures)\n")
        per_run = [model_rows(r, args.data, args.scenes, args.min_weight) for r in args.run]
        print(seed_markdown(per_run, MODEL_COLUMNS))
        print()
    if args.no_synthetic:
        return
    for regime, options in REGIMES.items():
        data = synthetic_set(args.agents, seed=args.seed, **options)
        results = methods(data.mixtures)
        print(f"### {regime}\n")
        print(markdown([evaluate(name, batch, data) for name, batch in results.items()]))
        print()
        if regime == "role swaps (0.1 / step), shuffled":
            print(by_kind(results["OT modes (gate 1.5 m)"], results["hungarian @K"], data))
            print()
            kinds = [x.kind for x in data.scenarios]
            picks = [kinds.index(k) for k in ("lane-change", "split", "brake")]
            figure(data, results, picks, args.figure)
    print(f"figure: {args.figure}")


if __name__ == "__main__":
    main()
