"""Data-pipeline benchmark: raw NGSIM text -> scene cache -> padded batches with lanes.

Workload: SUMO's ``ngsim-like`` scenario simulated long enough for ``--rows`` raw rows in
two recordings (two seeds), each written as an NGSIM raw text file with
``write_ngsim_raw`` so that the real NGSIM reader is measured. Without SUMO, a synthetic
generator stands in (the table says so).

Measured, each with a baseline run in the same process since the machine is noisy:

* raw -> cache end to end (read every file, scenes, parquet) in raw rows/s, against
  ``numpy.loadtxt`` merely reading the same files;
* peak memory (``ru_maxrss`` of a fresh process) of that run with one file and with both:
  bounded by one recording, it should not grow with the second;
* cache bytes per scene;
* cache -> padded batches of 128 with lanes (``SceneDataset.__getitems__``, one thread) in
  scenes/s, against a straightforward per-scene, per-vehicle loop on a subset; the lanes
  come from a cache of the same simulations read with the ``sumo`` reader (NGSIM text
  carries no lane geometry).

Run: ``.venv/bin/python benchmarks/data_pipeline.py`` (``--rows``, ``--work``, ``--out``).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from report import write_report

REPO = Path(__file__).resolve().parents[1]
BATCH = 128
ROWS_PER_SIM_S = 700.0  # ngsim-like at 1800 veh/h/lane, measured: sizes the simulation


def _peak_mib() -> float:
    """This process's peak resident memory (VmHWM: unlike ru_maxrss, not inherited from the
    parent at fork and exec)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _dir_bytes(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


# -- workload ---------------------------------------------------------------------------


def _synthetic(name: str, rows: int, seed: int):
    """Vehicles at NGSIM-like density on 5 straight lanes, 10 Hz (the fallback workload)."""
    from sammp_ext.data.schema import Recording, make_tracks_table

    rng = np.random.default_rng(seed)
    per_vehicle = 300
    n = rows // per_vehicle + 1
    enter = np.sort(rng.uniform(0, n * 0.75, n))
    speed = rng.uniform(12, 30, n)
    lane = rng.integers(1, 6, n)
    k = np.tile(np.arange(per_vehicle), n)
    vid = np.repeat(np.arange(1, n + 1), per_vehicle)
    frame = np.repeat((enter * 10).astype(np.int64), per_vehicle) + k
    y = np.repeat(speed, per_vehicle) * k / 10.0
    x = (np.repeat(lane, per_vehicle) - 0.5) * 3.7 + rng.normal(0, 0.2, len(k))
    table = make_tracks_table(
        source=name,
        recording=name,
        vehicle_id=vid,
        frame=frame,
        hz=10.0,
        x=x,
        y=y,
        lane_id=np.repeat(lane, per_vehicle),
    )
    return Recording(name=name, hz=10.0, tracks=table)


def make_workload(work: Path, rows: int) -> dict[str, Any]:
    """Two raw NGSIM text files (and their SUMO folders) of about ``rows`` rows in all."""
    from sammp_ext.data.sources.ngsim import write_ngsim_raw

    info_path = work / "workload.json"
    if info_path.is_file():
        info = json.loads(info_path.read_text())
        if info.get("requested_rows") == rows:
            return info
    raw = work / "raw"
    raw.mkdir(parents=True, exist_ok=True)
    files, sims, kind = [], [], "SUMO ngsim-like"
    for seed in (0, 1):
        path = raw / f"trajectories-sim{seed}.txt"
        try:
            from sammp_ext.config import SimulationConfig
            from sammp_ext.data.sources import read_source
            from sammp_ext.simulation import simulate

            seconds = round(rows / 2 / ROWS_PER_SIM_S * 1.1)
            folder = work / f"sumo{seed}"
            config = SimulationConfig(seconds=float(seconds), demand_veh_h_lane=1800.0, seed=seed)
            simulate(config, folder, progress=False)
            (recording,) = read_source("sumo", folder)
            sims.append(str(folder))
        except Exception as exc:  # SUMO missing or failing: say so, use synthetic tracks
            kind = f"synthetic (SUMO unavailable: {type(exc).__name__}: {exc})"
            recording = _synthetic(f"syn{seed}", rows // 2, seed)
            sims = []
        write_ngsim_raw(recording, path)
        files.append(str(path))
    info = {"requested_rows": rows, "kind": kind, "files": files, "sumo_folders": sims}
    info_path.write_text(json.dumps(info, indent=2))
    return info


# -- phases run in fresh processes (clean peak memory) ------------------------------------


def phase_prepare(files: list[str], kind: str, out: str, mode: str) -> dict[str, Any]:
    """raw -> cache; times and peak memory as JSON. ``mode``: ``stream`` reads one file at a
    time and hands each recording over; ``list`` reads them all first (``read_source`` on
    their folder), the way a list-returning reader works."""
    from sammp_ext.config import LanesConfig, ScenesConfig
    from sammp_ext.data.prepare import prepare
    from sammp_ext.data.sources import read_source

    imports_mib = _peak_mib()
    read_s = read_cpu_s = 0.0
    rows = 0
    largest = 0
    options = {"progress": False} if kind == "ngsim" else {}

    def timed_read(path: str) -> list:
        nonlocal read_s, read_cpu_s, rows, largest
        start, cpu = time.perf_counter(), time.process_time()
        recs = read_source(kind, path, **options)
        read_s += time.perf_counter() - start
        read_cpu_s += time.process_time() - cpu
        rows += sum(r.num_rows for r in recs)
        largest = max([largest, *(r.tracks.nbytes for r in recs)])
        return recs

    def stream():
        for f in files:
            recs = timed_read(f)
            while recs:  # hand each over without keeping a reference to it
                r = recs.pop(0)
                yield r
                del r

    def whole() -> list:
        (folder,) = {str(Path(f).parent) for f in files}
        return timed_read(folder)

    recordings = stream if mode == "stream" else whole
    start, cpu = time.perf_counter(), time.process_time()
    result = prepare(
        recordings,
        Path(out),
        ScenesConfig(),
        LanesConfig(),
        sources=[Path(f) for f in files],
        source_kind=kind,
        force=True,
        progress=False,
    )
    total = time.perf_counter() - start
    return {
        "rows": rows,
        "scenes": sum(result.counts.values()),
        "total_s": total,
        "read_s": read_s,
        "cpu_s": time.process_time() - cpu,
        "read_cpu_s": read_cpu_s,
        "peak_mib": _peak_mib(),
        "imports_mib": imports_mib,
        "largest_recording_mib": largest / 2**20,
        "cache_bytes": _dir_bytes(Path(out)),
        "summary": result.summary(),
    }


def phase_loadtxt(files: list[str]) -> dict[str, Any]:
    start, cpu = time.perf_counter(), time.process_time()
    rows = sum(len(np.loadtxt(f)) for f in files)
    return {
        "rows": rows,
        "total_s": time.perf_counter() - start,
        "cpu_s": time.process_time() - cpu,
    }


def _naive_batch(tracks: dict[tuple[int, int, int], tuple[float, float]], scenes: list[dict]):
    """The straightforward gather: per scene, per vehicle, per time step, a dict lookup."""
    steps = range(-15, 26)
    items = []
    for sc in scenes:
        ego, t0, rec = sc["ego_id"], sc["frame"], sc["recording"]
        ox, oy = tracks[(rec, ego, t0)]
        traj, mask = [], []
        for v in [ego, *sc["neighbour_ids"]]:
            pts, ok = [], []
            for k in steps:
                p = tracks.get((rec, v, t0 + 2 * k))
                pts.append((p[0] - ox, p[1] - oy) if p else (0.0, 0.0))
                ok.append(p is not None)
            traj.append(pts)
            mask.append(ok)
        items.append((np.array(traj, np.float32), np.array(mask)))
    v = max(t.shape[0] for t, _ in items)
    out = np.zeros((len(items), v, len(steps), 2), np.float32)
    out_mask = np.zeros((len(items), v, len(steps)), bool)
    for i, (t, m) in enumerate(items):
        out[i, : len(t)] = t
        out_mask[i, : len(m)] = m
    return out, out_mask


def phase_loader(cache: str, batches: int) -> dict[str, Any]:
    """cache -> padded batches of 128 with lanes, one thread; and the naive loop baseline."""
    import torch
    from torch.utils.data import DataLoader

    from sammp_ext.data.batch import collate_scenes
    from sammp_ext.data.cache import read_cache_tracks, read_scenes
    from sammp_ext.data.dataset import SceneDataset

    torch.set_num_threads(1)
    start = time.perf_counter()
    ds = SceneDataset(cache, "train", lanes=True)
    open_s = time.perf_counter() - start
    rng = np.random.default_rng(0)
    index = [rng.integers(0, len(ds), BATCH) for _ in range(batches)]
    ds.__getitems__(index[0])  # warm up
    lanes_seen = 0
    start = time.perf_counter()
    for idx in index:
        lanes_seen = max(lanes_seen, ds.__getitems__(idx).lanes.shape[1])
    with_lanes = batches * BATCH / (time.perf_counter() - start)

    plain = SceneDataset(cache, "train")
    start = time.perf_counter()
    for idx in index:
        plain.__getitems__(idx)
    without_lanes = batches * BATCH / (time.perf_counter() - start)

    loader = DataLoader(ds, batch_size=BATCH, shuffle=True, collate_fn=collate_scenes)
    start = time.perf_counter()
    n = 0
    for n, _ in enumerate(loader, 1):
        if n == batches:
            break
    dataloader = n * BATCH / (time.perf_counter() - start)

    tr = read_cache_tracks(cache)
    keys = zip(
        tr["recording"].to_pylist(),
        tr["vehicle_id"].to_pylist(),
        tr["frame"].to_pylist(),
        strict=True,
    )
    xy = zip(tr["x"].to_pylist(), tr["y"].to_pylist(), strict=True)
    tracks = dict(zip(keys, xy, strict=True))
    scenes = read_scenes(cache, "train")
    subset = [scenes.slice(int(i), 1).to_pylist()[0] for i in index[0][:BATCH]]
    naive_batches = 4
    start = time.perf_counter()
    for _ in range(naive_batches):
        _naive_batch(tracks, subset)
    naive = naive_batches * BATCH / (time.perf_counter() - start)
    return {
        "scenes": len(ds),
        "open_s": open_s,
        "with_lanes": with_lanes,
        "without_lanes": without_lanes,
        "dataloader": dataloader,
        "naive": naive,
        "max_lanes_in_batch": lanes_seen,
    }


def _run_phase(args: list[str], env: dict[str, str] | None = None) -> dict[str, Any]:
    """Run one phase in a fresh interpreter (``env``: extra variables); its JSON result."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--phase", *args]
    done = subprocess.run(
        cmd, check=True, capture_output=True, text=True, cwd=REPO, env={**os.environ, **(env or {})}
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


# -- report -----------------------------------------------------------------------------


def report(work: Path, rows: int, batches: int) -> str:
    info = make_workload(work, rows)
    files = info["files"]
    baseline = _run_phase(["loadtxt", *files])
    one = _run_phase(["prepare", "ngsim", str(work / "cache-one"), "stream", files[0]])
    both = _run_phase(["prepare", "ngsim", str(work / "cache-ngsim"), "stream", *files])
    listed = _run_phase(["prepare", "ngsim", str(work / "cache-list"), "list", *files])
    # glibc keeps freed heap memory once large arrays were freed (its mmap threshold grows):
    # with a fixed threshold the peak shows what is live
    fixed = {"MALLOC_MMAP_THRESHOLD_": "131072"}
    one_fixed = _run_phase(["prepare", "ngsim", str(work / "cache-one"), "stream", files[0]], fixed)
    both_fixed = _run_phase(
        ["prepare", "ngsim", str(work / "cache-ngsim"), "stream", *files], fixed
    )
    if info["sumo_folders"]:
        sumo = _run_phase(
            ["prepare", "sumo", str(work / "cache-sumo"), "stream", *info["sumo_folders"]]
        )
        lanes_cache = work / "cache-sumo"
    else:
        sumo, lanes_cache = None, work / "cache-ngsim"
    loader = _run_phase(["loader", str(lanes_cache), str(batches)])

    n = both["rows"]
    e2e, e2e_cpu = n / both["total_s"], n / both["cpu_s"]
    loadtxt, loadtxt_cpu = n / baseline["total_s"], n / baseline["cpu_s"]
    read, read_cpu = n / both["read_s"], n / both["read_cpu_s"]
    rest = n / (both["total_s"] - both["read_s"])
    rest_cpu = n / (both["cpu_s"] - both["read_cpu_s"])
    lines = [
        f"Workload: {info['kind']}, {n:,} raw rows in {len(files)} NGSIM raw text "
        f"files, {both['scenes']:,} scenes; {os.cpu_count()} CPU cores, one process. "
        f"Load average at the end: {os.getloadavg()[0]:.1f} (other jobs share the cores: "
        "rows per CPU-second are the steadier figure).",
        "",
        "| measure | value | baseline (same run) | ratio | goal |",
        "|---|---:|---:|---:|---:|",
        f"| raw -> cache, end to end | {e2e:,.0f} raw rows/s ({e2e_cpu:,.0f} per CPU-s) | "
        f"numpy.loadtxt alone: {loadtxt:,.0f} rows/s ({loadtxt_cpu:,.0f} per CPU-s) | "
        f"{e2e / loadtxt:.2f} | >= 200,000 rows/s |",
        f"| of which: NGSIM reader | {read:,.0f} rows/s ({read_cpu:,.0f} per CPU-s) | | | |",
        f"| of which: hashing, scenes, parquet | {rest:,.0f} rows/s ({rest_cpu:,.0f} per CPU-s) "
        "| | | |",
    ]
    if sumo is not None:
        lines.append(
            f"| raw -> cache, SUMO reader (lanes, reference line) | "
            f"{sumo['rows'] / sumo['total_s']:,.0f} raw rows/s | | | |"
        )
    lines += [
        f"| peak memory, 1 file ({one['rows']:,} rows) | {one['peak_mib']:,.0f} MiB | "
        f"after imports: {one['imports_mib']:,.0f} MiB; largest recording's tracks table: "
        f"{one['largest_recording_mib']:,.0f} MiB | | |",
        f"| peak memory, 2 files ({both['rows']:,} rows) | {both['peak_mib']:,.0f} MiB | "
        f"1 file: {one['peak_mib']:,.0f} MiB | {both['peak_mib'] / one['peak_mib']:.2f} "
        "| bounded by one recording |",
        f"| ... same, MALLOC_MMAP_THRESHOLD_=131072 | {both_fixed['peak_mib']:,.0f} MiB | "
        f"1 file: {one_fixed['peak_mib']:,.0f} MiB | "
        f"{both_fixed['peak_mib'] / one_fixed['peak_mib']:.2f} | |",
        f"| ... 2 files read at once (list-returning reader) | {listed['peak_mib']:,.0f} MiB | "
        f"1 file: {one['peak_mib']:,.0f} MiB | {listed['peak_mib'] / one['peak_mib']:.2f} | |",
        f"| cache size | {both['cache_bytes'] / both['scenes']:.1f} bytes/scene | "
        f"raw text: {sum(Path(f).stat().st_size for f in files) / both['scenes']:.0f} "
        "bytes/scene | | |",
        f"| cache -> batches of {BATCH} with lanes, 1 thread | {loader['with_lanes']:,.0f} "
        f"scenes/s | per-scene loop: {loader['naive']:,.0f} scenes/s | "
        f"{loader['with_lanes'] / loader['naive']:.0f} | >= 20,000 scenes/s |",
        f"| ... without lanes | {loader['without_lanes']:,.0f} scenes/s | | | |",
        f"| ... through DataLoader(batch_size={BATCH}, shuffle=True), lanes | "
        f"{loader['dataloader']:,.0f} scenes/s | | | |",
        f"| SceneDataset open ({loader['scenes']:,} train scenes) | {loader['open_s']:.2f} s "
        "| | | |",
        "",
        "Scenes (NGSIM-text cache):",
        "",
        both["summary"],
    ]
    if sumo is not None:
        lines += ["", "Scenes (SUMO cache, with lane geometry):", "", sumo["summary"]]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rows", type=int, default=2_200_000, help="raw rows in all")
    parser.add_argument("--batches", type=int, default=300, help="loader batches timed")
    parser.add_argument("--work", type=Path, default=Path("/tmp/sammp-bench-data"))
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks/results/data_pipeline.md")
    parser.add_argument("--phase", nargs="+", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.phase:
        name, *rest = args.phase
        if name == "prepare":
            result = phase_prepare(rest[3:], rest[0], rest[1], rest[2])
        elif name == "loadtxt":
            result = phase_loadtxt(rest)
        else:
            result = phase_loader(rest[0], int(rest[1]))
        print(json.dumps(result))
        return
    body = report(args.work, args.rows, args.batches)
    write_report("data_pipeline.py", body, args.out, argv)


if __name__ == "__main__":
    main()
