"""The driver options of issue 25 change what they claim, on counted cases of short SUMO
runs of the merge scenario (straight along +y, lanes 3.7 m wide from x = 0): the action
step puts every driver's decisions on a grid of its own, the sublane model with lateral
imperfection moves vehicles off their lane centres, EIDM reaches SUMO, and a config
without them writes the routes and arguments it always wrote."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
from needs_sumo import skip_without_sumo

from sammp_ext.config import SimulationConfig
from sammp_ext.errors import ConfigError
from sammp_ext.simulation.demand import routes_xml
from sammp_ext.simulation.run import sumo_arguments
from sammp_ext.simulation.scenarios import SCENARIOS
from sammp_ext.simulation.simulate import check_config, simulate

skip_without_sumo()

WIDTH = 3.7  # merge's lanes


def _run(
    tmp_path: Path, **options: object
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(ids, step numbers, x, y) of 60 s of merge at 600 veh/h a lane, vehicle-major."""
    config = SimulationConfig(
        scenario="merge", seconds=60.0, warmup_s=30.0, demand_veh_h_lane=600.0,
        ramp_demand_veh_h=0.0, **options,  # type: ignore[arg-type]
    )  # fmt: skip
    out = tmp_path / "run"
    simulate(config, out, progress=False)
    table = pq.read_table(out / "fcd.parquet")
    table = table.filter(pc.invert(pc.is_null(table["id"])))
    ids = table["id"].to_numpy(zero_copy_only=False)
    step = np.round(table["time"].to_numpy() * 10).astype(np.int64)
    x, y = table["x"].to_numpy(), table["y"].to_numpy()
    order = np.lexsort((step, ids))
    return ids[order], step[order], x[order], y[order]


def _decision_phases(tmp_path: Path, every: int, **options: object) -> set[int]:
    """For each vehicle of 5 s or more, how many of the ``every`` step phases its
    longitudinal acceleration changes at (a change of the second difference of y)."""
    ids, step, _, y = _run(tmp_path, **options)
    counts = set()
    for vehicle in np.unique(ids):
        sel = ids == vehicle
        if sel.sum() < 50:
            continue
        changes = np.flatnonzero(np.abs(np.diff(np.diff(y[sel], 2))) > 1e-5) + 2
        counts.add(len(np.unique(step[sel][changes] % every)))
    return counts


def test_the_action_step_puts_each_drivers_decisions_on_its_grid(tmp_path: Path) -> None:
    """Deciding every 0.5 s, a driver changes its acceleration on 2 of the 5 phases of the
    0.1 s steps (the decision and the step the new speed is first used in), never on the
    others; deciding every step, on all 5."""
    assert _decision_phases(tmp_path / "a", 5, action_step_s=0.5) == {2}
    assert _decision_phases(tmp_path / "b", 10, action_step_s=1.0) == {2}
    assert _decision_phases(tmp_path / "c", 5) == {5}


def _off_centre(tmp_path: Path, **options: object) -> float:
    """Share of positions on the straight (50 m < y < 400 m) more than 5 cm off a centre."""
    _, _, x, y = _run(tmp_path, **options)
    sel = (y > 50) & (y < 400)
    offset = np.mod(x[sel], WIDTH) - WIDTH / 2
    return float((np.abs(offset) > 0.05).mean())


def test_the_sublane_model_with_lateral_imperfection_leaves_the_lane_centre(
    tmp_path: Path,
) -> None:
    """LC2013 keeps vehicles on their lane centres but during lane changes (a tenth of the
    rows here); SL2015 with lcSigma = 0.3 m has most of them off it."""
    assert _off_centre(tmp_path / "a") < 0.15
    assert _off_centre(tmp_path / "b", lateral_resolution_m=0.8, lc_sigma=0.3) > 0.5


def test_the_options_reach_the_routes_and_the_arguments() -> None:
    merge = SCENARIOS["merge"]()
    config = SimulationConfig(
        scenario="merge", car_follow_model="EIDM", action_step_s=0.5,
        lateral_resolution_m=0.8, lc_sigma=0.3,
    )  # fmt: skip
    car = routes_xml(merge, config).find("vTypeDistribution/vType")
    assert car is not None
    assert car.get("carFollowModel") == "EIDM" and car.get("laneChangeModel") == "SL2015"
    assert car.get("actionStepLength") == "0.5" and car.get("lcSigma") == "0.3"
    args = sumo_arguments("n", "r", "f", config)
    assert args[args.index("--lateral-resolution") + 1] == "0.8"
    assert "--lanechange.duration" not in args  # SUMO takes one of the two
    # without them: LC2013, no new attributes, the lane-change duration as before
    plain = routes_xml(merge, SimulationConfig(scenario="merge"))
    default = plain.find("vTypeDistribution/vType")
    assert default is not None and default.get("laneChangeModel") == "LC2013"
    assert set(default.attrib) == {  # the attributes every earlier run was written with
        "id", "vClass", "length", "width", "maxSpeed", "accel", "decel", "minGap",
        "carFollowModel", "sigma", "tau", "speedFactor", "laneChangeModel", "lcStrategic",
        "lcCooperative", "lcSpeedGain", "probability",
    }  # fmt: skip
    assert "--lanechange.duration" in sumo_arguments("n", "r", "f", SimulationConfig())


def test_lateral_imperfection_without_the_sublane_model_is_refused() -> None:
    with pytest.raises(ConfigError, match="lc_sigma = 0.3: lateral imperfection needs"):
        check_config(SimulationConfig(scenario="merge", lc_sigma=0.3))
