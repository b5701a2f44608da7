"""Throughput of OT mode tracking (T = 25 steps, M = 6 components) against a reference run that
calls ``ot.emd`` once per step and against the forecasting model's own inference on as many
agents, all in the same process; then the compile time of the kernels. Prints markdown.

    .venv/bin/python benchmarks/tracking.py --agents 4000 --pot-agents 400 --rounds 3

The mixtures are synthetic forecasts (``tests/trajectory_cases.py``, components that
change branch with probability 0.1 per step, order shuffled). Every timed job runs once per
round, the rounds interleaved, and the best round counts, so that a change of load during
the run affects all rows alike. Each run is timed by the wall clock and by the CPU time of
the process (``time.process_time``, all its threads): on a machine shared with other jobs
the CPU time is the steadier figure for one thread; the load average is printed with the
figures. The model runs on scenes of 4 vehicles (16 history points), 64 scenes a batch, on
one torch thread.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numba
import numpy as np
import ot
import torch
from ot.batch import solve_batch
from ot.lp.emd_wrap import emd_c
from report import command_line

from sammp_ext.config import ModelConfig
from sammp_ext.models import build_model
from sammp_ext.trajectories import TrackingParams, track_modes_batch
from sammp_ext.trajectories.emd import emd_batch, emd_loop
from sammp_ext.trajectories.gaussians import pairwise_w2_squared
from sammp_ext.trajectories.mixture import Mixtures, validate_mixtures
from sammp_ext.trajectories.plan import gate, gated_cost, step_plans, typical_step
from sammp_ext.trajectories.tracking import _modes_and_links

sys.path.append(str(Path(__file__).resolve().parents[1] / "tests"))
from trajectory_cases import synthetic_set  # the synthetic forecasts (tests/)

TESTS = Path(__file__).resolve().parents[1] / "tests"

HISTORY, VEHICLES, SCENES_PER_BATCH = 16, 4, 64
MODELS = {
    "tiny (feature_size 32, heads 4, decoder_hidden 32)": ModelConfig(
        feature_size=32, heads=4, decoder_hidden=32
    ),
    "paper (feature_size 128, heads 8, decoder_hidden 128)": ModelConfig(),
}
JIT_PROBE = f"""
import sys, time
sys.path.append({str(TESTS)!r})
start = time.perf_counter()
from sammp_ext.trajectories import track_modes_batch
from trajectory_cases import synthetic_set
imported = time.perf_counter()
track_modes_batch(synthetic_set(4, seed=0).mixtures, progress=False)
print(imported - start, time.perf_counter() - imported)
"""


def interleaved(
    jobs: dict[str, Callable[[], object]], rounds: int
) -> tuple[dict[str, float], dict[str, float]]:
    """Best wall and best CPU time of every job over ``rounds`` rounds, each round running
    every job once."""
    wall, cpu = dict.fromkeys(jobs, np.inf), dict.fromkeys(jobs, np.inf)
    for _ in range(rounds):
        for name, fn in jobs.items():
            w0, c0 = time.perf_counter(), time.process_time()
            fn()
            wall[name] = min(wall[name], time.perf_counter() - w0)
            cpu[name] = min(cpu[name], time.process_time() - c0)
    return wall, cpu


def gated_plans(p: Mixtures) -> object:
    m = p.shape[2]
    cost = gated_cost(
        pairwise_w2_squared(p.means, p.covs),
        gate(p.means, *typical_step(p.means, p.weights), 1.5, None),
    )
    a, b = p.weights[:, :-1].reshape(-1, m), p.weights[:, 1:].reshape(-1, m)
    return emd_batch(a, b, cost.reshape(-1, m, m))


def model_job(config: ModelConfig, agents: int, horizon: int) -> Callable[[], object]:
    """Forecast ``agents`` vehicles in scenes of ``VEHICLES`` with the untrained model."""
    torch.manual_seed(0)
    model = build_model(config, n_pred=horizon).eval()
    scenes = -(-agents // VEHICLES)
    hist = torch.randn(scenes, VEHICLES, HISTORY, 2, generator=torch.Generator().manual_seed(0))
    batches = [hist[i : i + SCENES_PER_BATCH] * 20 for i in range(0, scenes, SCENES_PER_BATCH)]

    def run() -> None:
        with torch.inference_mode():
            for h in batches:
                b = len(h)
                model.forecast(
                    h,
                    torch.ones(b, VEHICLES, HISTORY, dtype=torch.bool),
                    torch.ones(b, VEHICLES, dtype=torch.bool),
                )

    return run


def jit_times() -> list[tuple[str, float, float]]:
    """Import and first-call seconds of a fresh process, with an empty kernel cache (the
    kernels compile) and with the cache just written (they load)."""
    rows = []
    with tempfile.TemporaryDirectory() as cache:
        env = os.environ | {"NUMBA_CACHE_DIR": cache}
        for label in ("empty cache: compile", "cache written: load"):
            out = subprocess.run(
                [sys.executable, "-c", JIT_PROBE], env=env, capture_output=True, text=True,
                check=True,
            ).stdout  # fmt: skip
            imported, first = (float(x) for x in out.split())
            rows.append((label, imported, first))
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=4000, help="agents of the batched runs")
    parser.add_argument("--pot-agents", type=int, default=400, help="agents of the ot.emd run")
    parser.add_argument("--workers", type=int, default=2, help="threads of the parallel run")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--no-jit", action="store_true", help="skip the compile times (a fresh compile: ~1 min)"
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(1)

    mixtures = synthetic_set(args.agents, seed=args.seed, role_swap=0.1).mixtures
    n, t_len, m = mixtures.shape[:3]
    few = mixtures[: args.pot_agents]
    track_modes_batch(mixtures[:8], progress=False)  # load (or compile) the kernels
    chunk = TrackingParams().chunk  # the stages run chunk by chunk, as the pipeline does
    parts = [validate_mixtures(mixtures[i : i + chunk]) for i in range(0, n, chunk)]
    plans = [step_plans(p.means, p.covs, p.weights, 1.5) for p in parts]
    mx = validate_mixtures(mixtures)
    cost = gated_cost(
        pairwise_w2_squared(mx.means, mx.covs),
        gate(mx.means, *typical_step(mx.means, mx.weights), 1.5, None),
    ).reshape(-1, m, m)
    a, b = mx.weights[:, :-1].reshape(-1, m), mx.weights[:, 1:].reshape(-1, m)
    k = min(len(cost), 4000)  # problems of the per-problem loops

    def c_loop() -> None:
        for i in range(k):
            emd_c(a[i], b[i], cost[i], 100000, 1)

    runs: dict[str, tuple[int, Callable[[], object]]] = {
        "track_modes_batch, 1 thread": (n, lambda: track_modes_batch(mixtures, progress=False)),
        f"track_modes_batch, {args.workers} threads": (
            n,
            lambda: track_modes_batch(mixtures, workers=args.workers, progress=False),
        ),
        "the same, 1 thread, seed_previous=False": (
            n,
            lambda: track_modes_batch(mixtures, seed_previous=False, progress=False),
        ),
        "the same, 1 thread, one ot.emd per step (solver='pot')": (
            len(few),
            lambda: track_modes_batch(few, solver="pot", progress=False),
        ),
    }
    runs |= {
        f"model inference, {name}, 1 thread": (n, model_job(config, n, t_len))
        for name, config in MODELS.items()
    }
    params = TrackingParams()
    stages = {
        "validation": lambda: [
            validate_mixtures(mixtures[i : i + chunk]) for i in range(0, n, chunk)
        ],
        "W2 costs": lambda: [pairwise_w2_squared(p.means, p.covs) for p in parts],
        "heading + gate": lambda: [
            gate(p.means, *typical_step(p.means, p.weights), 1.5, None) for p in parts
        ],
        "costs + gate + OT plans (emd_batch)": lambda: [gated_plans(p) for p in parts],
        "modes of 25 steps + linking (compiled, per agent)": lambda: [
            _modes_and_links(p, pl, params) for p, pl in zip(parts, plans, strict=True)
        ],
    }
    solvers = {
        "emd_batch (this package)": (len(cost), lambda: emd_batch(a, b, cost)),
        "ot.emd, one call per problem": (k, lambda: emd_loop(a[:k], b[:k], cost[:k])),
        "POT's C solver called directly (ot.lp.emd_wrap.emd_c)": (k, c_loop),
    }
    load0 = os.getloadavg()[0]
    jobs: dict[str, Callable[[], object]] = {name: fn for name, (_, fn) in runs.items()}
    jobs |= stages
    jobs |= {name: fn for name, (_, fn) in solvers.items()}
    wall, cpu = interleaved(jobs, args.rounds)

    # POT's batched solver is iterative: one run, with its error against the exact cost
    kb = min(k, 300)
    exact = emd_batch(a[:kb], b[:kb], cost[:kb])[1]
    start = time.perf_counter()
    res = solve_batch(
        cost[:kb], reg=0.1, a=a[:kb], b=b[:kb], max_iter=200, tol=1e-12, method="proximal"
    )
    batch_time = (time.perf_counter() - start) / kb
    batch_err = float(np.median(np.abs((res.plan * cost[:kb]).sum(axis=(1, 2)) - exact)))
    stats = emd_batch(a[:k], b[:k], cost[:k])[2]
    load1 = os.getloadavg()[0]
    jit = [] if args.no_jit else jit_times()

    print(f"`{command_line('tracking.py', argv)}`\n")
    print(
        f"{platform.machine()}, {os.cpu_count()} cores, numpy {np.__version__}, numba "
        f"{numba.__version__}, POT {ot.__version__}, torch {torch.__version__}; load average "
        f"{load0:.1f} at start, {load1:.1f} at end; T = {t_len}, M = {m}; best of "
        f"{args.rounds} interleaved rounds\n"
    )
    print("| run | agents | wall s | agents / s (wall) | CPU s | agents / s (CPU) |")
    print("|---|---|---|---|---|---|")
    for name, (agents, _) in runs.items():
        w, c = wall[name], cpu[name]
        print(f"| {name} | {agents} | {w:.2f} | {agents / w:,.0f} | {c:.2f} | {agents / c:,.0f} |")
    print(f"\n| stage (1 thread, {n} agents, chunks of {chunk}) | CPU s | µs / agent (CPU) |")
    print("|---|---|---|")
    for name in stages:
        print(f"| {name} | {cpu[name]:.3f} | {1e6 * cpu[name] / n:,.1f} |")
    print(f"\n| OT solver, {m}x{m} problems | µs / problem (CPU) | median cost error |")
    print("|---|---|---|")
    for name, (count, _) in solvers.items():
        print(f"| {name} | {1e6 * cpu[name] / count:,.1f} | 0 |")
    name = "ot.batch.solve_batch (proximal, reg 0.1, 200 it.)"
    print(f"| {name} | {1e6 * batch_time:,.1f} | {batch_err:.2g} |")
    print(
        f"\nemd_batch on {k} problems: {stats.pivots / k:.2f} pivots per problem "
        f"(at most {stats.max_pivots}), {stats.fallbacks} handed to ot.emd"
    )
    if not jit:
        return
    print("\n| fresh process (kernels) | import s | first call s (4 agents) |\n|---|---|---|")
    for label, imported, first in jit:
        print(f"| {label} | {imported:.2f} | {first:.2f} |")


if __name__ == "__main__":
    main()
