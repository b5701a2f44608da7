"""``run_ablation``: train and score every run of an ablation, resumably, in parallel.

Each run (variant x seed) has its folder ``OUT/VARIANT/seed-S``: ``train`` writes its
checkpoints there and the test-split scores go to ``eval.json``. A run with an ``eval.json``
of the same config is skipped; one without is resumed from its ``last.pt``. With
``jobs > 1`` runs go to spawned processes, each with one torch thread (small models on a
shared CPU slow down many times with more).
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch

from sammp_ext.ablation.record import (
    RunRecord,
    read_record,
    run_dir,
    write_record,
    write_scene_sums,
)
from sammp_ext.ablation.report import (
    BASE_CONFIG_FILE,
    csv_text,
    horizons_of,
    rebased,
    summary_table,
    write_reports,
)
from sammp_ext.ablation.spec import Ablation, EvaluateOptions
from sammp_ext.config import Config, to_dict
from sammp_ext.data.manifest import read_manifest
from sammp_ext.errors import CacheError, ConfigError, SammpError
from sammp_ext.evaluation import evaluate
from sammp_ext.io import atomic_write_text
from sammp_ext.metrics.scores import GROUPS, Scores
from sammp_ext.progress import progress_bar
from sammp_ext.runs.device import resolve_device
from sammp_ext.training import train

RESUME_FILE = "last.pt"  # the checkpoint `train(..., resume=True)` continues from


@dataclass(frozen=True)
class RunFailure:
    """A run that raised a SammpError (diverged, say); it is retried on the next call."""

    variant: str
    seed: int
    message: str

    def __str__(self) -> str:
        return f"{self.variant} seed {self.seed}: {self.message}"


@dataclass(frozen=True)
class _Task:
    variant: str
    seed: int
    config: Config
    run_dir: Path
    evaluate: EvaluateOptions


@dataclass(frozen=True)
class AblationResult:
    """What ``run_ablation`` did. ``table``: the rows of ``results.csv``, one per variant."""

    ablation: Ablation
    out: Path
    records: tuple[RunRecord, ...]  # finished runs, in ablation order
    failures: tuple[RunFailure, ...]
    trained: int  # runs trained, resumed or re-scored by this call (failures included)
    skipped: int  # runs already finished
    table: tuple[dict[str, Any], ...]
    csv_path: Path
    md_path: Path
    plot_path: Path
    scenarios: tuple[AblationResult, ...] = ()  # of a scenario ablation, one per scenario

    def summary(self) -> str:
        if self.scenarios:
            parts = [r.summary() for r in self.scenarios]
            return "\n\n".join([*parts, f"overview: {self.md_path}, {self.plot_path}"])
        head = (
            f"ablation {self.ablation.name}: {len(self.records) + len(self.failures)} runs "
            f"({self.trained} run now, {self.skipped} already done, {len(self.failures)} "
            f"failed) in {self.out}/"
        )
        lines = [head, "", summary_table(self.table, horizons_of(self.records)), ""]
        lines += [f"failed: {f}" for f in self.failures]
        lines.append(f"results: {self.csv_path}, {self.md_path}, {self.plot_path}")
        return "\n".join(lines)


def _execute(task: _Task) -> RunRecord | RunFailure:
    """Train (or resume) one run, score it on the test split, write its ``eval.json``."""
    resume = (task.run_dir / RESUME_FILE).is_file()
    try:
        trained = train(task.config, out=task.run_dir, resume=resume, progress=False)
        scored = evaluate(
            [task.run_dir],
            cache=task.config.data.cache,
            split="test",
            batch_size=task.evaluate.batch_size,
            max_batches=task.evaluate.max_batches,
            device=task.config.train.device,
            scene_sums=True,
            progress=False,
        )
    except SammpError as exc:
        return RunFailure(task.variant, task.seed, str(exc))
    (model,) = scored.models
    groups = {g: model.group(g) for g in GROUPS}
    write_scene_sums({g: s.scene_sums or {} for g, s in groups.items()}, task.run_dir)
    record = RunRecord(
        variant=task.variant,
        seed=task.seed,
        params=sum(p.numel() for p in trained.model.parameters() if p.requires_grad),
        train_s=trained.elapsed_s,
        epochs=trained.epochs,
        steps=trained.steps,
        scenes=scored.scenes,
        horizons_s=scored.horizons_s,
        metrics={g: Scores(s.values) for g, s in groups.items()},  # no per-scene sums
        config=to_dict(task.config),
        evaluate=asdict(task.evaluate),
    )
    write_record(record, task.run_dir)
    return record


def _one_thread() -> None:
    torch.set_num_threads(1)


@contextlib.contextmanager
def _threads(n: int) -> Iterator[None]:
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


BACKENDS = ("local", "ray")


def _execute_on_one_thread(task: _Task) -> RunRecord | RunFailure:
    """``_execute`` in a worker process of its own (a Ray task): one torch thread."""
    _one_thread()
    return _execute(task)


def _execute_on_ray(tasks: Sequence[_Task], jobs: int) -> Iterator[RunRecord | RunFailure]:
    """Outcomes in completion order, each run a Ray task asking for one CPU (and one GPU when
    its ``train.device`` resolves to CUDA here). Joins the cluster at ``RAY_ADDRESS`` when it
    is set, else starts a local Ray with ``jobs`` CPUs. Run folders are written by the
    workers: on a cluster, ``--out`` must be on storage that every node sees."""
    try:
        import ray
    except ImportError as exc:
        raise ConfigError(
            "ablate --backend ray needs Ray: pip install 'sammp-ext[cluster]'"
        ) from exc
    if not ray.is_initialized():
        address = os.environ.get("RAY_ADDRESS")
        ray.init(
            address=address,
            num_cpus=None if address else jobs,
            include_dashboard=False,
            log_to_driver=False,
        )
    remote = ray.remote(_execute_on_one_thread)
    pending = [
        remote.options(
            num_cpus=1,
            num_gpus=1 if resolve_device(task.config.train.device).type == "cuda" else 0,
        ).remote(task)
        for task in tasks
    ]
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        yield ray.get(ready[0])


def _execute_all(
    tasks: Sequence[_Task], jobs: int, backend: str = "local"
) -> Iterator[RunRecord | RunFailure]:
    """Outcomes in completion order: on Ray (``backend = "ray"``); locally in this process
    for one job, else in a spawned pool (fork is unsafe once torch has started threads)."""
    if not tasks:
        return
    if backend == "ray":
        yield from _execute_on_ray(tasks, jobs)
        return
    if jobs == 1 or len(tasks) <= 1:
        with _threads(1):
            for task in tasks:
                yield _execute(task)
        return
    context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(
        max_workers=min(jobs, len(tasks)), mp_context=context, initializer=_one_thread
    )
    try:
        futures = [pool.submit(_execute, task) for task in tasks]
        for future in as_completed(futures):
            yield future.result()
    finally:
        pool.shutdown(cancel_futures=True)


def _check_cache(ablation: Ablation, cache: str) -> None:
    try:
        read_manifest(cache)
    except CacheError as exc:
        raise CacheError(
            f"{ablation.path}: data.cache: {exc}. The shipped ablations read the demo's cache: "
            "run `make demo` first, or pass --set data.cache=FOLDER"
        ) from exc


def run_ablation(
    ablation: Ablation,
    *,
    out: str | Path | None = None,
    jobs: int = 1,
    progress: bool = True,
    backend: str = "local",
) -> AblationResult:
    """Train and score every run of ``ablation`` into ``out`` (default
    ``runs/ablations/NAME``), ``jobs`` runs at a time, and write the results there.
    ``backend``: ``"local"`` (processes on this machine) or ``"ray"`` (Ray tasks on a local
    Ray or the cluster at ``RAY_ADDRESS``; docs/ablations.md).

    A run that fails with a SammpError is reported in ``failures`` (and in results.md), the
    others go on; any other exception stops the ablation. Re-running finishes what is left.
    """
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ConfigError(f"jobs: expected an integer >= 1, got {jobs!r}")
    if backend not in BACKENDS:
        raise ConfigError(f"backend: expected one of {', '.join(BACKENDS)}, got {backend!r}")
    out = Path(out) if out is not None else ablation.default_out
    if ablation.scenarios:
        return _run_scenarios(ablation, out, jobs, progress, backend)
    runs = ablation.runs()
    _check_cache(ablation, runs[0].config.data.cache)  # one cache for all (load_ablation)
    options = asdict(ablation.evaluate)
    done: dict[tuple[str, int], RunRecord] = {}
    tasks = []
    for variant, seed, config in runs:
        folder = run_dir(out, variant, seed)
        record = read_record(folder, config, options)
        if record is None:
            tasks.append(_Task(variant, seed, config, folder, ablation.evaluate))
        else:
            done[variant, seed] = record
    skipped = len(done)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "ablation.toml", ablation.path.read_text())

    def ordered() -> list[RunRecord]:
        return [done[v, s] for v, s, _ in runs if (v, s) in done]

    failures: list[RunFailure] = []
    bar = progress_bar(
        total=len(runs), initial=skipped, desc=f"ablation {ablation.name}", unit="run",
        disable=not progress,
    )  # fmt: skip
    with bar:
        for outcome in _execute_all(tasks, jobs, backend):
            if isinstance(outcome, RunFailure):
                failures.append(outcome)
            else:
                done[outcome.variant, outcome.seed] = outcome
                write_reports(ablation, ordered(), out, [str(f) for f in failures])
            bar.set_postfix_str(f"{outcome.variant} seed {outcome.seed}", refresh=False)
            bar.update()
    records = ordered()
    rows, (csv_path, md_path, plot_path) = write_reports(
        ablation, records, out, [str(f) for f in failures]
    )
    return AblationResult(
        ablation=ablation,
        out=out,
        records=tuple(records),
        failures=tuple(failures),
        trained=len(tasks),
        skipped=skipped,
        table=tuple(rows),
        csv_path=csv_path,
        md_path=md_path,
        plot_path=plot_path,
    )


def _run_scenarios(
    ablation: Ablation, out: Path, jobs: int, progress: bool, backend: str
) -> AblationResult:
    """Each scenario's data (simulated and prepared from its config when ``data.raw`` names
    the raw data, ``build_cache``; else its cache must exist), then its ablation into
    ``out/SCENARIO``, then the overview in ``out``."""
    from sammp_ext.ablation.overview import write_overview
    from sammp_ext.simulation import build_cache

    results = []
    for part in ablation.scenarios:
        config = part.runs()[0].config
        if config.data.raw:
            build_cache(config, progress=progress)
        folder = out / part.name.rsplit("/", 1)[-1]
        results.append(
            run_ablation(part, out=folder, jobs=jobs, progress=progress, backend=backend)
        )
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "ablation.toml", ablation.path.read_text())
    # each scenario named by the base config its runs were trained from (its folder's
    # base_config.toml: the scenario's file with the ablation's overrides), not its file alone
    parts = [(rebased(r.ablation, r.out / BASE_CONFIG_FILE), r.out, r.records) for r in results]
    md, png = write_overview(ablation, parts, out)
    rows = [
        {"scenario": r.ablation.name.rsplit("/", 1)[-1], **row} for r in results for row in r.table
    ]
    if rows:
        atomic_write_text(out / "results.csv", csv_text(rows))
    return AblationResult(
        ablation=ablation,
        out=out,
        records=tuple(rec for r in results for rec in r.records),
        failures=tuple(f for r in results for f in r.failures),
        trained=sum(r.trained for r in results),
        skipped=sum(r.skipped for r in results),
        table=tuple(rows),
        csv_path=out / "results.csv",
        md_path=md,
        plot_path=png,
        scenarios=tuple(results),
    )
