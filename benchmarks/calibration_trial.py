"""Calibration benchmark: the cost of one ``sammp-ext calibrate`` trial, by stage.

A trial of the us101 calibration (configs/calibrated/us101.toml: 10 min of traffic after a
4 min warm-up) is run stage by stage, each the median of ``--repeat`` runs, one at a time:

* ``simulate``: the network, the routes and the SUMO run (``sammp_ext.simulation.simulate``);
* baseline, same run: the SUMO run alone, the ``sumo`` binary on the files ``simulate``
  wrote (what any SUMO calibration pays at the least);
* ``read_sumo``: the FCD parquet to a tracks table;
* ``traffic_stats`` of the simulation (thinned 1 in 12, as the calibration) and
  ``compare_stats`` against the real subset's statistics (computed once, outside the trial).

Reported: seconds per stage, the trial's total, and the total as a ratio to the bare SUMO
run. A trial with ``--repeats K`` costs K times this. Needs ../shared/data for the real
side (else the simulation is compared with itself).

Run: ``.venv/bin/python benchmarks/calibration_trial.py`` (``--repeat``, ``--out``;
``--seconds`` and ``--warmup`` shorten the simulated traffic: the tests' tiny run).
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

from report import write_report

from sammp_ext.config import load_config
from sammp_ext.data.sources.sumo import read_sumo
from sammp_ext.data.sources.sumo_format import FCD_FILE
from sammp_ext.simulation import simulate
from sammp_ext.simulation.binaries import find_binary, sumo_env
from sammp_ext.simulation.demand import ROUTES_FILE
from sammp_ext.simulation.network import NET_FILE
from sammp_ext.simulation.run import sumo_arguments
from sammp_ext.stats import compare_stats, load_recordings_for_stats, traffic_stats

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "configs" / "calibrated" / "us101.toml"
REAL = REPO.parent / "shared" / "data" / "ngsim" / "us101-partial" / "tracks.csv"


def _timed(fn):  # type: ignore[no-untyped-def]
    start = time.perf_counter()
    value = fn()
    return time.perf_counter() - start, value


def report(repeat: int, seconds: float | None = None, warmup: float | None = None) -> str:
    config = load_config(CONFIG).simulation
    if seconds is not None:
        config = dataclasses.replace(config, seconds=seconds)
    if warmup is not None:
        config = dataclasses.replace(config, warmup_s=warmup)
    width = load_config(REPO / "configs" / "us101_traffic.toml").lanes.lane_width_m
    times: dict[str, list[float]] = {k: [] for k in ("simulate", "sumo", "read", "stats")}
    real = None
    if REAL.is_file():
        real = traffic_stats(
            load_recordings_for_stats(REAL, source="tracks", hz=10.0, units="m"),
            lane_width_m=width,
        )
    rows = 0
    for _ in range(repeat):
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "trial"
            t, result = _timed(lambda out=out: simulate(config, out, progress=False))
            times["simulate"].append(t)
            args = sumo_arguments(NET_FILE, ROUTES_FILE, "bare-" + FCD_FILE, config)
            command = [str(find_binary("sumo")), *args, "--no-step-log", "true"]
            t, _ = _timed(
                lambda command=command, out=out: subprocess.run(
                    command, cwd=out, env=sumo_env(), check=True, capture_output=True
                )
            )
            times["sumo"].append(t)
            t, recordings = _timed(lambda out=out: list(read_sumo(out)))
            times["read"].append(t)
            rows = sum(r.num_rows for r in recordings)

            def score(recordings=recordings):  # type: ignore[no-untyped-def]
                sim = traffic_stats(recordings, lane_width_m=width, thin=12)
                return compare_stats(sim, real if real is not None else sim)

            t, _ = _timed(score)
            times["stats"].append(t)
            del result
    med = {k: statistics.median(v) for k, v in times.items()}
    total = med["simulate"] + med["read"] + med["stats"]
    lines = [
        f"One trial: {config.warmup_s:g} s warm-up + {config.seconds:g} s recorded of us101 at "
        f"the calibrated demand ({rows:,} rows in the study area); median of {repeat} runs.",
        "",
        "| stage | seconds | vs the bare SUMO run |",
        "|---|---:|---:|",
        f"| simulate (network, routes, SUMO) | {med['simulate']:.3g} | "
        f"{med['simulate'] / med['sumo']:.3g} x |",
        f"| read_sumo | {med['read']:.3g} | {med['read'] / med['sumo']:.3g} x |",
        f"| traffic_stats (thin 12) + compare_stats | {med['stats']:.3g} | "
        f"{med['stats'] / med['sumo']:.3g} x |",
        f"| **trial** | **{total:.3g}** | **{total / med['sumo']:.3g} x** |",
        f"| baseline: the sumo binary alone | {med['sumo']:.3g} | 1 |",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    default = REPO / "benchmarks/results/calibration_trial.md"
    parser.add_argument("--out", type=Path, default=default)
    parser.add_argument("--seconds", type=float, help="recorded traffic [s] (default: config's)")
    parser.add_argument("--warmup", type=float, help="warm-up [s] (default: the config's)")
    args = parser.parse_args(argv)
    body = report(args.repeat, args.seconds, args.warmup)
    write_report("calibration_trial.py", body, args.out, argv)


if __name__ == "__main__":
    main()
