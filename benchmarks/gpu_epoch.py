"""What one NGSIM training epoch costs: the paper-size base and lane models trained for a few
steps at several batch sizes and precisions, on a GPU when there is one (else the CPU).

    .venv/bin/python benchmarks/gpu_epoch.py --quick          # under 5 minutes on a CPU
    .venv/bin/python benchmarks/gpu_epoch.py --device cuda --batch-sizes 256,1024,4096

Workload without the download: a cache of SUMO's ``ngsim-like`` scenario (the training
throughput benchmark's, built under ``--work`` on first use; ``--data CACHE`` takes any
cache, a real NGSIM one included). Each configuration trains ``--steps`` steps after one
warm-up step, with the library's loader (``training.sampler.scene_loader``: ``--workers``
processes, pinned memory on a GPU), Adam, gradient clipping and ``train.precision``'s
autocast, and reports per configuration: scenes and agent-samples per second, peak device
memory (CUDA) or peak resident memory of the process (CPU), the share of wall time the step
waited for its batch, and the time of one NGSIM epoch extrapolated from the scene rate
(``--epoch-scenes``, default 5.9 million: the Deo & Trivedi training split of US-101 and
I-80).
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import command_line
from training_throughput import REPO, _workload  # the shared SUMO workload

if TYPE_CHECKING:
    from sammp_ext.training.sampler import LoaderSettings

NGSIM_TRAIN_SCENES = 5_900_000


def _peak_memory_gib(device: torch.device) -> float:
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**30
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # kB on Linux


def measure(
    cache: Path, lanes: bool, batch_size: int, precision: str, steps: int, device: torch.device,
    settings: LoaderSettings,
) -> dict[str, float]:  # fmt: skip
    """Scenes/s, agent-samples/s, peak memory [GiB] and data-wait share of ``steps`` steps."""
    from sammp_ext.config import load_config
    from sammp_ext.data.dataset import SceneDataset
    from sammp_ext.models import model_for
    from sammp_ext.training.objective import batch_nll, to_device
    from sammp_ext.training.sampler import TrainBatches, scene_loader
    from sammp_ext.training.trainer import precision_autocast

    config = load_config(REPO / "configs" / "base.toml", [f"model.lanes={str(lanes).lower()}"])
    dataset = SceneDataset(cache, "train", lanes=lanes, lanes_config=config.lanes)
    torch.manual_seed(0)
    model = model_for(config).to(device).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    scaler = torch.amp.GradScaler(device.type, enabled=precision == "fp16")
    batches = TrainBatches(len(dataset), batch_size, seed=0, epoch=0, limit=steps + 1)
    loader = scene_loader(dataset, batches, settings=settings)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    scenes = agents = 0
    waited = 0.0
    started = None
    clock = time.perf_counter()
    for i, batch in enumerate(loader):
        now = time.perf_counter()
        if i == 1:  # step 0 is the warm-up
            started, waited = now, 0.0
        elif i > 1:
            waited += now - clock
        batch = to_device(batch, device)
        with precision_autocast(precision, device.type):
            nll, count = batch_nll(model, batch, sigma_min=config.model.sigma_min)
            loss = nll / count
        optimizer.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.unscale_(optimizer)
        torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
        scaler.step(optimizer)
        scaler.update()
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        if i >= 1:
            scenes += len(batch)
            agents += int(batch.agent_mask.sum())
        clock = time.perf_counter()
    assert started is not None, "too few batches in the cache for one warm-up step and one more"
    elapsed = clock - started
    return {
        "scenes_per_s": scenes / elapsed,
        "agents_per_s": agents / elapsed,
        "peak_gib": _peak_memory_gib(device),
        "wait_share": waited / elapsed,
    }


def main(argv: list[str] | None = None) -> None:
    from sammp_ext.config import TrainConfig
    from sammp_ext.runs import resolve_device
    from sammp_ext.training.sampler import loader_settings

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, help="a scene cache (default: the SUMO workload)")
    ap.add_argument("--work", type=Path, default=Path("/tmp/sammp-bench-training"))
    ap.add_argument("--device", default="auto")
    ap.add_argument("--batch-sizes", default="64,256")
    ap.add_argument("--precisions", default="fp32,bf16")
    ap.add_argument("--models", default="base,lane")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--workers", default="auto", help="loader processes (auto: as train does)")
    ap.add_argument("--threads", type=int, default=torch.get_num_threads())
    ap.add_argument("--epoch-scenes", type=int, default=NGSIM_TRAIN_SCENES)
    ap.add_argument("--quick", action="store_true", help="3 steps, batch 32: a CPU smoke run")
    args = ap.parse_args(argv)
    if args.quick:
        args.steps, args.batch_sizes = 3, "32"
    torch.set_num_threads(args.threads)
    device = resolve_device(args.device)
    workers = args.workers if args.workers == "auto" else int(args.workers)
    settings = loader_settings(TrainConfig(num_workers=workers), device)
    cache = args.data or _workload(REPO / "configs" / "base.toml", args.work)
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "CPU"
    print(f"Command: {command_line('gpu_epoch.py', argv)}")
    print(
        f"Device: {name} ({device}), {args.threads} CPU thread(s), {settings.workers} loader "
        f"worker(s), {args.steps} timed steps after one warm-up; torch {torch.__version__}\n"
    )
    print(
        "| model | batch | precision | scenes/s | agent-samples/s | peak memory (GiB) "
        "| data wait | NGSIM epoch |\n|---|---:|---|---:|---:|---:|---:|---:|"
    )
    for model in args.models.split(","):
        for batch_size in (int(b) for b in args.batch_sizes.split(",")):
            for precision in args.precisions.split(","):
                r = measure(
                    cache, model == "lane", batch_size, precision, args.steps, device, settings
                )
                hours = args.epoch_scenes / r["scenes_per_s"] / 3600
                print(
                    f"| {model} | {batch_size} | {precision} | {r['scenes_per_s']:.1f} "
                    f"| {r['agents_per_s']:.0f} | {r['peak_gib']:.2f} | {r['wait_share']:.0%} "
                    f"| {hours:.1f} h |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
