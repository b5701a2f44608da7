"""INTERACTION's data path: reading and building scenes, and lane tokens for a million scenes.

Reading: ``read_interaction`` (parse, checks, gap splits, the canonical table and the map
check) against the bare ``pyarrow.csv.read_csv`` of the same files, in rows per second;
then ``prepare`` (reading, scenes of every vehicle within 30 m, the cache written) in rows per
second. Goal: reading and building scenes at >= 300 k rows/s on one core.

Lane tokens: the lane-token windows of ``N`` scene origins on the map's routes
(``LaneWindows(routes).windows(..., distinct_m=0.5)``, what the dataset gathers per batch)
against the same windows without merging coinciding routes and on single lanelets, and the
per-point successor-chain search ``lanes.lanelet2.lanelet_paths_many`` on a sample, in
scenes per second, and the time for a million scenes.

    .venv/bin/python benchmarks/interaction.py --root data/interaction \\
        --location DR_USA_Roundabout_FT --scenes 1000000 --out benchmarks/results/interaction.md

Pinned to one core by the caller (``taskset -c 0``) for the one-core figures.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pyarrow.csv as pcsv

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import write_report

from lanes import LaneWindows
from lanes.lanelet2 import lanelet_paths_many, read_lanelet2, route_centerlines
from sammp_ext.config import load_config
from sammp_ext.data.prepare import prepare_from_config
from sammp_ext.data.sources.interaction import (
    MAPS_FOLDER,
    TRACKS_FOLDER,
    read_interaction,
)

REPO = Path(__file__).resolve().parents[1]


def _best(fn: object, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()  # type: ignore[operator]
        times.append(time.perf_counter() - start)
    return min(times)


def reading(root: Path, location: str, repeats: int) -> tuple[list[str], int]:
    folder = root / TRACKS_FOLDER / location
    files = sorted(folder.glob("vehicle_tracks_*.csv"))
    rows = sum(pcsv.read_csv(f).num_rows for f in files)
    parse = _best(lambda: [pcsv.read_csv(f) for f in files], repeats)
    read = _best(lambda: list(read_interaction(folder, progress=False)), repeats)
    config = load_config(REPO / "configs" / "interaction" / "tiny.toml")
    with tempfile.TemporaryDirectory() as tmp:
        prepared = config.replace(
            **{"data.raw": str(root), "data.locations": [location], "data.cache": tmp + "/c"}
        )
        build = _best(lambda: prepare_from_config(prepared, force=True, progress=False), repeats)
    lines = [
        f"{location}: {len(files)} files, {rows:,} rows; best of {repeats}.",
        "",
        "| step | s | rows/s | ratio to the bare parse |",
        "|---|---:|---:|---:|",
        f"| pyarrow.csv.read_csv (baseline) | {parse:.3g} | {rows / parse:,.0f} | 1.00 |",
        f"| read_interaction (checks, tables, map) | {read:.3g} | {rows / read:,.0f} | "
        f"{read / parse:.2f} |",
        f"| prepare (reading, scenes, cache) | {build:.3g} | {rows / build:,.0f} | "
        f"{build / parse:.2f} |",
    ]
    return lines, rows


def tokens(root: Path, location: str, scenes: int, sample: int, seed: int) -> list[str]:
    lanelet_map = read_lanelet2(root / MAPS_FOLDER / f"{location}.osm")
    routes = LaneWindows(route_centerlines(lanelet_map))
    singles = LaneWindows(lanelet_map.centerlines())
    tracks = next(iter(read_interaction(root / TRACKS_FOLDER / location, progress=False))).tracks
    xy = np.column_stack([tracks["x"].to_numpy(), tracks["y"].to_numpy()])
    rng = np.random.default_rng(seed)
    origins = xy[rng.integers(0, len(xy), scenes)]  # scene origins where vehicles drive
    window = {"behind_m": 10.0, "ahead_m": 40.0, "points": 16, "max_distance_m": 8.0}
    cases = (
        ("routes, distinct_m = 0.5 (the shipped tokens)", routes, 0.5),
        ("routes, every window (baseline)", routes, 0.0),
        ("single lanelets", singles, 0.0),
    )
    timings = []
    for name, windows, distinct in cases:
        start = time.perf_counter()
        _, _, index = windows.windows(origins, max_lanes=8, distinct_m=distinct, **window)
        seconds = time.perf_counter() - start
        tokens_per_scene = float((index >= 0).sum(1).mean())
        timings.append((name, seconds, tokens_per_scene))
    base = timings[1][1]
    lines = [
        f"Lane tokens on {location}'s map ({len(lanelet_map.lanelets)} lanelets, "
        f"{len(routes.centerlines)} routes), {scenes:,} scene origins on its tracks.",
        "",
        "| tokens | s | scenes/s | a million scenes [s] | tokens / scene | ratio |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for name, seconds, per_scene in timings:
        lines.append(
            f"| {name} | {seconds:.3g} | {scenes / seconds:,.0f} | {1e6 * seconds / scenes:.3g} "
            f"| {per_scene:.2f} | {seconds / base:.3g} |"
        )
    some = origins[:sample]
    start = time.perf_counter()
    lanelet_paths_many(lanelet_map, some, 3.0, 40.0, behind_m=10.0)
    seconds = time.perf_counter() - start
    lines.append(
        f"| lanelet_paths_many per point ({sample:,} points) | {seconds:.3g} | "
        f"{sample / seconds:,.0f} | {1e6 * seconds / sample:.1f} | | "
        f"{(seconds / sample) / (base / scenes):.2f} |"
    )
    return lines


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", type=Path, default=REPO / "data" / "interaction")
    parser.add_argument("--location", default="DR_USA_Roundabout_FT")
    parser.add_argument("--scenes", type=int, default=1_000_000)
    parser.add_argument("--sample", type=int, default=5_000, help="points for lanelet_paths")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    cores = len(os.sched_getaffinity(0))
    read_lines, _ = reading(args.root, args.location, args.repeats)
    body = "\n".join(
        [
            f"CPU cores available: {cores} ({os.uname().machine}).",
            "",
            *read_lines,
            "",
            *tokens(args.root, args.location, args.scenes, args.sample, args.seed),
        ]
    )
    if args.out is not None:
        write_report("interaction.py", body, args.out, argv)
    else:
        print(body)


if __name__ == "__main__":
    main()
