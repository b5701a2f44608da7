"""``calibrate`` on a tiny budget: the score, the TOML it writes, resuming, bad input.

Oracles: the score is a hand-computed sum of distance / goal; the written file is a config
that ``load_config`` reads back to the best trial's parameters; the study's journal counts
the trials run; a simulation calibrated against itself scores lower than against a
differently configured one.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
from needs_sumo import skip_without_sumo

from sammp_ext.cli import main
from sammp_ext.config import SimulationConfig, load_config
from sammp_ext.data.sources.sumo import read_sumo
from sammp_ext.errors import ConfigError
from sammp_ext.experiments.calibrate import (
    GOALS,
    SEARCH_SPACE,
    calibrate,
    goal_distances,
    score,
    search_space,
    study_path,
)
from sammp_ext.simulation import simulate
from sammp_ext.stats import TrafficStats, traffic_stats

skip_without_sumo()

BASE = SimulationConfig(
    scenario="us101",
    seconds=60.0,
    warmup_s=15.0,
    seed=1,
    demand_veh_h_lane=1500.0,
    ramp_demand_veh_h=600.0,
    bottleneck_speed_m_s=10.0,
    demand_levels=(),  # one traffic state, not the grid the name us101 gives
    bottleneck_levels=(),
)


@pytest.fixture(scope="module")
def real(tmp_path_factory: pytest.TempPathFactory) -> TrafficStats:
    """'Real' traffic: a us101 run of known parameters."""
    out = simulate(BASE, tmp_path_factory.mktemp("real") / "sim", progress=False).out
    return traffic_stats(list(read_sumo(out)), lane_width_m=3.5, name="reference-run")


def test_score_is_the_sum_of_distances_over_goals() -> None:
    comparison = {
        "speed": {"ks": 0.05, "p": 0.1},
        "acceleration": {"ks": 0.2, "p": 0.1},
        "time_headway": {"ks": 0.3, "p": 0.1},
        "lane_changes_per_vehicle_km": {"a": 1.0, "b": 2.0, "relative_error": -0.5},
        "share_below_5_ms": {"a": 0.1, "b": 0.1, "relative_error": 0.0},
        "jerk": {"ks": 0.9, "p": 0.0},  # not a goal: not scored
    }
    distances = goal_distances(comparison)
    assert distances == {
        "speed": 0.05,
        "acceleration": 0.2,
        "time_headway": 0.3,
        "lane_changes_per_vehicle_km": 0.5,
        "share_below_5_ms": 0.0,
    }
    ratios = [0.05 / 0.1, 0.2 / 0.1, 0.3 / 0.15, 0.5 / 0.25, 0.0]  # 0.5, 2, 2, 2, 0
    assert score(distances) == pytest.approx(2.0 + 0.1 * sum(ratios) / 5)
    met = dict.fromkeys(distances, 0.0) | {"speed": 0.1, "time_headway": 0.15}
    assert score(met) == pytest.approx(1.0 + 0.1 * 2 / 5)  # every goal just met: <= 1.1
    zero = {"a": 0.0, "b": 0.0, "relative_error": float("nan")}
    assert goal_distances({**comparison, "share_below_5_ms": zero})["share_below_5_ms"] == 0.0
    some = {"a": 0.2, "b": 0.0, "relative_error": float("inf")}
    assert goal_distances({**comparison, "share_below_5_ms": some})["share_below_5_ms"] == 1.0
    assert set(GOALS) == set(distances)


def test_the_search_space_leaves_out_what_the_scenario_lacks() -> None:
    assert search_space(BASE) == SEARCH_SPACE
    curve = search_space(dataclasses.replace(BASE, scenario="curve", bottleneck_speed_m_s=0.0))
    assert "bottleneck_speed_m_s" not in curve and "ramp_demand_veh_h" not in curve
    assert "sigma" in curve


@pytest.mark.slow
def test_calibrate_writes_the_best_trial_as_a_config_and_resumes(
    real: TrafficStats, tmp_path: Path
) -> None:
    out = tmp_path / "calibrated.toml"
    first = calibrate(BASE, real, out, trials=2, thin=1, lane_width_m=3.5, progress=False)
    assert first.trials == 2 and study_path(out).is_file()
    config = load_config(out)
    assert config.simulation == first.config
    assert config.simulation.scenario == "us101" and config.simulation.seconds == 60.0
    assert first.score == pytest.approx(score(first.distances))
    text = out.read_text()
    assert "score" in text and "time_headway" in text  # the figures head the file
    # a rerun asking for 3 trials runs one more, keeping the first two
    again = calibrate(BASE, real, out, trials=3, thin=1, lane_width_m=3.5, progress=False)
    assert again.trials == 3
    assert again.score <= first.score
    assert not list(tmp_path.glob(".calibrated.toml.trials.*"))  # trial folders removed
    with pytest.raises(ConfigError, match="another base config"):
        calibrate(
            dataclasses.replace(BASE, seed=2), real, out, trials=3, lane_width_m=3.5, progress=False
        )


@pytest.mark.slow
def test_a_warm_start_runs_the_best_earlier_trials_first(
    real: TrafficStats, tmp_path: Path
) -> None:
    first = calibrate(BASE, real, tmp_path / "a.toml", trials=3, lane_width_m=3.5, progress=False)
    warm = calibrate(
        BASE,
        real,
        tmp_path / "b.toml",
        trials=1,
        lane_width_m=3.5,
        warm_start=study_path(tmp_path / "a.toml"),
        warm_trials=1,
        progress=False,
    )
    # the same parameters and seed give the same traffic: the best trial is reproduced
    assert warm.config == first.config
    assert warm.score == pytest.approx(first.score)
    with pytest.raises(ConfigError, match="no such study journal"):
        calibrate(BASE, real, tmp_path / "c.toml", trials=1, warm_start=tmp_path / "none.log")


@pytest.mark.slow
def test_repeats_pool_the_statistics_of_several_seeds(real: TrafficStats, tmp_path: Path) -> None:
    from sammp_ext.stats import compare_stats

    result = calibrate(
        BASE, real, tmp_path / "r.toml", trials=1, repeats=2, lane_width_m=3.5, progress=False
    )
    assert result.config.seed == BASE.seed  # the file keeps the base seed
    recordings = []
    for k in range(2):
        config = dataclasses.replace(result.config, seed=BASE.seed + k)
        recordings += read_sumo(simulate(config, tmp_path / f"seed-{k}", progress=False).out)
    pooled = traffic_stats(recordings, lane_width_m=3.5, name="simulation")
    assert result.distances == pytest.approx(goal_distances(compare_stats(pooled, real)))
    with pytest.raises(ConfigError, match="repeats must be"):
        calibrate(BASE, real, tmp_path / "x.toml", trials=1, repeats=0)


@pytest.mark.slow
def test_the_reference_parameters_score_better_than_others(real: TrafficStats) -> None:
    """The objective calibrates: the run's own parameters (another seed) match its
    statistics better than a run of very different traffic does."""

    def distance(config: SimulationConfig, folder: Path) -> float:
        from sammp_ext.stats import compare_stats

        stats = traffic_stats(list(read_sumo(simulate(config, folder, progress=False).out)))
        return score(goal_distances(compare_stats(stats, real)))

    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        same = distance(dataclasses.replace(BASE, seed=7), Path(tmp) / "same")
        other = dataclasses.replace(BASE, seed=7, demand_veh_h_lane=300.0, sigma=0.0)
        assert same < distance(other, Path(tmp) / "other")


@pytest.mark.slow
def test_a_killed_calibration_leaves_a_resumable_study_and_no_toml(
    real: TrafficStats, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import sammp_ext.experiments.calibrate as stats_module  # where calibrate looks it up

    out = tmp_path / "killed.toml"
    calls = {"n": 0}
    original = stats_module.traffic_stats

    def interrupted(*args: object, **kwargs: object) -> TrafficStats:
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt  # as a Ctrl-C or a kill in the middle of trial 2
        return original(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(stats_module, "traffic_stats", interrupted)
    with pytest.raises(KeyboardInterrupt):
        calibrate(BASE, real, out, trials=3, lane_width_m=3.5, progress=False)
    assert not out.exists() and study_path(out).is_file()
    assert not list(tmp_path.glob(".killed.toml.trials.*"))
    monkeypatch.setattr(stats_module, "traffic_stats", original)
    resumed = calibrate(BASE, real, out, trials=3, lane_width_m=3.5, progress=False)
    assert resumed.trials == 3 and load_config(out).simulation == resumed.config


@pytest.mark.slow
def test_sumo_failing_on_every_trial_is_a_clear_error(
    real: TrafficStats, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from sammp_ext.errors import SammpError
    from sammp_ext.simulation import run

    arguments = run.sumo_arguments
    monkeypatch.setattr(run, "sumo_arguments", lambda *a: [*arguments(*a), "--no-such-option"])
    with pytest.raises(SammpError, match=r"no trial completed.*sumo failed"):
        calibrate(BASE, real, tmp_path / "f.toml", trials=2, progress=False)
    assert not (tmp_path / "f.toml").exists()


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--trials", "0"], "--trials: expected int >= 1"),
        (["--trials", "1", "--real", "missing.csv"], "missing.csv"),
        (["--trials", "1", "--thin", "0"], "--thin: expected int >= 1"),
    ],
)
def test_bad_input_is_exit_code_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], match: str
) -> None:
    tracks = tmp_path / "real.csv"
    tracks.write_text(
        "recording,vehicle_id,frame,x,y\n" + "".join(f"r,1,{f},2.0,{f * 1.0}\n" for f in range(50))
    )
    real = str(tmp_path / "missing.csv") if "missing.csv" in argv else str(tracks)
    argv = [a for a in argv if a not in ("--real", "missing.csv")]
    args = ["calibrate", "--scenario", "us101", "--real", real, "--real-source", "tracks"]
    try:
        code = main([*args, "--out", str(tmp_path / "c.toml"), "--quiet", *argv])
    except SystemExit as exc:  # argparse's own checks (numbers out of range)
        code = exc.code
    assert code == 2
    assert match in capsys.readouterr().err
    assert not (tmp_path / "c.toml").exists()


def test_an_unknown_scenario_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["calibrate", "--scenario", "i405", "--real", "x", "--trials", "1", "--out", "c"])
    assert exc.value.code == 2
    assert "invalid choice: 'i405'" in capsys.readouterr().err
