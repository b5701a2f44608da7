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

Then the cost of the checked reads (docs/cache.md, "Checked files": the sizes, the sha256 of
every byte read, the protocol the files record): the train split opened with the checks and
with them patched out, alternately ``--open-repeats`` times (the least time of each; the
checks are also timed inside the checked opens, the steadier figure on a shared machine),
and one epoch iterated (every batch of ``--batch-size`` in order, one process, lanes),
against which the checks' time is a share of opening and iterating an epoch.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import resource
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import command_line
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


def open_cost(cache: Path, batch_size: int, repeats: int) -> dict[str, float]:
    """Seconds to open the train split with its reads checked and with the checks patched
    out (the least of ``repeats`` alternate opens each), of the checks themselves (timed
    inside the checked opens, the least), and to iterate one epoch."""
    from unittest import mock

    from sammp_ext.config import load_config
    from sammp_ext.data import cache as cache_module
    from sammp_ext.data.dataset import SceneDataset, iter_batches

    config = load_config(REPO / "configs" / "base.toml", ["model.lanes=true"])

    def opened() -> tuple[SceneDataset, float]:
        start = time.perf_counter()
        dataset = SceneDataset(cache, "train", lanes=True, lanes_config=config.lanes)
        return dataset, time.perf_counter() - start

    checks = ("_verified", "_check_recorded_protocol", "_check_footer_protocol")
    inside, depth = [0.0], [0]

    def timed(check: Any) -> Any:
        def run(*args: Any) -> Any:  # the outermost check of a nest is timed
            depth[0] += 1
            start = time.perf_counter()
            try:
                return check(*args)
            finally:
                depth[0] -= 1
                if depth[0] == 0:
                    inside[0] += time.perf_counter() - start

        return run

    def unchecked_bytes(path: Path, cache_dir: Path, manifest: object) -> bytes:
        return path.read_bytes()

    skipped = {"_verified": unchecked_bytes}
    checked, unchecked, inside_s = [], [], []
    for _ in range(repeats):
        inside[0] = 0.0
        with contextlib.ExitStack() as patches:
            for name in checks:
                timer = timed(getattr(cache_module, name))
                patches.enter_context(mock.patch.object(cache_module, name, timer))
            checked.append(opened()[1])
        inside_s.append(inside[0])
        with contextlib.ExitStack() as patches:
            for name in checks:
                plain = skipped.get(name, lambda *_: None)
                patches.enter_context(mock.patch.object(cache_module, name, plain))
            dataset, seconds = opened()
        unchecked.append(seconds)
    start = time.perf_counter()
    batches = sum(1 for _ in iter_batches(dataset, batch_size))
    return {
        "scenes": len(dataset),
        "batches": batches,
        "checked_s": min(checked),
        "unchecked_s": min(unchecked),
        "checks_s": min(inside_s),
        "epoch_s": time.perf_counter() - start,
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
    ap.add_argument("--open-repeats", type=int, default=3, help="opens timed, checked and not")
    args = ap.parse_args(argv)
    counts = [int(w) for w in args.workers.split(",")]
    if 0 not in counts:
        counts.insert(0, 0)
    cache = args.data or _workload(REPO / "configs" / "base.toml", args.work)
    print(f"Command: {command_line('loader_workers.py', argv)}")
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

    import torch

    torch.set_num_threads(1)
    r = open_cost(cache, args.batch_size, max(args.open_repeats, 1))
    extra = r["checked_s"] - r["unchecked_s"]
    whole = r["unchecked_s"] + r["epoch_s"]
    print(
        f"\nChecked reads: the train split ({r['scenes']:,} scenes) opened with its files checked "
        f"and with the checks patched out, least of {max(args.open_repeats, 1)} alternate opens "
        f"each; one epoch: {r['batches']:,} batches of {args.batch_size} with lanes, one "
        "process\n"
    )
    print("| measure | checked | unchecked | ratio |\n|---|---:|---:|---:|")
    print(
        f"| open | {r['checked_s']:.3f} s | {r['unchecked_s']:.3f} s "
        f"| {r['checked_s'] / r['unchecked_s']:.3f} |"
    )
    print(
        f"| open + one epoch | {r['checked_s'] + r['epoch_s']:.2f} s | {whole:.2f} s "
        f"| {(whole + extra) / whole:.3f} |"
    )
    print(f"| of which the checks (timed inside the checked open) | {r['checks_s']:.3f} s | | |")
    print(
        f"\nThe checks cost {100 * r['checks_s'] / whole:.2f} % of opening and iterating an "
        f"epoch (timed inside the open; the difference of the two opens: "
        f"{100 * extra / whole:.2f} %)."
    )


if __name__ == "__main__":
    main()
