"""Training throughput: the library's ``train`` against a bare training loop, in agent-samples/s.

Agent-samples are real vehicles of the training batches (``agent_mask`` summed), so the figure
does not depend on padding. Both paths train the same model from the same seed on the same
batches (the first ``--steps`` batches of epoch 1's order), on the same device, in one process:

* bare loop: the batches loaded beforehand onto the device, then per batch only the model's
  forward, the mixture NLL, backward and an Adam step;
* ``train``: the library's path, batches read by the DataLoader from the cache, loss sums
  reduced, gradient clipping, non-finite checks, ``metrics.jsonl`` lines and mid-epoch
  checkpoints every ``train.log_every`` steps. Its rate is ``TrainResult.samples_per_s``
  (the training loop; the epoch-end validation and checkpoint are left out).

The two alternate ``--repeats`` times and the best run of each is kept (the machine may be
shared). Overhead = bare rate / ``train`` rate - 1: the extra time per sample (goal < 10 %).

Workload: SUMO's ``ngsim-like`` scenario (300 s at 1800 veh/h/lane after 120 s of warm-up,
scenes every 5 frames) prepared into a cache under ``--work``; ``--data CACHE`` uses a cache
of your own instead. Run: ``.venv/bin/python benchmarks/training_throughput.py``
(``--config``, default the paper's model ``configs/base.toml``; ``--steps``, ``--repeats``,
``--threads``, ``--device``).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch
from report import command_line

REPO = Path(__file__).resolve().parents[1]
WORKLOAD = [
    'simulation.scenario="ngsim-like"',
    "simulation.seconds=300",
    "simulation.warmup_s=120",
    "simulation.demand_veh_h_lane=1800",
    # base.toml drives the calibrated US-101 grid; this scenario has one demand, no bottleneck
    "simulation.demand_levels=[]",
    "simulation.bottleneck_levels=[]",
    "simulation.bottleneck_speed_m_s=0",
    "scenes.sample_stride=5",
]


def _workload(config_path: Path, work: Path) -> Path:
    """Simulate and prepare the default workload under ``work`` (reused when current)."""
    from sammp_ext.config import load_config
    from sammp_ext.data.prepare import prepare_from_config
    from sammp_ext.simulation import simulate

    sim, cache = work / "simulation", work / "cache"
    config = load_config(
        config_path, [*WORKLOAD, f"data.raw={sim}", f"data.cache={cache}", 'data.source="sumo"']
    )
    if not (sim / "simulation.json").is_file():  # the workload is fixed: a finished one is it
        simulate(config.simulation, sim, progress=False)
    prepare_from_config(config, progress=False)
    return cache


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _bare_loop(config, dataset, steps: int, device: torch.device) -> tuple[int, float]:
    """(agent-samples, seconds) of forward + NLL + backward + Adam on pre-loaded batches."""
    from sammp_ext.models import build_model
    from sammp_ext.training.objective import batch_nll, to_device
    from sammp_ext.training.rng import seed_all
    from sammp_ext.training.sampler import TrainBatches

    tc = config.train
    order = TrainBatches(len(dataset), tc.batch_size, seed=tc.seed, epoch=0, limit=steps)
    batches = [to_device(dataset.__getitems__(idx), device) for idx in order]
    agents = sum(int(b.agent_mask.sum()) for b in batches)
    seed_all(tc.seed)
    model = build_model(config.model, n_pred=config.scenes.future).to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)
    _sync(device)
    start = time.perf_counter()
    for batch in batches:
        optimizer.zero_grad(set_to_none=True)
        nll, count = batch_nll(model, batch, sigma_min=config.model.sigma_min)
        (nll / count).backward()
        optimizer.step()
    _sync(device)
    return agents, time.perf_counter() - start


def _library(config, cache: Path, out: Path) -> tuple[int, float]:
    """(agent-samples, seconds) of the training loop of ``sammp_ext.training.train``."""
    from sammp_ext.training import train

    result = train(config, data=cache, out=out, progress=False)
    return result.agent_samples, result.agent_samples / result.samples_per_s


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=REPO / "configs" / "base.toml")
    parser.add_argument("--data", type=Path, default=None, help="an existing scene cache")
    parser.add_argument("--work", type=Path, default=Path("/tmp/sammp-bench-training"))
    parser.add_argument("--steps", type=int, default=40, help="training steps per run")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: default)")
    parser.add_argument("--device", default="auto")
    args = parser.parse_args(argv)

    from sammp_ext.config import load_config
    from sammp_ext.data.dataset import SceneDataset
    from sammp_ext.runs.device import resolve_device

    if args.threads:
        torch.set_num_threads(args.threads)
    cache = args.data if args.data is not None else _workload(args.config, args.work)
    config = load_config(
        args.config,
        [
            "train.epochs=1",
            f"train.max_batches_per_epoch={args.steps}",
            "train.max_val_batches=1",
            f'train.device="{args.device}"',
        ],
    )
    device = resolve_device(args.device)
    dataset = SceneDataset(cache, "train", lanes=config.model.lanes, lanes_config=config.lanes)
    _bare_loop(config, dataset, min(args.steps, 3), device)  # warm-up: kernels, allocator

    bare, lib = [], []
    args.work.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="runs-", dir=args.work) as runs:
        for i in range(args.repeats):
            bare.append(_bare_loop(config, dataset, args.steps, device))
            lib.append(_library(config, cache, Path(runs) / f"run-{i}"))
    (b_agents, b_s), (l_agents, l_s) = min(bare, key=lambda r: r[1]), min(lib, key=lambda r: r[1])
    b_rate, l_rate = b_agents / b_s, l_agents / l_s
    overhead = 100.0 * (b_rate / l_rate - 1.0)

    m = config.model
    print(f"command: {command_line('training_throughput.py', argv)}")
    print(
        f"device: {device} ({torch.get_num_threads()} threads); model: "
        f"{'lanes' if m.lanes else 'base'} feature_size={m.feature_size} heads={m.heads} "
        f"n_mix={m.n_mix}; batch {config.train.batch_size} scenes; {args.steps} steps, "
        f"best of {args.repeats}; cache {cache} ({len(dataset)} train scenes, "
        f"{b_agents / (args.steps * config.train.batch_size):.2f} vehicles/scene)"
    )
    print()
    print("| path | agent-samples | seconds | agent-samples/s |")
    print("|---|---:|---:|---:|")
    print(f"| bare loop (pre-loaded batches) | {b_agents} | {b_s:.2f} | {b_rate:.0f} |")
    print(f"| `sammp_ext.training.train` | {l_agents} | {l_s:.2f} | {l_rate:.0f} |")
    print(f"| overhead of `train` | | | {overhead:+.1f} % |")
    print()
    print("seconds of every run, bare:", ", ".join(f"{r[1]:.2f}" for r in bare))
    print("seconds of every run, train:", ", ".join(f"{r[1]:.2f}" for r in lib))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
