"""The training loader with worker processes: scenes per second and per CPU-second, against
the one-process loader measured in the same run.

    .venv/bin/python benchmarks/loader_workers.py                 # workers 0, 1, 2
    .venv/bin/python benchmarks/loader_workers.py --workers 0,2,4,8 --data CACHE

Workload: the training-throughput benchmark's cache of SUMO's ``ngsim-like`` scenario (built
under ``--work`` on first use; ``--data CACHE`` takes any cache). Each row iterates the
library's training loader (``training.sampler.scene_loader`` over ``TrainBatches``: what
``train`` uses, lane windows included) for ``--batches`` batches of ``--batch-size`` after
``--warmup`` batches, the consumer doing nothing, so the loader alone is timed. The CPU time
is the main process's plus its workers' (read after they exit), so "per CPU-second" is what
each core delivers, whatever the machine's core count; the start-up (forking the workers,
the first batch) is reported apart, as a persistent loader pays it once per run.
"""

from __future__ import annotations

import argparse
import gc
import resource
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from training_throughput import REPO, _workload  # the shared SUMO workload


def _cpu_seconds() -> tuple[float, float]:
    """User + system CPU time of this process, and of it with its children that have exited."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    mine = own.ru_utime + own.ru_stime
    return mine, mine + children.ru_utime + children.ru_stime


def measure(
    cache: Path, workers: int, batch_size: int, batches: int, warmup: int, prefetch: int
) -> dict[str, float]:
    """Start-up [s], scenes/s, scenes per CPU-second and the training process's own CPU time
    per batch [ms] (what the loader takes from a GPU step's Python side) over ``batches``."""
    import torch

    from sammp_ext.config import load_config
    from sammp_ext.data.dataset import SceneDataset
    from sammp_ext.training.sampler import LoaderSettings, TrainBatches, scene_loader

    torch.set_num_threads(1)
    config = load_config(REPO / "configs" / "base.toml", ["model.lanes=true"])
    dataset = SceneDataset(cache, "train", lanes=True, lanes_config=config.lanes)
    order = TrainBatches(len(dataset), batch_size, seed=0, epoch=0, limit=warmup + batches)
    if order.total < warmup + batches:
        raise SystemExit(f"{cache}: {order.total} batches of {batch_size}, fewer than asked")
    loader = scene_loader(dataset, order, settings=LoaderSettings(workers, prefetch))
    clock = time.perf_counter()
    scenes, startup, started, cpu_started = 0, 0.0, clock, _cpu_seconds()
    for i, batch in enumerate(loader):
        if i == warmup:  # timing starts once the workers run and their queues are full
            started = time.perf_counter()
            startup = started - clock
            cpu_started = _cpu_seconds()
        if i >= warmup:
            scenes += len(batch)
    elapsed = time.perf_counter() - started
    own = _cpu_seconds()[0] - cpu_started[0]
    del loader, batch
    gc.collect()  # the workers exit here, so their CPU time is counted
    time.sleep(0.5)
    cpu = _cpu_seconds()[1] - cpu_started[1]
    return {
        "startup_s": startup,
        "scenes_per_s": scenes / elapsed,
        "scenes_per_cpu_s": scenes / cpu if cpu > 0 else float("nan"),
        "own_ms_per_batch": 1e3 * own / batches,
    }


def main(argv: list[str] | None = None) -> None:
    from sammp_ext.training.sampler import usable_cores

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, help="a scene cache (default: the SUMO workload)")
    ap.add_argument("--work", type=Path, default=Path("/tmp/sammp-bench-training"))
    ap.add_argument("--workers", default="0,1,2", help="worker counts; 0 is the baseline")
    ap.add_argument("--batch-size", type=int, default=128)
    ap.add_argument("--batches", type=int, default=300, help="timed batches per row")
    ap.add_argument("--warmup", type=int, default=20, help="untimed batches first")
    ap.add_argument("--prefetch", type=int, default=4, help="batches kept ready per worker")
    args = ap.parse_args(argv)
    counts = [int(w) for w in args.workers.split(",")]
    if 0 not in counts:
        counts.insert(0, 0)
    cache = args.data or _workload(REPO / "configs" / "base.toml", args.work)
    print(f"Command: {' '.join(['.venv/bin/python', *sys.argv])}")
    print(
        f"Cache {cache}; {usable_cores()} usable CPU cores; batches of {args.batch_size} with "
        f"lanes, {args.batches} timed after {args.warmup}; prefetch {args.prefetch}\n"
    )
    print(
        "| workers | start-up (s) | scenes/s | x one process | scenes per CPU-s "
        "| training process CPU per batch |\n|---:|---:|---:|---:|---:|---:|"
    )
    base = None
    for workers in counts:
        r = measure(cache, workers, args.batch_size, args.batches, args.warmup, args.prefetch)
        base = r["scenes_per_s"] if workers == 0 else base
        ratio = r["scenes_per_s"] / base if base else float("nan")
        print(
            f"| {workers} | {r['startup_s']:.2f} | {r['scenes_per_s']:,.0f} | {ratio:.2f} "
            f"| {r['scenes_per_cpu_s']:,.0f} | {r['own_ms_per_batch']:.2f} ms |",
            flush=True,
        )


if __name__ == "__main__":
    main()
