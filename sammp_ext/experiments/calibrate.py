"""Calibration: SUMO parameters searched so that simulated traffic matches real traffic.

A trial simulates the scenario with one set of parameters (demand per main lane and of the
ramp, car-following model and its parameters, ``sigma``, ``tau``, acceleration and
deceleration, the desired-speed spread, lane-change eagerness, the downstream bottleneck,
position noise), computes its traffic statistics (``sammp_ext.stats``) and scores them
against the real data's. Each goal's distance is divided by its goal (KS distance of speed
<= 0.10, of longitudinal acceleration <= 0.10, of time headway <= 0.15; lane changes per
vehicle-km and the share of time below 5 m/s within 25 %), and the score is the largest of
these ratios plus a tenth of their mean: the worst goal leads (all goals are met exactly
when the largest ratio is <= 1, so a score <= 1.1), the mean breaks ties and keeps every
term moving. A plain sum was tried first: on US-101 it traded the speed goal for the
others (docs/sumo.md). optuna's TPE sampler proposes the parameters.

The study lives in a journal file beside the output (``FILE.study.log``): a calibration
killed mid-way resumes from it, and the TOML is written (atomically) only at the end.
Every trial uses the same SUMO seed (common random numbers), so scores differ by the
parameters, not by the draw.

The keys not searched come from the base, the config's ``[simulation]``: for ``--scenario
us101`` without a config, what that name gives (``SCENARIO_DEFAULTS``: the 240 s warm-up and
the truck share of the calibrated scenario), as one traffic state (``calibration_base``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sammp_ext.config import Config, DataConfig, SimulationConfig, dumps
from sammp_ext.data.sources.sumo import read_sumo
from sammp_ext.errors import ConfigError, SammpError
from sammp_ext.io import atomic_write_text
from sammp_ext.simulation.binaries import SumoError
from sammp_ext.simulation.simulate import check_config, simulate
from sammp_ext.stats import TrafficStats, compare_stats, traffic_stats

# parameter -> (low, high, log scale) or a tuple of choices
SEARCH_SPACE: dict[str, tuple[float, float, bool] | tuple[str, ...]] = {
    "demand_veh_h_lane": (1000.0, 2600.0, False),
    "ramp_demand_veh_h": (200.0, 1600.0, False),
    "car_follow_model": ("Krauss", "IDM"),
    "sigma": (0.0, 1.0, False),
    "tau": (0.5, 2.0, False),
    "accel": (0.8, 3.5, False),
    "decel": (2.0, 6.0, False),
    "speed_factor_mean": (0.8, 1.2, False),
    "speed_factor_dev": (0.02, 0.3, False),
    "lc_strategic": (0.2, 5.0, True),
    "lc_cooperative": (0.0, 1.0, False),
    "lc_speed_gain": (0.2, 5.0, True),
    "lane_change_duration_s": (1.5, 6.0, False),
    "bottleneck_speed_m_s": (4.0, 20.0, False),
    "position_noise_m": (0.0, 0.3, False),
}

# statistic -> (kind of distance, goal): "ks" (two-sample KS) or "relative" (|a - b| / b)
GOALS: dict[str, tuple[str, float]] = {
    "speed": ("ks", 0.10),
    "acceleration": ("ks", 0.10),
    "time_headway": ("ks", 0.15),
    "lane_changes_per_vehicle_km": ("relative", 0.25),
    "share_below_5_ms": ("relative", 0.25),
}


def goal_distances(comparison: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
    """Each goal's distance (KS statistic or |relative error|) from ``compare_stats``.

    A relative error against a real value of 0 counts 0 where the simulation has 0 too,
    else 1 (100 %).
    """
    out = {}
    for name, (kind, _) in GOALS.items():
        entry = comparison[name]
        if kind == "ks":
            out[name] = float(entry["ks"])
        elif entry["b"] == 0:
            out[name] = 0.0 if entry["a"] == 0 else 1.0
        else:
            out[name] = abs(float(entry["a"]) - float(entry["b"])) / abs(float(entry["b"]))
    return out


SCORE = "max+0.1mean/1"  # the score's definition, part of a study's fingerprint


def score(distances: Mapping[str, float]) -> float:
    """max(distance / goal) + 0.1 mean(distance / goal) over the goals (<= 1.1 when every
    goal is met)."""
    ratios = [distances[name] / goal for name, (_, goal) in GOALS.items()]
    return float(max(ratios) + 0.1 * sum(ratios) / len(ratios))


def goals_met(distances: Mapping[str, float]) -> dict[str, bool]:
    return {name: distances[name] <= goal for name, (_, goal) in GOALS.items()}


@dataclass(frozen=True)
class CalibrationResult:
    """The best trial: its ``[simulation]`` section, score and goal distances."""

    config: SimulationConfig
    score: float
    distances: dict[str, float]
    trials: int  # completed trials in the study
    best_trial: int
    out: Path
    study: Path

    def summary(self) -> str:
        met = goals_met(self.distances)
        lines = [
            f"calibration: {self.trials} trials, best #{self.best_trial} score "
            f"{self.score:.3f}; wrote {self.out}",
            "| statistic | distance | goal | met |",
            "|---|---:|---:|---|",
        ]
        for name, (kind, goal) in GOALS.items():
            what = "KS" if kind == "ks" else "relative error"
            lines.append(
                f"| {name} ({what}) | {self.distances[name]:.3f} | {goal:.2f} "
                f"| {'yes' if met[name] else 'no'} |"
            )
        return "\n".join(lines)


def study_path(out: Path) -> Path:
    """The optuna journal of a calibration writing ``out``."""
    return out.with_name(out.name + ".study.log")


def calibrate(
    base: SimulationConfig,
    real: TrafficStats,
    out: str | Path,
    *,
    trials: int,
    thin: int = 1,
    repeats: int = 1,
    lane_width_m: float = 3.7,
    jobs: int = 1,
    seed: int = 0,
    warm_start: str | Path | None = None,
    warm_trials: int = 10,
    progress: bool = True,
) -> CalibrationResult:
    """Search ``SEARCH_SPACE`` around ``base`` (scenario, seconds, warm-up, seed and every
    key not searched stay as given) for ``trials`` completed trials, minimising ``score``
    against ``real`` (a ``TrafficStats``); write the best as a config file ``out`` (TOML:
    ``[data]`` source sumo and the ``[simulation]`` section) and return it.

    A calibration fits one traffic state, the base's: its ``demand_levels`` and
    ``bottleneck_levels`` (the grid that a scenario's name may give, e.g. ``us101``'s) are
    dropped, and the file written has none (``calibration_base``).

    ``thin`` keeps one simulated vehicle in ``thin`` before the statistics (the real data
    may hold a sample of the vehicles: headways and scenes are then compared like for
    like). A rerun with the same ``out`` resumes the study (same base and real data only).
    ``repeats`` > 1 simulates every trial with that many SUMO seeds (``base.seed``, + 1, ...)
    and scores their pooled statistics: a short run's traffic depends on its seed (when the
    stop-and-go starts), and one seed's score flatters the parameters that happened to fit it.
    ``warm_start``: the journal of an earlier study (``FILE.study.log``) whose ``warm_trials``
    best completed trials, rescored with today's ``score``, are run first (once per study).
    """
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    if not (isinstance(trials, int) and trials >= 1):
        raise ConfigError(f"calibrate: trials must be an integer >= 1, got {trials!r}")
    if not (isinstance(thin, int) and thin >= 1):
        raise ConfigError(f"calibrate: thin must be an integer >= 1, got {thin!r}")
    if not (isinstance(repeats, int) and repeats >= 1):
        raise ConfigError(f"calibrate: repeats must be an integer >= 1, got {repeats!r}")
    if jobs < 1:
        raise ConfigError(f"calibrate: jobs must be >= 1, got {jobs!r}")
    base = calibration_base(base)
    space = search_space(base)
    out = Path(out)
    if out.is_dir():
        raise ConfigError(f"calibrate: --out {out} is a folder; expected a .toml file path")
    out.parent.mkdir(parents=True, exist_ok=True)
    journal = study_path(out)
    fingerprint = json.dumps(
        {
            "base": dataclasses.asdict(base),
            "real": real.name,
            "thin": thin,
            "seed": seed,
            "repeats": repeats,
            "score": SCORE,
        },
        sort_keys=True,
    )
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = JournalStorage(JournalFileBackend(str(journal)))
    study = optuna.create_study(
        study_name="calibration",
        storage=storage,
        load_if_exists=True,
        direction="minimize",
        sampler=optuna.samplers.TPESampler(seed=seed, multivariate=True),
    )
    recorded = study.user_attrs.get("fingerprint")
    if recorded is None:
        study.set_user_attr("fingerprint", fingerprint)
    elif recorded != fingerprint:
        raise ConfigError(
            f"calibrate: {journal} holds a study of another base config or real data; "
            "delete it or choose another --out"
        )
    if warm_start is not None and not study.user_attrs.get("warm_started"):
        for params in best_params(Path(warm_start), warm_trials, space):
            study.enqueue_trial(params)
        study.set_user_attr("warm_started", str(warm_start))
    for stale in out.parent.glob(f".{out.name}.trials.*"):  # left by a killed calibration
        shutil.rmtree(stale, ignore_errors=True)
    workdir = Path(tempfile.mkdtemp(prefix=f".{out.name}.trials.", dir=out.parent))

    def objective(trial: optuna.Trial) -> float:
        try:
            return run_trial(trial)
        except SumoError as exc:  # kept with the trial: the message names the cause
            trial.set_user_attr("failure", str(exc)[-2000:])
            raise

    def run_trial(trial: optuna.Trial) -> float:
        params = _suggest(trial, space)
        folder = workdir / f"trial-{trial.number}"
        recordings = []
        try:
            for k in range(repeats):
                config = dataclasses.replace(base, **params, seed=base.seed + k)
                simulate(config, folder / f"seed-{k}", progress=False)
                recordings += list(read_sumo(folder / f"seed-{k}"))
            stats = traffic_stats(
                recordings, lane_width_m=lane_width_m, thin=thin, seed=seed, name="simulation"
            )
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        distances = goal_distances(compare_stats(stats, real))
        for name, value in distances.items():
            trial.set_user_attr(name, value)
        value = score(distances)
        if not math.isfinite(value):
            raise SumoError(f"trial {trial.number}: score {value} (statistics empty?)")
        return value

    done = _completed(study)
    try:
        if done < trials:
            study.optimize(
                objective,
                n_trials=trials - done,
                n_jobs=jobs,
                catch=(SumoError,),
                show_progress_bar=progress,
            )
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    if not complete:
        failed = [t for t in study.trials if t.state == optuna.trial.TrialState.FAIL]
        reason = failed[-1].user_attrs.get("failure", "") if failed else ""
        raise SammpError(f"calibrate: no trial completed; the last failure: {reason}")
    best = min(complete, key=lambda t: float(t.value if t.value is not None else math.inf))
    config = dataclasses.replace(base, **_params(best.params))
    distances = {name: float(best.user_attrs[name]) for name in GOALS}
    result = CalibrationResult(
        config=config,
        score=float(best.value if best.value is not None else math.inf),
        distances=distances,
        trials=len(complete),
        best_trial=best.number,
        out=out,
        study=journal,
    )
    atomic_write_text(out, calibrated_toml(result, real_name=real.name, thin=thin, repeats=repeats))
    return result


def calibration_base(base: SimulationConfig) -> SimulationConfig:
    """``base`` as one traffic state: without the grid of demand and bottleneck levels (the
    real data are one state; a scenario's grid multiplies the state calibrated)."""
    return dataclasses.replace(base, demand_levels=(), bottleneck_levels=())


def search_space(base: SimulationConfig) -> dict[str, tuple[float, float, bool] | tuple[str, ...]]:
    """``SEARCH_SPACE`` less what the scenario lacks (a ramp, a bottleneck)."""
    scenario = check_config(base)
    space = dict(SEARCH_SPACE)
    if scenario.bottleneck_edge is None:
        del space["bottleneck_speed_m_s"]
    if not scenario.has_ramp:
        del space["ramp_demand_veh_h"]
    return space


def best_params(journal: Path, count: int, space: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The parameters of the ``count`` best completed trials of the study in ``journal``, by
    ``score`` of their recorded goal distances (trials over other parameters are left out)."""
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    if not journal.is_file():
        raise ConfigError(f"calibrate: warm start {journal}: no such study journal")
    storage = JournalStorage(JournalFileBackend(str(journal)))
    try:
        other = optuna.load_study(study_name="calibration", storage=storage)
    except KeyError as exc:
        raise ConfigError(f"calibrate: warm start {journal}: holds no calibration study") from exc
    done = [
        t
        for t in other.trials
        if t.state == optuna.trial.TrialState.COMPLETE
        and all(g in t.user_attrs for g in GOALS)
        and set(t.params) == set(space)
    ]
    if not done:
        raise ConfigError(
            f"calibrate: warm start {journal}: no completed trial over the parameters "
            f"{', '.join(space)}"
        )
    done.sort(key=lambda t: score({g: float(t.user_attrs[g]) for g in GOALS}))
    return [dict(t.params) for t in done[:count]]


def _suggest(trial: Any, space: Mapping[str, Any]) -> dict[str, Any]:
    params: dict[str, Any] = {}
    for name, values in space.items():
        if isinstance(values[0], str):
            params[name] = trial.suggest_categorical(name, list(values))
        else:
            low, high, log = values
            params[name] = trial.suggest_float(name, float(low), float(high), log=bool(log))
    return _params(params)


def _params(params: Mapping[str, Any]) -> dict[str, Any]:
    """Trial parameters as config values, rounded so the TOML reads well."""
    out: dict[str, Any] = {}
    for name, value in params.items():
        out[name] = value if isinstance(value, str) else round(float(value), 4)
    return out


def _completed(study: Any) -> int:
    import optuna

    return sum(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials)


def calibrated_toml(
    result: CalibrationResult, *, real_name: str, thin: int, repeats: int = 1
) -> str:
    """The config file of a calibration: a comment with its figures, ``[data]``, and
    ``[simulation]``."""
    met = goals_met(result.distances)
    head = [
        f"# Calibrated by `sammp-ext calibrate` against {real_name!r} (simulation thinned 1 in "
        f"{thin}, {repeats} seed(s) pooled per trial): {result.trials} trials, best "
        f"#{result.best_trial}, score {result.score:.3f}.",
        "# Goal distances (KS, or relative error):",
        *(
            f"#   {name}: {result.distances[name]:.3f} (goal {goal:.2f}, "
            f"{'met' if met[name] else 'missed'})"
            for name, (_, goal) in GOALS.items()
        ),
    ]
    config = Config(data=DataConfig(source="sumo"), simulation=result.config, name="calibrated")
    return "\n".join(head) + "\n" + dumps(config, sections=("data", "simulation"))
