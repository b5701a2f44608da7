"""Generated-road benchmark: a road of each family drawn, compiled and simulated, on one core.

For each family (``sammp_ext.simulation.roads``) and each of ``--seeds`` road seeds,
``simulate`` of ``--warmup`` + ``--seconds`` of traffic (default 60 s + 10 min, the
generated roads' defaults) into a temporary folder: drawing the geometry, netconvert, the
routes, SUMO and the FCD written as parquet; then ``read_sumo`` of the run (the tracks
table and the route tokens through the junctions). Baseline, same run: the ``sumo`` binary
alone on the files ``simulate`` wrote (what any SUMO pipeline pays at the least). Reported:
seconds per road (median over its seeds), vehicles and rows, the ratio to the bare SUMO
run, and whether it meets the goal of issue 24 (under 30 s a road of 10 minutes' traffic).
SUMO runs single-threaded; the script sets the math libraries to one thread.

Run: ``.venv/bin/python benchmarks/road_generation.py`` (``--seeds``, ``--seconds``,
``--warmup``, ``--out``).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from report import write_report  # noqa: E402

from sammp_ext.config import SimulationConfig  # noqa: E402
from sammp_ext.data.sources.sumo import read_sumo  # noqa: E402
from sammp_ext.data.sources.sumo_format import FCD_FILE  # noqa: E402
from sammp_ext.simulation import simulate  # noqa: E402
from sammp_ext.simulation.binaries import find_binary, sumo_env  # noqa: E402
from sammp_ext.simulation.demand import ROUTES_FILE  # noqa: E402
from sammp_ext.simulation.network import NET_FILE  # noqa: E402
from sammp_ext.simulation.roads import ROAD_FAMILIES  # noqa: E402
from sammp_ext.simulation.run import sumo_arguments  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
GOAL_S = 30.0  # issue 24: a road of 10 minutes' traffic generated and simulated in < 30 s


def _road(family: str, seed: int, seconds: float, warmup: float) -> dict[str, float]:
    config = SimulationConfig(scenario=family, road_seed=seed, seconds=seconds, warmup_s=warmup)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "road"
        start = time.perf_counter()
        result = simulate(config, out, progress=False)
        recording = next(read_sumo(out))
        total = time.perf_counter() - start
        args = sumo_arguments(NET_FILE, ROUTES_FILE, "bare-" + FCD_FILE, config)
        start = time.perf_counter()
        subprocess.run(
            [str(find_binary("sumo")), *args, "--no-step-log", "true"],
            cwd=out, env=sumo_env(), check=True, capture_output=True,
        )  # fmt: skip
        bare = time.perf_counter() - start
    return {
        "total": total,
        "sumo": bare,
        "vehicles": float(result.vehicles),
        "rows": float(recording.num_rows),
    }


def report(seeds: list[int], seconds: float, warmup: float) -> str:
    lines = [
        f"Each road: {warmup:g} s warm-up + {seconds:g} s recorded, road seeds "
        f"{', '.join(map(str, seeds))}; medians over the seeds; one core.",
        "",
        "| family | simulate + read_sumo [s] | bare sumo [s] | vs bare sumo | vehicles | "
        f"rows | under {GOAL_S:g} s (10 min of traffic) |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    for family in ROAD_FAMILIES:
        runs = [_road(family, seed, seconds, warmup) for seed in seeds]
        med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
        worst = max(r["total"] for r in runs) * 600.0 / seconds  # scaled to 10 min
        lines.append(
            f"| {family} | {med['total']:.3g} | {med['sumo']:.3g} | "
            f"{med['total'] / med['sumo']:.3g} x | {med['vehicles']:.0f} | {med['rows']:,.0f} | "
            f"{'yes' if worst < GOAL_S else 'no'} (slowest {worst:.3g} s at 10 min) |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    parser.add_argument("--seconds", type=float, default=600.0, help="recorded traffic [s]")
    parser.add_argument("--warmup", type=float, default=60.0, help="warm-up [s]")
    default = REPO / "benchmarks/results/road_generation.md"
    parser.add_argument("--out", type=Path, default=default)
    args = parser.parse_args(argv)
    write_report(
        "road_generation.py", report(args.seeds, args.seconds, args.warmup), args.out, argv
    )


if __name__ == "__main__":
    main()
