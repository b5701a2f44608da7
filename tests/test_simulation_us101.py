"""The calibrated-scenario machinery: the ``us101`` geometry, its study area and bottleneck,
car-following parameters in the routes, and sets of demand levels in one ``simulate`` call.

Oracles: the scenario's stated geometry (lane k's centre at x0 + (k - 1/2) w on the straight
road, the auxiliary lane only between its ends), SUMO's own network file for the
bottleneck's speed limit, and monotonicity of traffic in the demand.
"""

from __future__ import annotations

import dataclasses
import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from needs_sumo import skip_without_sumo

from sammp_ext.config import SimulationConfig
from sammp_ext.data.sources.sumo import read_sumo
from sammp_ext.errors import ConfigError
from sammp_ext.simulation import simulate, simulation_is_current
from sammp_ext.simulation.demand import routes_xml
from sammp_ext.simulation.scenarios import (
    US101_AUX_END_M,
    US101_AUX_START_M,
    US101_LANE_WIDTH_M,
    US101_LEFT_BORDER_M,
    US101_LENGTH_M,
    us101,
)

pytestmark = pytest.mark.slow  # SUMO runs

skip_without_sumo()


def _config(**kw: object) -> SimulationConfig:
    """The us101 scenario (its calibrated drivers) with its own demand and bottleneck, one run."""
    base = SimulationConfig(
        scenario="us101",
        seconds=40.0,
        warmup_s=30.0,
        seed=3,
        demand_veh_h_lane=1600.0,
        ramp_demand_veh_h=900.0,
        bottleneck_speed_m_s=8.0,
        position_noise_m=0.0,  # true positions: the geometry is the oracle
        demand_levels=(),
        bottleneck_levels=(),
    )
    return dataclasses.replace(base, **kw)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return simulate(_config(), tmp_path_factory.mktemp("us101") / "sim", progress=False).out


def test_only_the_study_area_is_recorded(run: Path) -> None:
    (rec,) = read_sumo(run)
    y = rec.tracks["y"].to_numpy()
    assert 0.0 <= y.min() and y.max() <= US101_LENGTH_M
    assert y.max() > US101_LENGTH_M - 20  # vehicles do reach the end of the area
    info = json.loads((run / "simulation.json").read_text())
    assert info["scenario"]["study_area"] == [0.0, US101_LENGTH_M]
    assert info["scenario"]["lane_width_m"] == US101_LANE_WIDTH_M


def test_lanes_where_the_scenario_puts_them(run: Path) -> None:
    (rec,) = read_sumo(run)
    for line in rec.centerlines:
        if line.lane_id <= 6:
            inside = (line.points[:, 1] >= 0) & (line.points[:, 1] <= US101_LENGTH_M)
            expected = US101_LEFT_BORDER_M + (line.lane_id - 0.5) * US101_LANE_WIDTH_M
            np.testing.assert_allclose(line.points[inside, 0], expected, atol=1e-3)
    lane = rec.tracks["lane_id"].to_numpy()
    y = rec.tracks["y"].to_numpy()
    aux = lane == 6
    assert aux.any(), "nobody in the auxiliary lane"
    # junction lanes take the id of the lane leading in: a few metres past the gore
    assert US101_AUX_START_M - 1 <= y[aux].min() and y[aux].max() <= US101_AUX_END_M + 5
    assert set(np.unique(lane)) <= set(range(1, 9))


def test_the_bottleneck_speed_reaches_sumo(run: Path) -> None:
    net = ET.parse(run / "network.net.xml").getroot()
    speeds = {
        e.get("id"): float(e.find("lane").get("speed"))  # type: ignore[union-attr]
        for e in net.iter("edge")
        if e.get("function") != "internal"
    }
    assert speeds["exit"] == pytest.approx(8.0)
    assert speeds["main_out"] == pytest.approx(us101().edge("main_out").speed)


def test_car_following_parameters_reach_the_routes() -> None:
    root = routes_xml(us101(), _config(car_follow_model="IDM", tau=1.4, accel=1.7, decel=3.2))
    types = {t.get("id"): t.attrib for t in root.iter("vType")}
    assert types["car"]["carFollowModel"] == "IDM"
    assert float(types["car"]["tau"]) == 1.4
    assert float(types["car"]["accel"]) == 1.7 and float(types["car"]["decel"]) == 3.2
    assert float(types["truck"]["accel"]) == 1.1  # trucks keep their own limits
    sf = _config(speed_factor_mean=0.9, speed_factor_dev=0.1)
    assert types["car"]["speedFactor"] == "normc(0.8635,0.2864,0.2,2)"  # us101's calibrated
    root = routes_xml(us101(), sf)
    assert next(root.iter("vType")).get("speedFactor") == "normc(0.9,0.1,0.2,2)"


def test_a_set_of_demand_levels_is_one_folder_of_recordings(tmp_path: Path) -> None:
    config = _config(demand_levels=(0.4, 1.2), seconds=30.0)
    result = simulate(config, tmp_path / "set", progress=False)
    assert [p.name for p in result.runs] == ["demand-0.4", "demand-1.2"]
    recs = list(read_sumo(result.out))
    assert [r.name for r in recs] == ["sumo-us101-seed3", "sumo-us101-seed4"]
    low, high = (len(np.unique(r.tracks["vehicle_id"].to_numpy())) for r in recs)
    assert low < high  # more demand, more vehicles
    counts = [json.loads((p / "simulation.json").read_text())["counts"] for p in result.runs]
    assert result.rows == sum(c["rows"] for c in counts)  # FCD rows, approach and exit too
    assert result.rows > sum(r.num_rows for r in recs)
    level = json.loads((result.out / "demand-1.2" / "simulation.json").read_text())["config"]
    assert level["demand_veh_h_lane"] == pytest.approx(1600 * 1.2)
    assert level["ramp_demand_veh_h"] == pytest.approx(900 * 1.2)
    assert simulation_is_current(config, result.out)
    assert not simulation_is_current(_config(demand_levels=(0.4, 1.3)), result.out)
    written = [(p / "fcd.parquet").stat().st_mtime_ns for p in result.runs]
    again = simulate(config, result.out, progress=False)  # finished levels are reused
    assert [(p / "fcd.parquet").stat().st_mtime_ns for p in again.runs] == written
    assert again.rows == result.rows


def test_bottleneck_levels_make_a_grid_from_free_flow_to_jam(tmp_path: Path) -> None:
    config = _config(demand_levels=(1.3,), bottleneck_levels=(0.5, 3.0), seconds=60.0)
    result = simulate(config, tmp_path / "grid", progress=False)
    assert [p.name for p in result.runs] == [
        "demand-1.3-bottleneck-0.5",
        "demand-1.3-bottleneck-3",
    ]
    level = json.loads((result.runs[0] / "simulation.json").read_text())["config"]
    assert level["bottleneck_speed_m_s"] == pytest.approx(4.0)  # 0.5 x 8 m/s
    speeds = []
    for rec in read_sumo(result.out):
        t = rec.tracks
        same = np.diff(t["vehicle_id"].to_numpy()) == 0
        speeds.append(np.median(np.diff(t["y"].to_numpy())[same]) * 10)
    jam, free = speeds
    assert jam < free  # a slower bottleneck backs a queue up into the study area


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"demand_levels": (1.0, 1.0)}, "demand_levels"),
        ({"demand_levels": (0.0,)}, "demand_levels"),
        ({"tau": 0.0}, "simulation.tau"),
        ({"speed_factor_mean": 3.0}, "speed_factor_mean"),
        ({"scenario": "merge"}, "has no bottleneck"),
        ({"bottleneck_speed_m_s": 0.0, "bottleneck_levels": (0.5,)}, "which is 0"),
        ({"bottleneck_levels": (-0.5,)}, "bottleneck_levels"),
    ],
)
def test_bad_values_are_refused(tmp_path: Path, overrides: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        simulate(_config(**overrides), tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()
