"""A scenario's name gives one definition wherever it is named: ``us101`` is the calibrated
study area at its grid of traffic states for ``simulate`` (the Python API and the command
line), ``calibrate``, the ablations' configs and any ``SimulationConfig`` built in Python.

Oracles: the committed calibration (``configs/calibrated/us101.toml``) and traffic grid
(``configs/us101_traffic.toml``) read as plain TOML, not through the config code, and the SUMO
inputs ``simulate`` writes (the vehicle types and flows of ``routes.rou.xml``, the speed limits
of ``network.net.xml``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import pytest

from sammp_ext.ablation.spec import load_ablation
from sammp_ext.cli import main
from sammp_ext.config import SimulationConfig, load_config
from sammp_ext.simulation import SumoError
from sammp_ext.simulation.binaries import find_binary
from sammp_ext.simulation.demand import routes_xml
from sammp_ext.simulation.simulate import check_config

REPO = Path(__file__).resolve().parents[1]
CALIBRATED = tomllib.loads((REPO / "configs/calibrated/us101.toml").read_text())["simulation"]
GRID = tomllib.loads((REPO / "configs/us101_traffic.toml").read_text())["simulation"]
# The calibration's values that make the scenario (not how long or with which seed it runs).
DRIVERS = {k: v for k, v in CALIBRATED.items() if k not in ("scenario", "seconds", "seed")}
DRIVERS |= {"demand_levels": GRID["demand_levels"], "bottleneck_levels": GRID["bottleneck_levels"]}
# vType attribute -> the calibrated [simulation] key it carries (for cars)
VTYPE_KEYS = {
    "carFollowModel": "car_follow_model",
    "sigma": "sigma",
    "tau": "tau",
    "accel": "accel",
    "decel": "decel",
    "lcStrategic": "lc_strategic",
    "lcCooperative": "lc_cooperative",
    "lcSpeedGain": "lc_speed_gain",
}


def _has_sumo() -> bool:
    try:
        find_binary("sumo")
    except SumoError:
        return False
    return True


needs_sumo = pytest.mark.skipif(not _has_sumo(), reason="SUMO is not installed")


def _assert_calibrated(config: SimulationConfig, *, grid: bool = True) -> None:
    expected = dict(DRIVERS)
    if not grid:
        expected |= {"demand_levels": [], "bottleneck_levels": []}
    got = {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(config).items()}
    assert config.scenario == "us101"
    assert {k: got[k] for k in expected} == expected


def _assert_calibrated_vtypes(routes: ET.Element) -> None:
    car = next(t for t in routes.iter("vType") if t.get("id") == "car").attrib
    for attribute, name in VTYPE_KEYS.items():
        value = CALIBRATED[name]
        assert (car[attribute] if isinstance(value, str) else float(car[attribute])) == value
    mean, dev = CALIBRATED["speed_factor_mean"], CALIBRATED["speed_factor_dev"]
    assert car["speedFactor"] == f"normc({mean},{dev},0.2,2)"


def test_the_name_us101_gives_the_calibration_and_its_grid() -> None:
    from_command_line = load_config(None, [("simulation.scenario", "us101")]).simulation
    _assert_calibrated(from_command_line)
    # the same traffic as the committed default, and as the dataclass built in Python
    assert from_command_line == load_config(REPO / "configs/us101_traffic.toml").simulation
    assert SimulationConfig(scenario="us101") == from_command_line
    # keys a config gives win; a copy keeps its values
    given = load_config(None, ["simulation.scenario=us101", "simulation.sigma=0.3"]).simulation
    assert given.sigma == 0.3 and given.tau == CALIBRATED["tau"]
    assert dataclasses.replace(from_command_line, seed=4).demand_levels == (0.6, 1.0, 1.3)
    # names without a calibration give the generic drivers of SimulationConfig's defaults
    generic = {f.name: f.default for f in dataclasses.fields(SimulationConfig)}
    merge = dataclasses.asdict(load_config(None, ["simulation.scenario=merge"]).simulation)
    assert merge == generic | {"scenario": "merge"}


def test_the_routes_of_us101_carry_the_calibrated_drivers() -> None:
    config = load_config(None, [("simulation.scenario", "us101")]).simulation
    _assert_calibrated_vtypes(routes_xml(check_config(config), config))


def test_a_scenario_ablation_gets_what_the_name_gives(tmp_path: Path) -> None:
    (tmp_path / "sim.toml").write_text(
        '[data]\nsource = "sumo"\nraw = "sim"\ncache = "cache"\n[simulation]\nscenario = "us101"\n'
    )
    (tmp_path / "road.toml").write_text(
        '[data]\nsource = "sumo"\n[simulation]\nscenario = "merge"\n'
    )
    (tmp_path / "ablation.toml").write_text(
        '[[scenarios]]\nname = "us101-sim"\nbase = "sim.toml"\n'
        '[[scenarios]]\nname = "renamed"\nbase = "road.toml"\nsimulation.scenario = "us101"\n'
        '[[variants]]\nname = "base"\n'
    )
    ablation = load_ablation(tmp_path / "ablation.toml", ["model.feature_size=8", "model.heads=2"])
    for part in ablation.scenarios:
        _assert_calibrated(part.runs()[0].config.simulation)


def test_calibrate_scenario_us101_starts_from_its_definition_as_one_state(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The trials of ``calibrate --scenario us101`` keep the name's keys they do not search
    (its 240 s warm-up) and simulate one traffic state, not the grid."""
    pytest.importorskip("optuna")
    from sammp_ext.experiments import calibrate as calibration

    tracks = tmp_path / "real.csv"
    tracks.write_text(
        "recording,vehicle_id,frame,x,y\n"
        + "".join(
            f"r,{v},{f},{2.0 + 3.5 * v},{f * 1.0 + 5 * v}\n" for v in (1, 2) for f in range(80)
        )
    )
    trials: list[SimulationConfig] = []

    def simulate(config: SimulationConfig, out: Path, **_: Any) -> None:
        trials.append(config)
        raise SumoError("not simulated in this test")

    monkeypatch.setattr(calibration, "simulate", simulate)
    argv = ["calibrate", "--scenario", "us101", "--real", str(tracks), "--real-source", "tracks"]
    code = main([*argv, "--trials", "1", "--out", str(tmp_path / "c.toml"), "--quiet"])
    assert code == 2  # no trial completed
    (trial,) = trials
    searched = set(calibration.SEARCH_SPACE)
    assert trial.warmup_s == CALIBRATED["warmup_s"] == 240.0
    assert trial.truck_fraction == CALIBRATED["truck_fraction"]
    assert trial.demand_levels == () and trial.bottleneck_levels == ()
    assert {"warmup_s", "truck_fraction"}.isdisjoint(searched)


@pytest.mark.slow
@needs_sumo
def test_simulate_scenario_us101_on_the_command_line_writes_the_calibrated_inputs(
    tmp_path: Path,
) -> None:
    """``sammp-ext simulate --scenario us101`` (1 s per run, no warm-up): the grid's 9 runs,
    each with the calibrated vehicle types, its demand level's flows and its bottleneck's
    speed limit in SUMO's network."""
    out = tmp_path / "sim"
    argv = ["simulate", "--scenario", "us101", "--seconds", "1", "--out", str(out)]
    assert main([*argv, "--set", "simulation.warmup_s=0", "--quiet"]) == 0
    levels = [(d, b) for d in GRID["demand_levels"] for b in GRID["bottleneck_levels"]]
    runs = json.loads((out / "simulation.json").read_text())["runs"]
    assert runs == [f"demand-{d:g}-bottleneck-{b:g}" for d, b in levels]
    for name, (demand, bottleneck) in zip(runs, levels, strict=True):
        routes = ET.parse(out / name / "routes.rou.xml").getroot()
        _assert_calibrated_vtypes(routes)
        rates = {f.get("id"): f.get("period") for f in routes.iter("flow")}
        main_rate = demand * CALIBRATED["demand_veh_h_lane"] / 3600
        ramp_rate = demand * CALIBRATED["ramp_demand_veh_h"] / 3600  # one on-ramp lane
        assert {k: float(v[4:-1]) for k, v in rates.items()} == pytest.approx(
            {f"main_in.{k}": main_rate for k in range(5)} | {"onramp.0": ramp_rate}, rel=1e-5
        )
        net = ET.parse(out / name / "network.net.xml").getroot()
        exit_edge = next(e for e in net.iter("edge") if e.get("id") == "exit")
        speeds = [float(lane.get("speed", math.nan)) for lane in exit_edge.iter("lane")]
        limit = bottleneck * CALIBRATED["bottleneck_speed_m_s"]
        assert len(speeds) == 5 and speeds == pytest.approx([limit] * 5, abs=0.01)
    written = load_config(out / "config.toml").simulation  # what the command says it ran
    _assert_calibrated(dataclasses.replace(written, warmup_s=CALIBRATED["warmup_s"]))
