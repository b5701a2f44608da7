"""Traffic-statistics benchmark: rows/s of ``sammp_ext.stats.traffic_stats`` on one thread.

Workload: a synthetic SUMO-like recording of ``--rows`` rows (default 1.5 M) at 10 Hz: 5
straight lanes, vehicles entering every ~0.4 s for 45 s of track each, speeds oscillating
around their own mean (stop-and-go-like), one vehicle in four changing lanes, 5 cm position
noise, lane ids on every row (as SUMO's). Measured on it, each the best of ``--repeat``
runs, one thread, in one process:

* ``traffic_stats`` with the data's lane ids, with lateral bands (lane ids dropped: the
  NGSIM case), with lane ids and a reference line (arc length by projection: the SUMO
  case), and thinned to one vehicle in 15;
* baselines on the same number of rows, same run: ``numpy.argsort`` of one float64
  column (one sort of the rows), and ``numpy.lexsort`` by (frame, lane, y) (the sort a
  straightforward leader search needs);
* the real NGSIM US-101 subset of ../shared/data when present (214,267 rows).

Run: ``.venv/bin/python benchmarks/stats_throughput.py`` (``--rows``, ``--repeat``, ``--out``).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pyarrow as pa  # noqa: E402
from report import write_report  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data" / "ngsim" / "us101-partial" / "tracks.csv"
HZ = 10.0
TRACK_S = 45.0
LANES = 5
WIDTH = 3.5


def synthetic(rows: int, seed: int = 0):
    """The workload of the module doc: one Recording of about ``rows`` rows."""
    from sammp_ext.data.schema import Recording, make_tracks_table

    rng = np.random.default_rng(seed)
    per = int(TRACK_S * HZ)
    n = -(-rows // per)
    enter = np.sort(rng.uniform(0.0, n * 0.4, n))
    mean = rng.uniform(6.0, 25.0, n)
    amp = rng.uniform(0.0, 0.4, n) * mean
    period = rng.uniform(20.0, 60.0, n)
    phase = rng.uniform(0.0, 2 * np.pi, n)
    lane0 = rng.integers(1, LANES + 1, n)
    change = np.where(rng.random(n) < 0.25, rng.choice([-1, 1], n), 0)
    change = np.where((lane0 + change < 1) | (lane0 + change > LANES), -change, change)
    at = rng.uniform(5.0, TRACK_S - 10.0, n)
    k = np.tile(np.arange(per), n) / HZ
    rep = np.repeat
    w = 2 * np.pi / rep(period, per)
    # y = integral of mean + amp sin(w t + phase): a speed that never goes below 0.6 mean
    y = rep(mean, per) * k - rep(amp, per) / w * (
        np.cos(w * k + rep(phase, per)) - np.cos(rep(phase, per))
    )
    moved = np.clip((k - rep(at, per)) / 4.0, 0.0, 1.0)  # a 4 s lane change
    x = (rep(lane0, per) - 0.5 + rep(change, per) * moved) * WIDTH
    lane = np.floor(x / WIDTH).astype(np.int64) + 1
    x = x + rng.normal(0.0, 0.05, len(k))
    y = y + rng.normal(0.0, 0.05, len(k))
    frame = rep(np.round(enter * HZ).astype(np.int64), per) + np.tile(np.arange(per), n)
    table = make_tracks_table(
        source="synthetic",
        recording="synthetic",
        vehicle_id=rep(np.arange(1, n + 1), per),
        frame=frame,
        hz=HZ,
        x=x,
        y=y,
        lane_id=lane,
    )
    return Recording("synthetic", HZ, table)


def best(fn: Callable[[], object], repeat: int) -> tuple[float, float]:
    """Best wall and CPU seconds of ``repeat`` calls."""
    wall, cpu = [], []
    for _ in range(repeat):
        start, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - c0)
    return min(wall), min(cpu)


def report(rows: int, repeat: int) -> str:
    from lanes import Centerline
    from sammp_ext.data.schema import Recording
    from sammp_ext.stats import load_recordings_for_stats, traffic_stats

    rec = synthetic(rows)
    n = rec.num_rows
    bands = Recording(
        rec.name, rec.hz, rec.tracks.set_column(6, "lane_id", pa.nulls(n, pa.int32()))
    )
    y = rec.tracks["y"].to_numpy()
    line = Centerline.from_points(
        "reference", np.array([[WIDTH * 2.5, y.min() - 10.0], [WIDTH * 2.5, y.max() + 10.0]])
    )
    referenced = Recording(rec.name, rec.hz, rec.tracks, reference_line=line)
    frame = rec.tracks["frame"].to_numpy()
    lane = rec.tracks["lane_id"].to_numpy()
    column = np.random.default_rng(1).permutation(y)

    traffic_stats([rec])  # warm up (first-call imports and allocations)
    cases = {
        "lane ids from the data": lambda: traffic_stats([rec]),
        "lateral bands (NGSIM case, no lane ids)": lambda: traffic_stats([bands]),
        "lane ids and a reference line to project on (SUMO case)": lambda: traffic_stats(
            [referenced]
        ),
        "thinned, thin=15": lambda: traffic_stats([rec], thin=15),
    }
    timed = {name: best(fn, repeat) for name, fn in cases.items()}
    argsort = best(lambda: np.argsort(column), repeat)
    lexsort = best(lambda: np.lexsort((y, lane, frame)), repeat)
    stats = traffic_stats([rec])

    def rate(seconds: float) -> str:
        return f"{n / seconds:,.0f}"

    lines = [
        f"Workload: synthetic SUMO-like recording, {n:,} rows at 10 Hz, "
        f"{int(stats.scalars['vehicles']):,} vehicles, {LANES} lanes; one thread "
        f"(best of {repeat}); {os.cpu_count()} CPU cores, load average at the end "
        f"{os.getloadavg()[0]:.1f}.",
        "",
        "| measure | rows/s (per CPU-s) | time | vs numpy.argsort of N float64 "
        "| vs numpy.lexsort by (frame, lane, y) | goal |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for name, (wall, cpu) in timed.items():
        lines.append(
            f"| traffic_stats, {name} | {rate(wall)} ({rate(cpu)}) | {wall:.3g} s "
            f"| {wall / argsort[0]:.1f} x | {wall / lexsort[0]:.2f} x | >= 1,000,000 rows/s |"
        )
    lines += [
        f"| baseline: numpy.argsort of {n:,} float64 | {rate(argsort[0])} | {argsort[0]:.3g} s "
        "| 1 | | |",
        f"| baseline: numpy.lexsort by (frame, lane, y) | {rate(lexsort[0])} "
        f"| {lexsort[0]:.3g} s | | 1 | |",
    ]
    if SHARED.is_file():
        real = load_recordings_for_stats(SHARED, source="tracks")
        m = sum(r.num_rows for r in real)
        wall, cpu = best(lambda: traffic_stats(real), repeat)
        lines.append(
            f"| traffic_stats, real NGSIM US-101 subset ({m:,} rows, 3 recordings, bands) "
            f"| {m / wall:,.0f} ({m / cpu:,.0f}) | {wall:.3g} s | | | |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rows", type=int, default=1_500_000, help="synthetic rows")
    parser.add_argument("--repeat", type=int, default=5, help="runs per measure (best kept)")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks/results/stats_throughput.md")
    args = parser.parse_args(argv)
    write_report("stats_throughput.py", report(args.rows, args.repeat), args.out, argv)


if __name__ == "__main__":
    main()
