"""The ``sammp-ext`` command line: argument parsing only, each subcommand one call into the API.

Heavy modules (torch, SUMO) are imported inside the subcommands so that ``--help`` is fast.
Every output option is added with ``_add_out`` and checked by ``main`` (``check_outputs``,
through ``sammp_ext.io.check_output``) before its subcommand does any work.
"""

from __future__ import annotations

import argparse
import os
import sys
import typing
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, cast

from sammp_ext.errors import SammpError
from sammp_ext.io import check_output  # light: no numpy

if TYPE_CHECKING:
    from sammp_ext.config import Config


def _number(kind: type, rule: str, holds: Callable[[float], bool]) -> Callable[[str], float]:
    """An argparse ``type``: ``kind`` of the text, which must satisfy ``rule`` (argparse then
    exits with 2 naming the option, the value and the rule)."""

    def parse(text: str) -> float:
        try:
            value: float = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected {kind.__name__} {rule}, got {text!r}"
            ) from None
        if not holds(value) or value != value:
            raise argparse.ArgumentTypeError(f"expected {kind.__name__} {rule}, got {text!r}")
        return value

    parse.__name__ = f"{kind.__name__} {rule}"
    return parse


AT_LEAST_ONE = _number(int, ">= 1", lambda v: v >= 1)
NON_NEGATIVE_INT = _number(int, ">= 0", lambda v: v >= 0)
POSITIVE_NUMBER = _number(float, "> 0", lambda v: 0 < v < float("inf"))


def _choices(key: str) -> list[str]:
    """The names a config key's Literal allows (``"data.source"``: the source kinds): each
    registry of names is spelled once, in its config type, and the options follow it."""
    from sammp_ext.config import SECTIONS

    section, _, name = key.partition(".")
    return [str(value) for value in typing.get_args(typing.get_type_hints(SECTIONS[section])[name])]


def _horizons(text: str) -> tuple[float, ...]:
    """``--horizons 1,2,3``: positive seconds (argparse names the option when it fails)."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds like 1,2,3, got {text!r}") from None
    if not values or not all(0 < v < float("inf") for v in values):
        raise argparse.ArgumentTypeError(f"expected positive seconds like 1,2,3, got {text!r}")
    return values


def _add_set_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override one config key (repeatable), e.g. --set scenes.sample_stride=5",
    )


class Output(typing.NamedTuple):
    """An output option of a subcommand: checked by ``main`` before the subcommand runs."""

    option: str  # "--out"
    dest: str  # its attribute of the parsed arguments
    folder: bool  # an output folder (else a file)
    read_with: str | None  # a flag with which the option names an input instead (--verify)


def _add_out(
    p: argparse.ArgumentParser,
    help: str,
    *,
    folder: bool,
    required: bool = False,
    default: Path | None = None,
    read_with: str | None = None,
) -> None:
    """``--out``, declared as an output of ``p``: every output option is added here, so that
    ``main`` checks each one (``check_outputs``) before any work is done."""
    p.add_argument("--out", type=Path, required=required, default=default, help=help)
    declared = p.get_default("outputs") or ()
    p.set_defaults(outputs=(*declared, Output("--out", "out", folder, read_with)))


def check_outputs(args: argparse.Namespace) -> None:
    """The one check of a command's output options (``sammp_ext.io.check_output``): each can
    be written, else a ``SammpError`` naming the option, the path and why. Outputs that come
    from a config or experiment file when the option is not given are checked by the
    subcommand with the same function, once it has read the file."""
    for output in getattr(args, "outputs", ()):
        value = getattr(args, output.dest)
        if value is not None and not (output.read_with and getattr(args, output.read_with)):
            check_output(value, output.option, folder=output.folder)


def _add_config_args(p: argparse.ArgumentParser, *, required: bool = False) -> None:
    p.add_argument(
        "--config",
        type=Path,
        required=required,
        help="TOML config file (see docs/config.md); defaults apply to keys it leaves out",
    )
    _add_set_arg(p)


def _config_from_args(args: argparse.Namespace, **extra: object) -> Config:
    """The config named by --config (or the defaults), with --set and subcommand flags applied."""
    from sammp_ext.config import load_config

    flags = [(k, v) for k, v in extra.items() if v is not None]
    return load_config(args.config, [*args.overrides, *flags])


def _simulate(args: argparse.Namespace) -> int:
    from sammp_ext.simulation import simulate

    config = _config_from_args(
        args,
        **{
            "simulation.scenario": args.scenario,
            "simulation.seconds": args.seconds,
            "simulation.seed": args.seed,
            "simulation.road_seed": args.road_seed,
        },
    )
    from sammp_ext.config import write_config

    result = simulate(config.simulation, args.out, progress=not args.quiet)
    write_config(config, args.out)
    print(result.summary())
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    from sammp_ext.experiments.calibrate import calibrate
    from sammp_ext.stats import load_recordings_for_stats, traffic_stats

    config = _config_from_args(
        args,
        **{"simulation.scenario": args.scenario, "simulation.seconds": args.seconds},
    )
    recordings = load_recordings_for_stats(
        args.real, source=args.real_source, hz=args.real_hz, units=args.real_units
    )
    real = traffic_stats(recordings, lane_width_m=config.lanes.lane_width_m, name=str(args.real))
    result = calibrate(
        config.simulation,
        real,
        args.out,
        trials=args.trials,
        thin=args.thin,
        repeats=args.repeats,
        lane_width_m=config.lanes.lane_width_m,
        jobs=args.jobs,
        seed=args.seed,
        warm_start=args.warm_start,
        progress=not args.quiet,
    )
    print(result.summary())
    return 0


def _prepare(args: argparse.Namespace) -> int:
    from sammp_ext.data.cache import verify_files
    from sammp_ext.data.prepare import prepare_from_config

    if args.verify:
        if args.out is None:
            raise SammpError("prepare --verify: give the cache to check with --out")
        verify_files(args.out, checksums=True)
        print(f"{args.out}: every file matches its size and checksum in the manifest")
        return 0
    config = _config_from_args(
        args,
        **{
            "data.source": args.source,
            "data.raw": None if args.raw is None else str(args.raw),
            "data.cache": None if args.out is None else str(args.out),
            "data.lanes_dir": None if args.lanes_dir is None else str(args.lanes_dir),
            "data.hz": args.hz,
            "data.units": args.units,
        },
    )
    if args.out is None:
        check_output(config.data.cache, "data.cache", folder=True)
    given = [f for f, v in (("--hz", args.hz), ("--units", args.units)) if v is not None]
    if given and config.data.source != "tracks":
        raise SammpError(
            f"{' and '.join(given)}: options of --source tracks only "
            f"(data.source is {config.data.source!r})"
        )
    result = prepare_from_config(
        config, force=args.force, strict=args.strict, progress=not args.quiet
    )
    for warning in result.warnings:
        print(f"sammp-ext prepare: warning: {warning}", file=sys.stderr)
    print(result.message)
    print(result.summary())
    return 0


def _stats(args: argparse.Namespace) -> int:
    import json

    from sammp_ext.stats.report import run_stats

    config = _config_from_args(
        args,
        **{
            "data.source": args.source,
            "data.hz": args.hz,
            "data.units": args.units,
            "lanes.lane_width_m": args.lane_width,
        },
    )
    result = run_stats(
        config,
        args.data,
        against=args.against,
        against_source=args.against_source,
        thin=args.thin,
        against_thin=args.against_thin,
        lane_source=args.lanes,
        band_origin=args.band_origin,
        against_lane_source=args.against_lanes,
        against_band_origin=args.against_band_origin,
        against_lane_width_m=args.against_lane_width,
        seed=args.seed,
        out=args.out,
    )
    if args.json:
        print(json.dumps(result.as_json(), indent=2))
    else:
        print(result.table())
        if result.files:
            print("wrote " + ", ".join(str(f) for f in result.files))
    return 0


def _train(args: argparse.Namespace) -> int:
    from sammp_ext.config import load_config
    from sammp_ext.training import train

    init = [] if args.init is None else [("train.init", str(args.init))]
    config = load_config(args.config, [*args.overrides, *init])
    if args.out is None:
        check_output(Path(config.train.out) / config.name, "train.out", folder=True)
    result = train(
        config,
        data=args.data,
        out=args.out,
        resume=args.resume,
        allow_missing_lanes=args.allow_missing_lanes,
        progress=not args.quiet,
    )
    if os.environ.get("RANK", "0") == "0":  # under torchrun, one summary, not one per process
        print(result.summary())
    return 0


def _add_lanes_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--allow-missing-lanes",
        action="store_true",
        help="run a lane model on a cache without lanes (it then forecasts as the base model)",
    )


def _add_threads_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--threads",
        type=NON_NEGATIVE_INT,
        default=0,
        help="torch CPU threads (0 = torch's default; 1 on a shared or small machine)",
    )


def _set_threads(args: argparse.Namespace) -> None:
    if args.threads > 0:
        import torch

        torch.set_num_threads(args.threads)


def _evaluate(args: argparse.Namespace) -> int:
    import json

    from sammp_ext.evaluation import evaluate, format_table

    _set_threads(args)
    result = evaluate(
        args.runs,
        cache=args.data,
        split=args.split,
        baseline=args.baseline == "cv",
        batch_size=args.batch_size,
        device=args.device,
        trajectories=args.trajectories,
        horizons_s=args.horizons,
        ci=args.ci,
        resamples=args.resamples,
        allow_missing_lanes=args.allow_missing_lanes,
        progress=not (args.quiet or args.json),
    )
    groups = args.group or ["ego"]
    if args.json:
        if len(groups) > 1:
            raise SammpError("evaluate --json: give one --group (the JSON holds one group)")
        print(json.dumps(result.as_json(groups[0])))
    else:
        print("\n\n".join(format_table(result, group) for group in groups))
    return 0


def _track(args: argparse.Namespace) -> int:
    from sammp_ext.inference.track import track_split

    _set_threads(args)
    out = track_split(
        args.run,
        cache=args.data,
        split=args.split,
        out=args.out,
        batch_size=args.batch_size,
        device=args.device,
        allow_missing_lanes=args.allow_missing_lanes,
        progress=not args.quiet,
    )
    print(f"wrote {out}")
    return 0


def _ablate(args: argparse.Namespace) -> int:
    from sammp_ext.ablation import load_ablation, run_ablation

    ablation = load_ablation(args.file, args.overrides)
    if args.out is None:
        check_output(ablation.default_out, "--out (default)", folder=True)
    result = run_ablation(
        ablation, out=args.out, jobs=args.jobs, progress=not args.quiet, backend=args.backend
    )
    print(result.summary())
    return 1 if result.failures else 0


def _transfer(args: argparse.Namespace) -> int:
    from sammp_ext.experiments.transfer import load_transfer, run_transfer

    experiment = load_transfer(args.file)
    check_output(experiment.out, f"{args.file}: out", folder=True)
    result = run_transfer(experiment, jobs=args.jobs, progress=not args.quiet)
    print(result.table)
    print("\nwrote " + ", ".join(str(p) for p in result.files))
    return 0


def _interaction(args: argparse.Namespace) -> int:
    from sammp_ext.experiments.interaction import load_interaction, run_interaction

    experiment = load_interaction(args.file)
    check_output(experiment.out, f"{args.file}: out", folder=True)
    result = run_interaction(experiment, jobs=args.jobs, progress=not args.quiet)
    print(result.table)
    print("\nwrote " + ", ".join(str(p) for p in result.files))
    return 0


def _unseen(args: argparse.Namespace) -> int:
    from sammp_ext.experiments.unseen import unseen_report

    report = unseen_report(args.files, args.out)
    print(report.table)
    print("wrote " + ", ".join(str(p) for p in report.files))
    return 0


def _plot(args: argparse.Namespace) -> int:
    from sammp_ext.plots.run import plot_run_curves, plot_scene

    if args.kind == "roads":  # the generated roads of a simulate folder: no run
        if args.data is None or args.runs:
            raise SammpError("plot roads: give --data SIMULATE_FOLDER (no run)")
        from sammp_ext.plots.roads import road_gallery

        print(f"wrote {road_gallery(args.data, args.out)}")
        return 0
    if not args.runs:
        raise SammpError(f"plot {args.kind}: give a run folder or --model NAME")
    if args.kind == "curves":
        out = plot_run_curves(args.runs, args.out)
    else:
        if args.data is None or len(args.runs) != 1:
            raise SammpError(f"plot {args.kind}: give one run and --data CACHE")
        out = plot_scene(
            args.kind,
            args.runs[0],
            args.out,
            cache=args.data,
            split=args.split,
            scene=args.scene,
            vehicle=args.vehicle,
            steps=args.steps,
            device=args.device,
            allow_missing_lanes=args.allow_missing_lanes,
        )
    print(f"wrote {out}")
    return 0


def _predict(args: argparse.Namespace) -> int:
    from sammp_ext.inference.forecaster import predict_file

    out = predict_file(
        args.run,
        args.tracks,
        args.out,
        hz=args.hz,
        units=args.units,
        t0=args.t0,
        ego=args.ego,
        recording=args.recording,
        device=args.device,
    )
    print(f"wrote {out}")
    return 0


def _demo(args: argparse.Namespace) -> int:
    from sammp_ext.demo import run_demo

    config = _config_from_args(args) if args.config or args.overrides else None
    report = run_demo(args.out, config=config, jobs=args.jobs, progress=not args.quiet)
    print(report)
    return 0


def _config_reference(args: argparse.Namespace) -> int:
    from sammp_ext.config import config_reference
    from sammp_ext.io import atomic_write_text

    text = config_reference()
    if args.out is None:
        print(text)
    else:
        atomic_write_text(args.out, text + "\n")
        print(f"wrote {args.out}")
    return 0


DEMO_HELP = """\
Runs the main job on the embedded default (simulated SUMO traffic, configs/demo.toml):
simulate the default traffic (the US-101 study area calibrated against real NGSIM, at a
grid of demand and bottleneck levels), prepare the parquet cache, train the tiny base and lane
models (at once, --jobs 2), evaluate both against the CV baseline, extract the lane
model's OT trajectories, draw the figures (attention, density, trajectories, training
curves) and report every file written. Re-running reuses what is done (finished runs are
kept, killed ones resume).

To run the same on real NGSIM: download the six US-101 / I-80 "vehicle trajectory data"
text files (see docs/data.md) into one folder, then
  sammp-ext prepare --source ngsim --raw NGSIM_FOLDER --out cache/ngsim \\
      [--lanes-dir FOLDER_WITH_centerlines101.txt_AND_centerlines80.txt]
  sammp-ext train configs/base.toml --data cache/ngsim --out runs/ngsim-base
  sammp-ext train configs/lane.toml --data cache/ngsim --out runs/ngsim-lane
  sammp-ext evaluate runs/ngsim-base runs/ngsim-lane --data cache/ngsim --baseline cv
  sammp-ext track runs/ngsim-lane --data cache/ngsim --out ngsim-trajectories.parquet
  sammp-ext plot attention runs/ngsim-lane --data cache/ngsim --scene 0 --out attention.png
"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sammp-ext",
        description="Multi-modal joint motion forecasting of all vehicles in a road scene.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("simulate", help="simulate a built-in or generated road in SUMO")
    p.add_argument("--scenario", choices=_choices("simulation.scenario"), default=None)
    p.add_argument(
        "--seconds", type=POSITIVE_NUMBER, default=None, help="simulated seconds recorded"
    )
    p.add_argument("--seed", type=NON_NEGATIVE_INT, default=None)
    p.add_argument(
        "--road-seed",
        type=NON_NEGATIVE_INT,
        default=None,
        help="a generated road's geometry (roundabout, intersection, winding-road, ramp-merge, "
        "roads: the families in turn)",
    )
    _add_out(p, "output folder", folder=True, required=True)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_config_args(p)
    p.set_defaults(handler=_simulate)

    p = sub.add_parser(
        "calibrate", help="search a scenario's SUMO parameters to match real traffic (optuna)"
    )
    p.add_argument("--scenario", choices=_choices("simulation.scenario"), default=None)
    p.add_argument("--real", type=Path, required=True, help="real data: a cache or raw source")
    p.add_argument("--real-source", choices=_choices("data.source"), default=None)
    p.add_argument(
        "--real-hz", type=POSITIVE_NUMBER, default=None, help="frame rate of a tracks file"
    )
    p.add_argument("--real-units", choices=_choices("data.units"), default=None)
    p.add_argument(
        "--trials", type=AT_LEAST_ONE, required=True, help="completed trials wanted (>= 1)"
    )
    _add_out(p, "calibrated config file (.toml)", folder=False, required=True)
    p.add_argument(
        "--thin",
        type=AT_LEAST_ONE,
        default=1,
        help="keep 1 simulated vehicle in K (as the real sample)",
    )
    p.add_argument(
        "--seconds", type=POSITIVE_NUMBER, default=None, help="simulated seconds per trial"
    )
    p.add_argument(
        "--repeats",
        type=AT_LEAST_ONE,
        default=1,
        help="seeds simulated per trial, statistics pooled",
    )
    p.add_argument("--jobs", type=AT_LEAST_ONE, default=1, help="trials at a time")
    p.add_argument(
        "--seed", type=NON_NEGATIVE_INT, default=0, help="seed of the sampler and the thinning"
    )
    p.add_argument(
        "--warm-start",
        type=Path,
        default=None,
        help="an earlier study's journal (FILE.study.log): its 10 best trials run first",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_config_args(p)
    p.set_defaults(handler=_calibrate)

    p = sub.add_parser("prepare", help="raw data -> parquet scene cache")
    p.add_argument("--source", choices=_choices("data.source"), default=None)
    p.add_argument("--raw", type=Path, default=None, help="raw file or folder")
    _add_out(p, "cache folder (with --verify: the cache checked)", folder=True, read_with="verify")
    p.add_argument("--lanes-dir", type=Path, default=None, help="NGSIM CAD lane files folder")
    p.add_argument(
        "--hz",
        type=POSITIVE_NUMBER,
        default=None,
        help="tracks: frame rate of the file [Hz] (data.hz)",
    )
    p.add_argument(
        "--units",
        choices=_choices("data.units"),
        default=None,
        help="tracks: units of the file (data.units)",
    )
    p.add_argument("--force", action="store_true", help="rebuild even if up to date")
    p.add_argument(
        "--verify", action="store_true", help="only check --out's files against the manifest"
    )
    p.add_argument(
        "--strict", action="store_true", help="refuse implausible speeds and accelerations"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_config_args(p)
    p.set_defaults(handler=_prepare)

    sources = _choices("data.source")
    p = sub.add_parser(
        "stats", help="traffic statistics of a dataset, or two compared (docs/stats.md)"
    )
    p.add_argument("data", type=Path, help="scene cache folder, or raw data read by --source")
    p.add_argument("--against", type=Path, default=None, help="a second dataset to compare to")
    p.add_argument("--source", choices=sources, default=None, help="reader of DATA (data.source)")
    p.add_argument("--against-source", choices=sources, default=None, help="default: --source")
    p.add_argument(
        "--hz", type=POSITIVE_NUMBER, default=None, help="tracks: frame rate [Hz] (data.hz)"
    )
    units_help = "tracks: units (data.units)"
    p.add_argument("--units", choices=_choices("data.units"), default=None, help=units_help)
    p.add_argument("--thin", type=AT_LEAST_ONE, default=1, help="keep one vehicle of DATA in THIN")
    p.add_argument("--against-thin", type=AT_LEAST_ONE, default=1, help="keep one of OTHER in THIN")
    p.add_argument("--seed", type=NON_NEGATIVE_INT, default=0, help="seed of the thinning")
    lane_sources = ["auto", "data", "bands"]
    p.add_argument("--lanes", choices=lane_sources, default="auto", help="lane ids of DATA")
    p.add_argument(
        "--against-lanes", choices=lane_sources, default=None, help="of OTHER (default: --lanes)"
    )
    p.add_argument(
        "--lane-width",
        type=POSITIVE_NUMBER,
        default=None,
        metavar="METRES",
        help="band width of DATA (lanes.lane_width_m, default 3.7)",
    )
    p.add_argument(
        "--against-lane-width",
        type=POSITIVE_NUMBER,
        default=None,
        metavar="METRES",
        help="band width of OTHER (default: DATA's)",
    )
    p.add_argument(
        "--band-origin",
        default="min",
        metavar="min|fit|METRES",
        help="left border of DATA's band 1: smallest x, fitted, or given",
    )
    p.add_argument(
        "--against-band-origin",
        default=None,
        metavar="min|fit|METRES",
        help="left border of OTHER's band 1 (default: --band-origin)",
    )
    p.add_argument("--json", action="store_true", help="print JSON instead of the tables")
    _add_out(p, "write stats.json, .md, .png here", folder=True)
    _add_config_args(p)
    p.set_defaults(handler=_stats)

    p = sub.add_parser("train", help="train a model from a config file")
    _add_lanes_arg(p)
    p.add_argument("config", type=Path, help="TOML config, e.g. configs/tiny.toml")
    p.add_argument("--data", type=Path, default=None, help="scene cache (default: data.cache)")
    _add_out(p, "run folder (default: train.out/NAME)", folder=True)
    p.add_argument("--resume", action="store_true", help="continue from the run's last.pt")
    p.add_argument(
        "--init",
        type=Path,
        default=None,
        metavar="RUN",
        help="fine-tune: a new run starts from this run folder's or checkpoint's weights "
        "(train.init; a run resumed from its last.pt ignores it)",
    )
    _add_set_arg(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(handler=_train)

    p = sub.add_parser("evaluate", help="the paper's table for runs and the CV baseline")
    _add_lanes_arg(p)
    p.add_argument("runs", nargs="*", type=Path, help="run folders or checkpoint files")
    _add_model_arg(p, many=True)
    p.add_argument("--data", type=Path, required=True, help="scene cache")
    p.add_argument("--split", choices=["train", "val", "test"], default="test")
    p.add_argument("--baseline", choices=["cv"], default=None, help="add the CV Kalman row")
    p.add_argument(
        "--group",
        choices=["ego", "all"],
        action="append",
        help="agents scored (default ego); repeat for both tables from one pass",
    )
    p.add_argument("--batch-size", type=AT_LEAST_ONE, default=256)
    p.add_argument("--device", default="auto", help="auto, cpu, cuda ...")
    p.add_argument("--json", action="store_true", help="print JSON instead of the table")
    p.add_argument(
        "--trajectories", action="store_true", help="also score the runs' OT-tracked trajectories"
    )
    p.add_argument(
        "--horizons",
        type=_horizons,
        default=None,
        metavar="S,S,...",
        help="horizons scored [s], e.g. 1,2,3 (default: every whole second of the data's future)",
    )
    p.add_argument(
        "--ci",
        type=float,
        nargs="?",
        const=0.95,
        default=0.0,
        metavar="LEVEL",
        help="bootstrap interval over test scenes of every figure (--ci: 95 %%; --ci 0.9 ...)",
    )
    p.add_argument(
        "--resamples", type=AT_LEAST_ONE, default=1000, help="bootstrap resamples (--ci)"
    )
    _add_threads_arg(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(handler=_evaluate)

    p = sub.add_parser("track", help="OT trajectories of a run's forecasts -> parquet")
    _add_lanes_arg(p)
    p.add_argument("run", type=Path, nargs="?", help="run folder or checkpoint file")
    _add_model_arg(p, many=False)
    p.add_argument("--data", type=Path, required=True, help="scene cache")
    p.add_argument("--split", choices=["train", "val", "test"], default="test")
    _add_out(p, "output .parquet file", folder=False, required=True)
    p.add_argument("--batch-size", type=AT_LEAST_ONE, default=256)
    p.add_argument("--device", default="auto", help="auto, cpu, cuda ...")
    _add_threads_arg(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(handler=_track)

    p = sub.add_parser(
        "plot", help="figures: attention, density, trajectories, curves, roads (a gallery)"
    )
    _add_lanes_arg(p)
    p.add_argument("kind", choices=["attention", "density", "trajectories", "curves", "roads"])
    p.add_argument("runs", nargs="*", type=Path, help="run folder(s); several for curves")
    _add_model_arg(p, many=True)
    p.add_argument(
        "--data",
        type=Path,
        default=None,
        help="scene cache (not for curves); roads: a simulate output folder of generated roads",
    )
    p.add_argument("--split", choices=["train", "val", "test"], default="test")
    p.add_argument(
        "--scene", type=NON_NEGATIVE_INT, default=0, help="position of the scene in the split"
    )
    p.add_argument(
        "--vehicle", type=NON_NEGATIVE_INT, default=None, help="vehicle id (default: the ego)"
    )
    p.add_argument(
        "--steps", type=AT_LEAST_ONE, nargs="*", default=None, help="forecast steps shown"
    )
    p.add_argument("--device", default="cpu")
    _add_out(p, "output .png", folder=False, required=True)
    p.set_defaults(handler=_plot)

    p = sub.add_parser("predict", help="forecast the vehicles of a tracks file")
    p.add_argument("run", type=Path, nargs="?", help="run folder or checkpoint file")
    _add_model_arg(p, many=False)
    p.add_argument("--tracks", type=Path, required=True, help="tracks file (CSV or parquet)")
    _add_out(p, "output .parquet", folder=False, required=True)
    p.add_argument("--hz", type=POSITIVE_NUMBER, default=10.0, help="frame rate of the tracks file")
    p.add_argument("--units", choices=_choices("data.units"), default="m")
    p.add_argument(
        "--t0", type=NON_NEGATIVE_INT, default=None, help="current frame (default: the last)"
    )
    p.add_argument(
        "--ego", type=NON_NEGATIVE_INT, default=None, help="vehicle id centring the scene"
    )
    p.add_argument("--recording", default=None, help="recording to use if several")
    p.add_argument("--device", default="cpu")
    p.set_defaults(handler=_predict)

    p = sub.add_parser("models", help="the shipped models: names, training data, cards")
    p.set_defaults(handler=_models)

    p = sub.add_parser("ablate", help="train and evaluate every variant x seed of an ablation")
    p.add_argument("file", type=Path, help="e.g. configs/ablations/heads.toml (docs/ablations.md)")
    p.add_argument(
        "--jobs",
        type=AT_LEAST_ONE,
        default=1,
        help="runs at a time (local), CPUs of a local Ray (ray)",
    )
    p.add_argument(
        "--backend",
        choices=["local", "ray"],
        default="local",
        help="local: processes on this machine; ray: Ray tasks (RAY_ADDRESS: a cluster)",
    )
    _add_out(p, "experiment folder (default runs/ablations/NAME)", folder=True)
    _add_set_arg(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(handler=_ablate)

    experiments = (
        ("transfer", "simulation-to-real experiment: sim, real, sim + fine-tune, seeds, intervals",
         "configs/results/real_us101.toml", _transfer),
        ("interaction", "held-out experiment (INTERACTION, generated roads): train on some "
         "locations, score the held-out ones once", "configs/interaction/experiment.toml",
         _interaction),
    )  # fmt: skip
    for name, text, example, handler in experiments:
        p = sub.add_parser(name, help=text)
        p.add_argument("file", type=Path, help=f"e.g. {example}")
        p.add_argument("--jobs", type=AT_LEAST_ONE, default=2, help="runs trained at a time")
        p.add_argument("--quiet", action="store_true", help="no progress bars")
        p.set_defaults(handler=handler)

    p = sub.add_parser(
        "unseen", help="seen against unseen roads: the gap of each experiment's models, seeds"
    )
    p.add_argument("files", type=Path, nargs="+", help="e.g. configs/roads/unseen_n16_ego.toml")
    _add_out(p, "write unseen.md, .json, .png here", folder=True, required=True)
    p.set_defaults(handler=_unseen)

    p = sub.add_parser(
        "demo",
        help="the main job on simulated traffic",
        description=DEMO_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_out(p, "output folder", folder=True, default=Path("demo-out"))
    p.add_argument(
        "--jobs",
        type=AT_LEAST_ONE,
        default=2,
        help="models trained at a time, each in its own process",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    _add_config_args(p)
    p.set_defaults(handler=_demo)

    p = sub.add_parser("config-reference", help="print the configuration reference (markdown)")
    _add_out(p, "write it to this file", folder=False)
    p.set_defaults(handler=_config_reference)
    return parser


def _add_model_arg(p: argparse.ArgumentParser, *, many: bool) -> None:
    p.add_argument(
        "--model",
        action="append" if many else "store",
        default=None,
        metavar="NAME",
        help="a shipped model (sammp-ext models) in place of a run folder"
        + ("; repeat for several" if many else ""),
    )


def _resolve_models(args: argparse.Namespace) -> None:
    """``--model NAME`` becomes the shipped model's checked checkpoint file, where a command
    takes run folders: added to ``runs``, or as the one ``run`` (given one way, not both)."""
    if not hasattr(args, "model"):
        return
    from sammp_ext.runs.pretrained import pretrained_path

    if hasattr(args, "runs"):
        args.runs = [*args.runs, *(pretrained_path(name) for name in args.model or [])]
        return
    if (args.run is None) == (args.model is None):
        raise SammpError("give a run folder or --model NAME (one of them)")
    if args.model is not None:
        args.run = pretrained_path(args.model)


def _models(args: argparse.Namespace) -> int:
    from sammp_ext.runs.pretrained import models_table

    print(models_table())
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        check_outputs(args)
        _resolve_models(args)
        return cast(int, args.handler(args))
    except SammpError as exc:
        print(f"sammp-ext {args.command}: error: {exc}", file=sys.stderr)
        return 2
