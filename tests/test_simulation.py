"""simulate() end to end on every scenario: short runs (30 s after a 10 s warm-up).

Oracles: the scenario geometry (lane k's centre on a straight road is at x = (k - 1/2) w),
SUMO's continuous lane change (lateral speed = lane width / duration), determinism.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import shapely
from needs_sumo import skip_without_sumo
from source_tables import assert_same_table

from sammp_ext.config import SimulationConfig
from sammp_ext.data.schema import Recording
from sammp_ext.data.sources.sumo import read_sumo
from sammp_ext.errors import ConfigError
from sammp_ext.simulation import SimulationResult, SumoError, simulate
from sammp_ext.simulation.binaries import find_binary
from sammp_ext.simulation.scenarios import LANE_WIDTH_M

pytestmark = pytest.mark.slow  # SUMO runs

skip_without_sumo()

SECONDS, WARMUP = 30.0, 10.0


def _config(scenario: str, seed: int = 1) -> SimulationConfig:
    return SimulationConfig(
        scenario=scenario,  # type: ignore[arg-type]
        seconds=SECONDS,
        warmup_s=WARMUP,
        seed=seed,
        demand_veh_h_lane=1500.0,
        ramp_demand_veh_h=600.0,
    )


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[SimulationResult, Recording]]:
    root = tmp_path_factory.mktemp("sim")
    out = {}
    for scenario in ("ngsim-like", "merge", "curve"):
        result = simulate(_config(scenario), root / scenario, progress=False)
        (recording,) = read_sumo(result.out)
        out[scenario] = (result, recording)
    return out


def _columns(rec: Recording) -> dict[str, np.ndarray]:
    return {name: rec.tracks[name].to_numpy() for name in ("vehicle_id", "frame", "x", "y")} | {
        "lane": rec.tracks["lane_id"].to_numpy()
    }


@pytest.mark.parametrize("scenario", ["ngsim-like", "merge", "curve"])
def test_scenario_runs_and_writes_its_folder(runs: dict, scenario: str) -> None:
    result, rec = runs[scenario]
    names = {p.name for p in result.out.iterdir()}
    assert {"network.net.xml", "routes.rou.xml", "fcd.parquet", "simulation.json"} <= names
    info = json.loads(result.info_file.read_text())
    assert info["config"]["scenario"] == scenario and info["sumo_version"] == result.sumo_version
    assert info["counts"]["rows"] == result.rows == rec.num_rows > 1000
    vehicles = len(np.unique(_columns(rec)["vehicle_id"]))
    assert info["counts"]["vehicles"] == result.vehicles == vehicles
    assert info["sumo_statistics"]["teleports"]["total"] == 0
    frames = rec.tracks["frame"].to_numpy()
    # The warm-up is not recorded: frames 0 .. seconds * 10 - 1.
    assert frames.min() == 0 and frames.max() == round(SECONDS * 10) - 1


@pytest.mark.parametrize("scenario", ["ngsim-like", "merge", "curve"])
def test_tracks_lie_in_their_lane(runs: dict, scenario: str) -> None:
    """Every row is within half a lane width of its lane's centerline (SUMO switches the lane
    id when the vehicle crosses the border), so tracks and lanes share one frame."""
    _, rec = runs[scenario]
    c = _columns(rec)
    points = shapely.points(c["x"], c["y"])
    dist = np.full(len(points), np.inf)
    for line in rec.centerlines:
        on = c["lane"] == line.lane_id
        dist[on] = np.minimum(dist[on], shapely.distance(points[on], line.line))
    assert set(np.unique(c["lane"])) <= {line.lane_id for line in rec.centerlines}
    assert dist.max() <= LANE_WIDTH_M / 2 + 1e-6


def test_lane_ids_count_from_the_left(runs: dict) -> None:
    _, rec = runs["ngsim-like"]
    c = _columns(rec)
    # Straight road along +y, left border x = 0: lane k's centre is at (k - 1/2) w.
    for line in rec.centerlines:
        if line.lane_id <= 6:
            np.testing.assert_allclose(line.points[:, 0], (line.lane_id - 0.5) * LANE_WIDTH_M)
    steady = c["lane"] <= 6
    centre = (c["lane"][steady] - 0.5) * LANE_WIDTH_M
    assert np.abs(c["x"][steady] - centre).max() <= LANE_WIDTH_M / 2 + 1e-6
    assert {line.lane_id for line in rec.centerlines} == set(range(1, 9))
    assert rec.reference_line is not None and rec.reference_line.lane_id == 3
    assert rec.reference_line.length == pytest.approx(640.0)


def _lateral(rec: Recording, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Signed offset (N,) to the left of the reference line."""
    assert rec.reference_line is not None
    ref = rec.reference_line.line
    points = shapely.points(x, y)
    s = shapely.line_locate_point(ref, points)
    foot = shapely.get_coordinates(shapely.line_interpolate_point(ref, s))
    ahead = shapely.get_coordinates(shapely.line_interpolate_point(ref, s + 0.5))
    t = (ahead - foot) / np.linalg.norm(ahead - foot, axis=1, keepdims=True)
    return t[:, 0] * (y - foot[:, 1]) - t[:, 1] * (x - foot[:, 0])


@pytest.mark.parametrize("scenario", ["ngsim-like", "merge", "curve"])
def test_lane_changes_are_continuous(runs: dict, scenario: str) -> None:
    result, rec = runs[scenario]
    info = json.loads(result.info_file.read_text())
    c = _columns(rec)
    ramps = [int(k) for k, role in info["scenario"]["lane_roles"].items() if "ramp" in role]
    road = ~np.isin(c["lane"], ramps)
    pair = (c["vehicle_id"][1:] == c["vehicle_id"][:-1]) & road[1:] & road[:-1]
    assert np.all(np.diff(c["frame"])[pair] == 1)
    lateral = _lateral(rec, c["x"], c["y"])
    step = np.abs(np.diff(lateral))[pair]
    changes = int(np.sum(np.diff(c["lane"])[pair] != 0))
    assert changes > 0, "no lane change in the run"
    assert step.max() < 0.5
    if scenario != "curve":  # parallel straight lanes: the bound is SUMO's lateral speed
        assert step.max() <= LANE_WIDTH_M / _config(scenario).lane_change_duration_s * 0.1 + 1e-6


def test_mandatory_lane_changes_at_the_lane_ends(runs: dict) -> None:
    """In the merge scenario the acceleration lane (4) and lane 3 end: nobody's track ends in
    them before the last frame, and nobody is found in lane 3 after the lane drop."""
    _, rec = runs["merge"]
    c = _columns(rec)
    last = np.r_[c["vehicle_id"][1:] != c["vehicle_id"][:-1], True]
    ends_early = last & (c["frame"] < c["frame"].max())
    assert not np.any(ends_early & np.isin(c["lane"], [3, 4]))
    assert c["y"][c["lane"] == 3].max() <= 650.0
    assert np.sum(np.diff(c["lane"])[~last[:-1]] == -1) > 0  # changes to the left happen


def test_same_seed_same_tracks_other_seed_other_tracks(
    runs: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _, first = runs["ngsim-like"]
    (again,) = read_sumo(simulate(_config("ngsim-like"), tmp_path / "a", progress=True).out)
    assert_same_table(again.tracks, first.tracks)  # NaN equals NaN (heading)
    assert "SUMO ngsim-like" in capsys.readouterr().err  # the progress bar
    (other,) = read_sumo(
        simulate(_config("ngsim-like", seed=2), tmp_path / "b", progress=False).out
    )
    unknown = ["heading"]  # NaN: never equal, so compare without it
    assert not other.tracks.drop_columns(unknown).equals(first.tracks.drop_columns(unknown))
    assert other.name == "sumo-ngsim-like-seed2"


@pytest.mark.parametrize(
    ("key", "value", "match"),
    [
        ("seconds", 0.0, "simulation.seconds"),
        ("truck_fraction", 1.5, "simulation.truck_fraction"),
        ("sigma", math.nan, "simulation.sigma"),
        ("seed", -1, "simulation.seed"),
        ("demand_veh_h_lane", 0.0, "no traffic"),
    ],
)
def test_bad_config_is_refused(tmp_path: Path, key: str, value: float, match: str) -> None:
    """Out of its range the section is refused when built; in range but without traffic, by
    simulate; either way before anything is written."""
    with pytest.raises(ConfigError, match=match):
        config = SimulationConfig(scenario="curve", **{key: value})  # type: ignore[arg-type]
        simulate(config, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()


def test_missing_sumo_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("sammp_ext.simulation.binaries.sumo_home", lambda: None)
    monkeypatch.setenv("PATH", "")
    with pytest.raises(SumoError, match=r"'netconvert' not found.*sammp-ext\[sumo\]"):
        find_binary("netconvert")


def test_failing_sumo_is_a_clear_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from sammp_ext.simulation import run

    arguments = run.sumo_arguments
    bad = ["--max-depart-delay", "x"]  # not a time: SUMO refuses it
    monkeypatch.setattr(run, "sumo_arguments", lambda *a: [*arguments(*a), *bad])
    with pytest.raises(SumoError, match=r"sumo failed .*exit 1.*sumo\.log"):
        simulate(_config("curve"), tmp_path, progress=False)
    assert not (tmp_path / "fcd.parquet").exists() and not (tmp_path / "simulation.json").exists()


def test_a_run_that_records_no_vehicle_counts_zero_rows(tmp_path: Path) -> None:
    """0.1 s without a warm-up: SUMO writes an FCD file without vehicle columns."""
    config = SimulationConfig(scenario="curve", seconds=0.1, warmup_s=0.0)
    result = simulate(config, tmp_path / "empty", progress=False)
    assert (result.rows, result.vehicles) == (0, 0)
    assert json.loads(result.info_file.read_text())["counts"] == {"rows": 0, "vehicles": 0}
