"""Every script in ``benchmarks/`` runs here on a tiny input, so that no benchmark rots
unnoticed (``tracking.py`` once stopped running after a change of the model's ``forward``
and no test saw it). ``TINY`` maps each file of ``benchmarks/`` to the test that runs it and
to its tiny arguments; ``test_every_benchmark_script_has_a_tiny_run`` fails when a script
on disk is missing from the table, so a new script cannot escape. Each test runs its
script's ``main`` with those arguments (``stats_throughput.py`` in a fresh interpreter: it
sets thread variables at import) and checks the figures it prints or writes, table cell by
table cell: every figure a positive, finite number. Inputs are synthetic: a small cache with
lanes, a synthetic INTERACTION location (``tests/interaction_files.py``), a tiny trained run
(``tests/small_run.py``), short SUMO runs (skipped, saying why, without SUMO)."""

from __future__ import annotations

import importlib
import math
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

import pytest
from synthetic_tracks import driving

from sammp_ext.config import LanesConfig, ScenesConfig
from sammp_ext.data.prepare import prepare

REPO = Path(__file__).resolve().parents[1]
BENCHMARKS = REPO / "benchmarks"


class Tiny(NamedTuple):
    test: str  # the test of this module that runs the script
    args: str  # its tiny arguments, split at spaces; {cache}, {root}, {run}, {tmp} filled in

    def argv(self, **paths: object) -> list[str]:
        return [a.format(**paths) for a in self.args.split()]


TINY: dict[str, Tiny] = {
    "calibration_trial.py": Tiny(
        "test_calibration_trial_times_each_stage_of_a_short_trial",
        "--repeat 1 --seconds 10 --warmup 60 --out {tmp}/calibration.md",
    ),
    "data_pipeline.py": Tiny(
        "test_data_pipeline_measures_raw_to_cache_to_batches",
        "--rows 20000 --batches 3 --work {tmp}/work --out {tmp}/dp.md",
    ),
    "evaluation_throughput.py": Tiny(
        "test_evaluation_throughput_times_evaluate_against_the_model",
        "--run {run} --data {cache} --split val --batch-size 16 --out {tmp}/evaluation.md",
    ),
    "gpu_epoch.py": Tiny(
        "test_gpu_epoch_runs_on_a_cpu_and_reports_every_configuration",
        "--data {cache} --device cpu --steps 2 --batch-sizes 4,8 --precisions fp32 "
        "--models base,lane --threads 1",
    ),
    "interaction.py": Tiny(
        "test_the_interaction_benchmark_reads_builds_and_windows_a_synthetic_location",
        "--root {root} --location DR_TEST_Roundabout_AB --scenes 2000 --sample 50 --repeats 1 "
        "--out {tmp}/interaction.md",
    ),
    "loader_workers.py": Tiny(
        "test_loader_workers_measures_the_worker_counts_against_one_process",
        "--data {cache} --workers 1,2 --batch-size 8 --batches 6 --warmup 2 --open-repeats 2",
    ),
    "straightforward_model.py": Tiny(
        "test_straightforward_model_times_both_models_one_scene_and_a_training_step",
        "--threads 1 --vehicles 1 3 --batch 2 --step-vehicles 3 --history 4 --future 3 "
        "--feature-size 16 --repeats 2 --out {tmp}/straightforward.md",
    ),
    "model_efficiency.py": Tiny(
        "test_model_efficiency_counts_flops_and_times_both_models",
        "--quick --latency-vehicles 4 --history 4 --horizon 3 --lanes 2 --points 4 --threads 1",
    ),
    "road_generation.py": Tiny(
        "test_road_generation_times_each_family_against_the_bare_sumo_run",
        "--seeds 0 --seconds 20 --warmup 5 --out {tmp}/roads.md",
    ),
    # not a script: the helper the others write their reports with
    "report.py": Tiny("test_report_heads_the_file_with_the_command_of_the_run", ""),
    "stats_throughput.py": Tiny(
        "test_stats_throughput_measures_traffic_stats_against_the_sorts",
        "--rows 20000 --repeat 1 --out {tmp}/stats.md",
    ),
    "tracking.py": Tiny(
        "test_tracking_measures_the_tracker_the_solvers_and_the_model",
        "--agents 64 --pot-agents 8 --rounds 1 --no-jit",
    ),
    "training_throughput.py": Tiny(
        "test_training_throughput_compares_train_with_a_bare_loop",
        "--config configs/tiny.toml --data {cache} --work {tmp}/work --steps 2 --repeats 1 "
        "--threads 1",
    ),
    "trajectory_comparison.py": Tiny(
        "test_trajectory_comparison_scores_synthetic_sets_and_a_trained_run",
        "--agents 12 --figure {tmp}/examples.png --data {cache} --run {run} --run {run} "
        "--scenes 64",
    ),
    "trajectory_figures.py": Tiny(
        "test_trajectory_figures_draws_the_mechanics_figure", "--out {tmp}/mechanics.png"
    ),
}


def test_every_benchmark_script_has_a_tiny_run() -> None:
    on_disk = {p.name for p in BENCHMARKS.glob("*.py")}
    assert set(TINY) == on_disk, (
        f"benchmarks/ without a tiny run in TINY: {sorted(on_disk - set(TINY))}; "
        f"in TINY but not on disk: {sorted(set(TINY) - on_disk)}"
    )
    for script, tiny in TINY.items():
        test = globals().get(tiny.test)
        assert tiny.test.startswith("test_") and callable(test), (script, tiny.test)


# -- helpers ----------------------------------------------------------------------------


def tables(text: str) -> list[list[list[str]]]:
    """The markdown tables of ``text``: each its body rows (header and rule dropped), cells
    stripped."""
    found, block = [], []
    for line in [*text.splitlines(), ""]:
        if line.startswith("|"):
            block.append([c.strip() for c in line.strip().strip("|").split("|")])
        elif block:
            assert len(block) >= 2 and set("".join(block[1])) <= set("-: "), block
            assert all(len(r) == len(block[0]) for r in block), block
            found.append(block[2:])
            block = []
    return found


NUMBER = re.compile(r"-?\d[\d,]*(?:\.\d+)?(?:e[-+]?\d+)?")


def numbers(cell: str) -> list[float]:
    """The numbers of a cell (``1,234.5 rows/s (2,000 per CPU-s)``: 1234.5 and 2000)."""
    return [float(x.replace(",", "")) for x in NUMBER.findall(cell)]


def positive(cell: str) -> bool:
    """A cell of figures: at least one number, every one finite and > 0."""
    values = numbers(cell)
    return bool(values) and all(math.isfinite(v) and v > 0 for v in values)


def _number(cell: str) -> float:
    (value,) = numbers(cell)
    return value


@pytest.fixture()
def run_script(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> Iterator[object]:
    """``run_script(script, **paths)``: the script's ``main`` called with its ``TINY``
    arguments (``{tmp}`` is this test's temporary folder), on one torch thread; its stdout."""
    import torch

    monkeypatch.syspath_prepend(str(BENCHMARKS))
    threads = torch.get_num_threads()

    def run(script: str, **paths: Path) -> str:
        args = TINY[script].argv(tmp=tmp_path, **paths)
        torch.set_num_threads(1)
        importlib.import_module(script.removesuffix(".py")).main(args)
        return capsys.readouterr().out

    yield run
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("bench") / "cache"
    recordings = [driving("a", vehicles=60, seed=3, centerlines=True)]
    prepare(
        recordings, out, ScenesConfig(sample_stride=2), LanesConfig(), sources=[], progress=False
    )
    return out


def drawn(path: Path) -> bool:
    """A PNG figure that is not blank."""
    import matplotlib.image

    image = matplotlib.image.imread(path)
    return bool(image.shape[0] > 100 and image.shape[1] > 100 and image.std() > 0)


def _needs_sumo() -> None:
    from sammp_ext.simulation import SumoError
    from sammp_ext.simulation.binaries import find_binary

    try:
        find_binary("sumo")
    except SumoError as exc:
        pytest.skip(f"SUMO is not installed: {exc}")


# -- the scripts --------------------------------------------------------------------------


def test_report_heads_the_file_with_the_command_of_the_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    import report

    out = tmp_path / "deep" / "r.md"
    report.write_report("x.py", "| a |\n|---|\n| 1 |", out, ["--rows", "a b"])
    text = out.read_text()
    assert text.startswith("Command: `.venv/bin/python benchmarks/x.py --rows 'a b'`\n\n| a |")
    assert text in capsys.readouterr().out
    monkeypatch.setattr(sys, "argv", ["x.py", "--n", "3"])
    assert report.command_line("x.py") == ".venv/bin/python benchmarks/x.py --n 3"


def test_stats_throughput_measures_traffic_stats_against_the_sorts(tmp_path: Path) -> None:
    args = TINY["stats_throughput.py"].argv(tmp=tmp_path)
    subprocess.run(
        [sys.executable, str(BENCHMARKS / "stats_throughput.py"), *args],
        cwd=REPO, check=True, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    text = (tmp_path / "stats.md").read_text()
    assert text.startswith("Command: `.venv/bin/python benchmarks/stats_throughput.py --rows")
    (rows,) = tables(text)
    names = [r[0] for r in rows]
    assert sum(n.startswith("traffic_stats, ") for n in names) >= 4
    assert sum(n.startswith("baseline: ") for n in names) == 2
    for r in rows:
        assert positive(r[1]) and positive(r[2]), r  # rows/s (per CPU-s), seconds
        assert all(positive(c) for c in r[3:5] if c), r  # the ratios to the baselines


@pytest.mark.slow
def test_model_efficiency_counts_flops_and_times_both_models(run_script, one_thread: None) -> None:
    out = run_script("model_efficiency.py")
    (rows,) = tables(out)
    assert len(rows) > 25 and all(positive(value) for _, value in rows), rows
    names = [name for name, _ in rows]
    assert "efficient: throughput" in names and "training speed-up efficient / naive" in names
    assert sum(n.startswith(("base: inference", "lane: inference")) for n in names) == 4


@pytest.mark.slow
def test_tracking_measures_the_tracker_the_solvers_and_the_model(run_script) -> None:
    out = run_script("tracking.py")
    runs, stages, solvers = tables(out)
    assert len(runs) == 6 and sum("model inference" in r[0] for r in runs) == 2
    for r in runs:  # agents, wall s, agents / s (wall), CPU s, agents / s (CPU)
        assert positive(r[1]) and positive(r[3]) and positive(r[5]), r
    assert len(stages) == 5 and all(positive(r[2]) for r in stages), stages  # µs / agent
    assert len(solvers) == 4
    for r in solvers:  # µs per problem; the cost error, 0 for the exact solvers
        assert positive(r[1]) and math.isfinite(_number(r[2])) and _number(r[2]) >= 0, r
    pivots = re.search(r"emd_batch on \d+ problems: ([0-9.]+) pivots per problem", out)
    assert pivots is not None and float(pivots.group(1)) > 0


def test_road_generation_times_each_family_against_the_bare_sumo_run(run_script) -> None:
    _needs_sumo()
    out = run_script("road_generation.py")
    (rows,) = tables(out)
    assert [r[0] for r in rows] == ["roundabout", "intersection", "winding-road", "ramp-merge"]
    for r in rows:  # seconds, bare sumo seconds, ratio, vehicles, rows, the goal's verdict
        assert all(positive(c) for c in r[1:6]), r
        assert r[6].split()[0] in ("yes", "no"), r


def test_trajectory_figures_draws_the_mechanics_figure(run_script, tmp_path: Path) -> None:
    run_script("trajectory_figures.py")
    assert drawn(tmp_path / "mechanics.png")


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    from tests.small_run import small_run

    return small_run(tmp_path_factory.mktemp("trained"))


@pytest.mark.slow
def test_trajectory_comparison_scores_synthetic_sets_and_a_trained_run(
    run_script, trained: tuple[Path, Path], tmp_path: Path
) -> None:
    run, data = trained
    out = run_script("trajectory_comparison.py", run=run, cache=data)
    model, *synthetic, by_kind = tables(out)
    assert len(synthetic) == 3  # the three regimes
    methods = [r[0] for r in model]
    assert "OT modes (gate 1.5 m)" in methods and "hungarian @K" in methods
    # mean ± half-width over the runs (0 here: the same run twice); minADE, minFDE, MR,
    # top-1 FDE, switches, K, then the off-road mass and share (may be 0 on the road)
    for r in model:
        assert all(positive(c.split("±")[0]) for c in (r[1], r[2], r[4], r[6])), r
        assert all(math.isfinite(v) and v >= 0 for c in r[1:] for v in numbers(c)), r
        assert all(0 <= v <= 1 for c in (r[3], r[7], r[8]) for v in numbers(c)), r
    for table in synthetic:
        assert [r[0] for r in table][:2] == ["OT modes (gate 1.5 m)", "OT modes (no gate)"]
        for r in table:
            assert all(positive(c) for c in (r[1], r[2], r[4], r[6])), r
            assert all(math.isfinite(v) and v >= 0 for c in r[1:] for v in numbers(c)), r
    assert all(positive(r[1]) for r in by_kind)
    assert drawn(tmp_path / "examples.png")


@pytest.mark.slow
def test_evaluation_throughput_times_evaluate_against_the_model(
    run_script, trained: tuple[Path, Path], tmp_path: Path
) -> None:
    run, data = trained
    run_script("evaluation_throughput.py", run=run, cache=data)
    text = (tmp_path / "evaluation.md").read_text()
    assert text.startswith("Command: `.venv/bin/python benchmarks/evaluation_throughput.py --run")
    whole, parts = tables(text)
    assert [r[0] for r in whole] == [
        "model inference alone (batches pre-loaded)",
        "`evaluate`, without CV",
        "`evaluate --baseline cv` (fit included)",
    ]
    assert _number(whole[0][3]) == 1.0  # the model's own rate is the baseline
    assert len(parts) == 5
    assert all(positive(c) for r in (*whole, *parts) for c in r[1:]), (whole, parts)
    ratios = re.search(r"without CV / the model's: ([0-9.]+); with CV: ([0-9.]+)", text)
    assert ratios is not None and all(float(x) > 0 for x in ratios.groups())


def test_training_throughput_compares_train_with_a_bare_loop(run_script, cache: Path) -> None:
    out = run_script("training_throughput.py", cache=cache)
    assert "command: .venv/bin/python benchmarks/training_throughput.py --config" in out
    (rows,) = tables(out)
    assert [r[0] for r in rows[:2]] == [
        "bare loop (pre-loaded batches)",
        "`sammp_ext.training.train`",
    ]
    for r in rows[:2]:
        assert all(positive(c) for c in r[1:]), r
    assert math.isfinite(_number(rows[2][3]))  # the overhead, a signed percentage


@pytest.mark.slow
def test_calibration_trial_times_each_stage_of_a_short_trial(run_script, tmp_path: Path) -> None:
    _needs_sumo()
    run_script("calibration_trial.py")
    text = (tmp_path / "calibration.md").read_text()
    assert text.startswith("Command: `.venv/bin/python benchmarks/calibration_trial.py --repeat 1")
    rows_in_area = re.search(r"\(([0-9,]+) rows in the study area\)", text)
    assert rows_in_area is not None and _number(rows_in_area.group(1)) > 0
    (rows,) = tables(text)
    assert len(rows) == 5
    assert all(positive(c) for r in rows for c in r[1:]), rows


@pytest.mark.slow
def test_data_pipeline_measures_raw_to_cache_to_batches(run_script, tmp_path: Path) -> None:
    run_script("data_pipeline.py")  # SUMO's workload, or synthetic tracks without SUMO
    text = (tmp_path / "dp.md").read_text()
    measures, *scenes = tables(text)
    assert len(measures) >= 12 and len(scenes) in (1, 2)
    for r in measures:  # value, baseline, ratio; the goal column is a target, not a figure
        assert all(positive(c) for c in r[1:4] if c), r
    for table in scenes:
        assert [r[0] for r in table] == ["train", "val", "test"]
        for r in table:  # scenes, vehicles / scene; lanes are 0 in the NGSIM-text cache
            assert all(positive(c) for c in r[1:4]), r
            assert all(math.isfinite(v) and v >= 0 for c in r[4:] for v in numbers(c)), r
    if len(scenes) == 2:  # the SUMO cache carries lanes
        assert all(positive(r[4]) for r in scenes[1])


def test_gpu_epoch_runs_on_a_cpu_and_reports_every_configuration(run_script, cache: Path) -> None:
    text = run_script("gpu_epoch.py", cache=cache)
    assert "0 loader worker(s)" in text  # auto: none on a CPU
    (rows,) = tables(text)
    assert [(r[0], r[1], r[2]) for r in rows] == [
        ("base", "4", "fp32"), ("base", "8", "fp32"), ("lane", "4", "fp32"), ("lane", "8", "fp32")
    ]  # fmt: skip
    for r in rows:
        scenes, agents, hours = _number(r[3]), _number(r[4]), _number(r[7])
        assert scenes > 0 and agents >= scenes and math.isfinite(hours) and hours > 0
        assert positive(r[5])  # peak memory
        assert 0 <= _number(r[6]) <= 100  # data wait, a share


@pytest.mark.slow
def test_loader_workers_measures_the_worker_counts_against_one_process(
    run_script, cache: Path
) -> None:
    text = run_script("loader_workers.py", cache=cache)
    workers, checked = text.split("Checked reads")
    (rows,) = tables(workers)
    assert [r[0] for r in rows] == ["0", "1", "2"]  # the one-process baseline first
    assert _number(rows[0][3]) == 1.0
    for r in rows:  # scenes/s, x one process, per CPU-s, CPU per batch (start-up may be 0.00)
        assert all(positive(c) for c in r[2:]), r
    # the checked reads against the same opens with the checks patched out, then an epoch
    opened, whole, inside = tables(checked)[0]
    assert [opened[0], whole[0]] == ["open", "open + one epoch"]
    assert inside[0].startswith("of which the checks")
    assert all(positive(c) for r in (opened, whole) for c in r[1:])
    assert _number(whole[1]) > _number(opened[1])  # the epoch is in it
    assert 0 < _number(inside[1]) <= _number(opened[1])  # timed inside the checked opens
    share = re.search(r"The checks cost (-?[0-9.]+) % of opening and iterating", checked)
    assert share is not None and math.isfinite(float(share.group(1)))


def test_the_interaction_benchmark_reads_builds_and_windows_a_synthetic_location(
    run_script, tmp_path: Path
) -> None:
    from interaction_files import write_root

    root = write_root(tmp_path / "root", ["DR_TEST_Roundabout_AB"], files=3)
    run_script("interaction.py", root=root)
    text = (tmp_path / "interaction.md").read_text()
    assert text.startswith("Command: `.venv/bin/python benchmarks/interaction.py --root")
    reading, tokens = tables(text)
    assert reading[0][0].startswith("pyarrow.csv") and len(reading) == 3
    assert _number(reading[0][3]) == 1.0
    assert all(positive(c) for r in reading for c in r[1:])
    assert len(tokens) == 4
    assert all(positive(c) for r in tokens for c in r[1:] if c)
    # merging coinciding routes never gives more tokens than keeping every window
    assert _number(tokens[0][4]) <= _number(tokens[1][4])


def test_straightforward_model_times_both_models_one_scene_and_a_training_step(
    run_script, tmp_path: Path
) -> None:
    out = run_script("straightforward_model.py")
    assert "Command: `.venv/bin/python benchmarks/straightforward_model.py --threads 1" in out
    agree = re.search(r"differ by at most ([0-9.e+-]+) m", out)
    assert agree is not None and float(agree.group(1)) < 1e-3  # the same network
    (rows,) = tables((tmp_path / "straightforward.md").read_text())
    assert [r[0] for r in rows] == [
        "one scene of 1 vehicles, no autograd", "one scene of 3 vehicles, no autograd",
        "training step, 2 scenes x 3 vehicles",
    ]  # fmt: skip
    assert all(positive(c) for r in rows for c in r[1:]), rows
