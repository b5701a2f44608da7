"""Model efficiency: FLOPs per agent-sample, achieved FLOP/s against this machine's matmul peak,
and inference latency of the base and lane models.

    .venv/bin/python benchmarks/model_efficiency.py            # paper config, prints markdown
    .venv/bin/python benchmarks/model_efficiency.py --quick    # small and fast, a smoke test

Compares (a) ``sammp_ext.models.SAMMP`` with (b) ``sammp_ext.models.reference.ReferenceSAMMP``:
the same math written the straightforward way (``nn.LSTM`` on the repeated predictor input, one
softmax per head over explicitly concatenated keys, the second attention layer looped over
forecast steps, no packing of padded vehicles). It is built from (a)'s weights and checked to
give (a)'s output first. Then (a) with each LSTM recurrence (``SAMMP.set_recurrence``: the
fused one with its hand-written backward, or torch's kernel and autograd), for training and
for inference at one thread.

FLOPs count matmuls, convolutions and LSTM gates' matmuls, 2 per multiply-add; elementwise
work is not counted. Training FLOPs are measured with ``torch.utils.flop_counter`` over forward
and backward (``mkldnn`` is switched off while counting so that ``nn.LSTM`` decomposes into
counted matmuls), next to the analytic forward count. Timings are the best of ``--repeats``
runs, (a) and (b) interleaved, so that load from other processes hurts both alike.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import statistics
import sys
import time
import warnings
from collections.abc import Callable
from typing import Any

import torch
from report import command_line
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from sammp_ext.config import ModelConfig
from sammp_ext.models import build_model
from sammp_ext.models.reference import ReferenceSAMMP


def analytic_flops(c: ModelConfig, v: int, h: int, t: int, n_lanes: int, p: int) -> dict:
    """Forward FLOPs per agent-sample of each part (efficient model, and naive where different).

    The efficient LSTMs skip ``W_hh h`` at the first step (h = 0) and the predictor computes
    ``W_ih x`` once; ``nn.LSTM`` does both at every step.
    """
    d, dh, m, ch = c.feature_size, c.decoder_hidden, c.n_mix, 3
    gate = 2 * d * 4 * d  # one (D -> 4D) matmul per row
    attention = 2 * (4 * d * d + 2 * v * d)
    parts = {
        "encoder conv": 2 * h * d * ch * 3,
        "encoder LSTM": h * gate + (h - 1) * gate,
        "attention 1": attention,
        "predictor LSTM": gate + (t - 1) * gate,
        "attention 2": t * attention if c.second_attention else 0,
        "decoder": t * 2 * (d * dh + dh * dh + dh * 6 * m),
    }
    naive = dict(parts, **{"encoder LSTM": 2 * h * gate, "predictor LSTM": 2 * t * gate})
    if c.lanes:
        dl = d // 2
        lane = n_lanes * (2 * p * 2 * 4 * dl * (ch + dl) + 2 * d * 2 * d) / v
        lane += 2 * 2 * n_lanes * d  # lane scores and values per query
        parts["lanes"] = naive["lanes"] = int(lane)
    return {"efficient": parts, "naive": naive}


def batch(b: int, v: int, h: int, n_lanes: int, p: int, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {
        "hist": torch.randn(b, v, h, 2, generator=g) * 20,
        "hist_mask": torch.ones(b, v, h, dtype=torch.bool),
        "agent_mask": torch.ones(b, v, dtype=torch.bool),
        "lanes": torch.randn(b, n_lanes, p, 2, generator=g) * 20,
        "lane_mask": torch.ones(b, n_lanes, p, dtype=torch.bool),
    }


def counted_training_flops(model: nn.Module, inputs: dict) -> int:
    """FLOPs of one forward + backward, counted by torch's FlopCounterMode."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torch's note on TF32 for Intel GPUs
        with torch.backends.mkldnn.flags(enabled=False), FlopCounterMode(display=False) as c:
            model.forecast(**inputs).mean().backward()
    model.zero_grad(set_to_none=True)
    return c.get_total_flops()


Clock = Callable[[], float]
CLOCKS: dict[str, Clock] = {"wall": time.perf_counter, "cpu": time.process_time}


def matmul(n: int) -> Callable[[], None]:
    """One fp32 ``n x n`` torch.mm (``2 n^3`` FLOPs), the peak the model is measured against."""
    a, b, out = torch.randn(n, n), torch.randn(n, n), torch.empty(n, n)

    def run() -> None:
        torch.mm(a, b, out=out)

    return run


def _timed(fn: Callable[[], Any], clock: Clock) -> float:
    start = clock()
    fn()
    return clock() - start


def interleaved_times(
    fns: dict[str, Callable[[], Any]], repeats: int, clock: Clock
) -> dict[str, list[float]]:
    """Seconds per call of each function, run in turn ``repeats`` times after one warm-up."""
    for fn in fns.values():
        fn()
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            times[k].append(_timed(fn, clock))
    return times


def train_step(model: nn.Module, inputs: dict) -> Callable[[], None]:
    def step() -> None:
        model.forecast(**inputs).mean().backward()
        model.zero_grad(set_to_none=True)

    return step


def infer(model: nn.Module, inputs: dict) -> Callable[[], None]:
    def run() -> None:
        with torch.inference_mode():
            model.forecast(**inputs)

    return run


def recurrence_rows(
    config: ModelConfig,
    train: dict,
    args: argparse.Namespace,
    h: int,
    t: int,
    n_lanes: int,
    p: int,
    clock: Clock,
) -> list[tuple[str, str]]:
    """Time of the fused LSTM recurrence against torch's, in one model: a training step at
    ``args.threads`` threads, inference of 1 and of ``latency_batch`` scenes at one thread."""
    fused = build_model(config, n_pred=t)
    plain = copy.deepcopy(fused).set_recurrence("torch")
    times = interleaved_times(
        {"fused": train_step(fused, train), "torch": train_step(plain, train)}, args.repeats, clock
    )
    rows = [
        (
            f"training step, {args.threads} thread(s): torch / fused LSTM time",
            f"{min(times['torch']) / min(times['fused']):.2f}x",
        )
    ]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    for scenes in (1, args.latency_batch):
        inputs = batch(scenes, args.latency_vehicles, h, n_lanes, p, seed=2)
        lat = interleaved_times(
            {"fused": infer(fused, inputs), "torch": infer(plain, inputs)}, args.repeats * 2, clock
        )
        rows.append(
            (
                f"inference, {scenes} scene(s) x {args.latency_vehicles} vehicles, 1 thread: "
                "torch / fused LSTM time",
                f"{min(lat['torch']) / min(lat['fused']):.2f}x",
            )
        )
    torch.set_num_threads(threads)
    return rows


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=64, help="scenes per training batch")
    ap.add_argument("--vehicles", type=int, default=15, help="vehicles per training scene")
    ap.add_argument("--latency-vehicles", type=int, default=30)
    ap.add_argument("--latency-batch", type=int, default=64)
    ap.add_argument("--lanes", type=int, default=8, help="lanes per scene (lane variant)")
    ap.add_argument("--points", type=int, default=20, help="points per lane")
    ap.add_argument("--history", type=int, default=16)
    ap.add_argument("--horizon", type=int, default=25)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=torch.get_num_threads())
    ap.add_argument(
        "--clock",
        choices=sorted(CLOCKS),
        default="wall",
        help="wall: elapsed time; cpu: this process's CPU time, robust to other processes' load "
        "on a shared machine (meaningful with --threads 1)",
    )
    ap.add_argument("--quick", action="store_true", help="tiny sizes: a smoke test")
    args = ap.parse_args(argv)
    clock = CLOCKS[args.clock]
    if args.quick:
        args.batch, args.vehicles, args.latency_batch, args.repeats = 4, 5, 4, 2
    torch.manual_seed(0)
    torch.set_num_threads(args.threads)
    h, t, n_lanes, p = args.history, args.horizon, args.lanes, args.points
    config = ModelConfig()
    lane_config = dataclasses.replace(config, lanes=True)
    rows: list[tuple[str, str]] = []

    size = 512 if args.quick else 2048
    mm = matmul(size)

    # (a) vs (b): training throughput of the base model.
    fast = build_model(config, n_pred=t)
    naive = ReferenceSAMMP(fast)
    train = batch(args.batch, args.vehicles, h, n_lanes, p)
    with torch.no_grad():
        diff = (fast.forecast(**train) - naive.forecast(**train)).abs().max().item()
    if diff > 1e-3:
        sys.exit(f"naive and efficient models disagree by {diff:.2e}")
    samples = args.batch * args.vehicles
    flops = analytic_flops(config, args.vehicles, h, t, n_lanes, p)
    counted = {
        "efficient": counted_training_flops(fast, train) / samples,
        "naive": counted_training_flops(naive, train) / samples,
    }
    # The matmul runs between the models' steps: it meets the same load from other processes.
    times = interleaved_times(
        {"efficient": train_step(fast, train), "naive": train_step(naive, train), "mm": mm},
        args.repeats,
        clock,
    )
    peak = 2 * size**3 / min(times["mm"])
    rows.append(
        (f"fp32 matmul peak ({size}^2 mm), {args.threads} thread(s)", f"{peak / 1e9:.1f} GFLOP/s")
    )
    for name, parts in flops["efficient"].items():
        rows.append((f"forward FLOPs / agent-sample: {name}", f"{parts / 1e6:.2f} M"))
    for kind in ("efficient", "naive"):
        forward = sum(flops[kind].values())
        best, median = min(times[kind]), statistics.median(times[kind])
        achieved = counted[kind] * samples / best
        useful = counted["efficient"] * samples / best
        rows += [
            (f"{kind}: forward FLOPs / agent-sample (analytic)", f"{forward / 1e6:.2f} M"),
            (f"{kind}: fwd+bwd FLOPs / agent-sample (counted)", f"{counted[kind] / 1e6:.2f} M"),
            (
                f"{kind}: fwd+bwd time, {samples} agent-samples (best / median)",
                f"{best * 1e3:.0f} / {median * 1e3:.0f} ms",
            ),
            (f"{kind}: throughput", f"{samples / best:.0f} agent-samples/s"),
            (
                f"{kind}: achieved FLOP/s (own count), fraction of peak",
                f"{achieved / 1e9:.1f} GFLOP/s, {achieved / peak:.0%}",
            ),
            (
                f"{kind}: useful FLOP/s (efficient count), fraction of peak",
                f"{useful / 1e9:.1f} GFLOP/s, {useful / peak:.0%}",
            ),
        ]
    speedup = min(times["naive"]) / min(times["efficient"])
    rows.append(("training speed-up efficient / naive", f"{speedup:.2f}x"))
    rows += recurrence_rows(config, train, args, h, t, n_lanes, p, clock)

    # Inference latency, base vs lane variant, single thread.
    torch.set_num_threads(1)
    lane = build_model(lane_config, n_pred=t)
    base = build_model(config, n_pred=t)
    lane_flops = sum(
        analytic_flops(lane_config, args.latency_vehicles, h, t, n_lanes, p)["efficient"].values()
    )
    base_flops = sum(
        analytic_flops(config, args.latency_vehicles, h, t, n_lanes, p)["efficient"].values()
    )
    rows.append(("lane / base forward FLOPs", f"{lane_flops / base_flops:.2f}x"))
    for scenes in (1, args.latency_batch):
        inputs = batch(scenes, args.latency_vehicles, h, n_lanes, p, seed=1)
        lat = interleaved_times(
            {"base": infer(base, inputs), "lane": infer(lane, inputs), "mm": mm},
            args.repeats * 2,
            clock,
        )
        peak_1 = 2 * size**3 / min(lat["mm"])
        rows.append(("fp32 matmul peak during these runs, 1 thread", f"{peak_1 / 1e9:.1f} GFLOP/s"))
        for kind in ("base", "lane"):
            rows.append(
                (
                    f"{kind}: inference, {scenes} scene(s) x {args.latency_vehicles} vehicles, "
                    "1 thread (best / median)",
                    f"{min(lat[kind]) * 1e3:.1f} / {statistics.median(lat[kind]) * 1e3:.1f} ms"
                    + (f" ({min(lat[kind]) / scenes * 1e3:.2f} ms/scene)" if scenes > 1 else ""),
                )
            )
        rows.append(
            (
                f"lane / base latency, {scenes} scene(s)",
                f"{min(lat['lane']) / min(lat['base']):.2f}x",
            )
        )

    print(f"Command: {command_line('model_efficiency.py', argv)}")
    print(
        f"Config: feature_size {config.feature_size}, heads {config.heads}, n_mix {config.n_mix}, "
        f"H {h}, T {t}, training batch {args.batch} scenes x {args.vehicles} vehicles, "
        f"lanes {n_lanes} x {p} points; torch {torch.__version__}, {args.threads} thread(s), "
        f"{args.clock} clock\n"
    )
    print("| quantity | value |\n|---|---|")
    for k, value in rows:
        print(f"| {k} | {value} |")


if __name__ == "__main__":
    main()
