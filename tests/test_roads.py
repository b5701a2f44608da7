"""Generated roads (sammp_ext.simulation.roads): every family builds a valid network for a
range of seeds, its route tokens cover every vehicle's path, the drawn geometry stays in its
documented ranges, and a set of roads is one folder of recordings named by road."""

from __future__ import annotations

import itertools
import json
import math
import struct
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import shapely
from needs_sumo import skip_without_sumo

from lanes import nearest_centerline
from lanes.sumo_net import (
    SumoNet,
    read_sumo_net,
    sumo_drivable_area,
    sumo_route_centerlines,
    sumo_routes,
)
from sammp_ext.cli import main
from sammp_ext.config import SimulationConfig
from sammp_ext.data.sources.sumo import read_sumo, run_locations
from sammp_ext.errors import ConfigError, DataError
from sammp_ext.plots.roads import road_gallery
from sammp_ext.simulation.network import NET_FILE, build_network
from sammp_ext.simulation.roads import (
    RANGES,
    ROAD_FAMILIES,
    Choice,
    generate_road,
    road_family,
)
from sammp_ext.simulation.simulate import check_config, level_runs, simulate

skip_without_sumo()

SEEDS = range(6)


def _in_range(value: object, spec: tuple[float, float] | Choice) -> bool:
    if isinstance(spec, Choice):
        return value in spec.options
    low, high = spec
    return isinstance(value, float) and low - 0.01 <= value <= high + 0.01  # type: ignore[operator]


@pytest.mark.parametrize("family", ROAD_FAMILIES)
def test_drawn_parameters_lie_in_the_documented_ranges(family: str) -> None:
    for seed in range(40):
        road = generate_road(family, seed)
        drawn = {k: v for k, v in road.parameters.items() if k in RANGES[family]}
        assert drawn, road.parameters
        for name, value in drawn.items():
            assert _in_range(value, RANGES[family][name]), (family, seed, name, value)


def test_a_seed_gives_one_road_and_seeds_give_different_roads() -> None:
    for family in ROAD_FAMILIES:
        a, b = generate_road(family, 3), generate_road(family, 3)
        assert a == b
        assert generate_road(family, 4).edges != a.edges


def test_roads_cycle_the_families_by_seed() -> None:
    assert [road_family("roads", s) for s in range(8)] == [*ROAD_FAMILIES, *ROAD_FAMILIES]
    assert generate_road("roads", 6) == generate_road(ROAD_FAMILIES[2], 6)
    assert generate_road("roads", 6).name == "winding-road-6"


def test_roads_point_every_way() -> None:
    """No family runs along an axis: the first edge's heading over 40 seeds covers the
    circle (mean resultant length of the headings near 0, each quadrant visited)."""
    for family in ROAD_FAMILIES:
        headings = []
        for seed in range(40):
            shape = np.asarray(generate_road(family, seed).edges[0].shape)
            d = shape[-1] - shape[0]
            headings.append(math.atan2(d[1], d[0]))
        resultant = abs(np.mean(np.exp(1j * np.asarray(headings))))
        assert resultant < 0.35, (family, resultant)
        assert len({int((h + math.pi) // (math.pi / 2)) for h in headings}) == 4


def test_roundabout_arms_keep_their_minimum_gap() -> None:
    for seed in range(40):
        p = generate_road("roundabout", seed).parameters
        angles = np.sort(np.radians(p["arm_angles_deg"]))
        gaps = np.diff(np.concatenate([angles, angles[:1] + 2 * math.pi]))
        assert len(angles) == p["arms"]
        assert gaps.min() >= math.radians(p["min_arm_gap_deg"]) - 1e-3, (seed, gaps)


def test_winding_road_bends_have_their_drawn_radius() -> None:
    """The centre line's turning over each bend equals its drawn angle (sum of the vertex
    turns), and its curvature there is 1 / R (turn per arc length)."""
    road = generate_road("winding-road", 5)
    line = np.concatenate([np.asarray(e.shape) for e in road.edges])
    seg = np.diff(line, axis=0)
    seg = seg[np.hypot(*seg.T) > 1e-6]
    heading = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
    total = math.degrees(heading[-1] - heading[0])
    drawn = sum(b["deg"] for b in road.parameters["bend_list"])
    assert total == pytest.approx(drawn, abs=0.5)
    # curvature over 5 segments (a vertex's turn alone carries the millimetre rounding)
    window = 5
    turn = np.abs(heading[window:] - heading[:-window])
    length = np.convolve(np.hypot(*seg.T), np.ones(window), "valid")[1:]
    radii = sorted(b["radius_m"] for b in road.parameters["bend_list"])
    assert 1 / (turn / length).max() == pytest.approx(radii[0], rel=0.02)


def _reachable_edges(net: SumoNet, start: str) -> set[str]:
    by_edge: dict[str, list[str]] = {}
    for lane in net.lanes.values():
        by_edge.setdefault(lane.edge, []).append(lane.id)
    seen, todo = set(by_edge[start]), list(by_edge[start])
    while todo:
        lane = todo.pop()
        edge = net.lanes[lane].edge
        nxt = [*net.successors.get(lane, ()), *([] if net.lanes[lane].internal else by_edge[edge])]
        for k in nxt:
            if k not in seen:
                seen.add(k)
                todo.append(k)
    return {net.lanes[k].edge for k in seen}


@pytest.mark.parametrize("family", ROAD_FAMILIES)
def test_every_family_builds_a_valid_network_for_a_range_of_seeds(
    family: str, tmp_path: Path
) -> None:
    for seed in SEEDS:
        road = generate_road(family, seed)
        net_file = build_network(road, tmp_path / f"{seed}")
        net = read_sumo_net(net_file)
        root = ET.parse(net_file).getroot()
        edges = {e.get("id") for e in root.iter("edge") if e.get("function") != "internal"}
        assert edges == {e.id for e in road.edges}
        for e in road.edges:  # each edge has its drawn lanes
            assert sum(1 for lane in net.lanes.values() if lane.edge == e.id) == e.lanes
        junctions = {j.get("id"): j for j in root.iter("junction")}
        # every trip can be driven: its exit is reached from its entry along the lanes'
        # successors and lane changes (to any lane of the same edge: a merge's way on)
        for src, dst, _ in road.trips:
            assert dst in _reachable_edges(net, src), (family, seed, src, dst)
        if family == "roundabout":
            assert len(list(root.iter("roundabout"))) == 1
        if family == "intersection":
            kind = {"priority": "priority", "traffic_light": "traffic_light"}.get(
                road.parameters["control"], "allway_stop"
            )
            assert junctions["J"].get("type") == kind
            assert any(lane.internal for lane in net.lanes.values())


@pytest.fixture(scope="module")
def simulated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One short run of each family as a set of road seeds 0-3 (``roads``)."""
    out = tmp_path_factory.mktemp("roads") / "set"
    config = SimulationConfig(
        scenario="roads", road_seeds=(0, 1, 2, 3), seconds=90.0, warmup_s=30.0
    )
    simulate(config, out, progress=False)
    return out


def test_a_set_of_roads_is_one_folder_of_recordings_named_by_road(simulated: Path) -> None:
    info = json.loads((simulated / "simulation.json").read_text())
    assert info["runs"] == ["road-0", "road-1", "road-2", "road-3"]
    locations = run_locations(simulated)
    assert sorted(locations.values()) == sorted(generate_road("roads", s).name for s in range(4))
    recordings = list(read_sumo(simulated))
    assert [r.name.split("/")[0] for r in recordings] == [
        "roundabout-0", "intersection-1", "winding-road-2", "ramp-merge-3",
    ]  # fmt: skip
    assert [r.name.split("/")[1] for r in recordings] == ["seed0", "seed1", "seed2", "seed3"]
    assert all(r.reference_line is None for r in recordings)
    picked = list(read_sumo(simulated, locations=["winding-road-2"]))
    assert [r.name for r in picked] == ["winding-road-2/seed2"]
    with pytest.raises(DataError, match="no run of the road 'roundabout-9'"):
        read_sumo(simulated, locations=["roundabout-9"])


def test_route_tokens_cover_every_vehicle_path(simulated: Path) -> None:
    """Every recorded position lies within half a lane (plus the 0.3 m a lane change or a
    junction's corner leaves) of a route token, and on the network's drivable area."""
    for recording in read_sumo(simulated):
        xy = np.stack([recording.tracks["x"].to_numpy(), recording.tracks["y"].to_numpy()], 1)
        _, distance = nearest_centerline(xy, list(recording.centerlines))
        assert np.nanmax(distance) < 3.5 / 2 + 0.3, (recording.name, np.nanmax(distance))
        folder = next(f for f, road in run_locations(simulated).items()
                      if road == recording.name.split("/")[0])  # fmt: skip
        area = sumo_drivable_area(read_sumo_net(folder / NET_FILE))
        inside = shapely.contains_xy(area.buffer(0.3), xy[:, 0], xy[:, 1])
        assert inside.mean() == 1.0, (recording.name, inside.mean())


def test_route_tokens_are_the_route_lanes_joined(simulated: Path) -> None:
    """Each token is its route's lane shapes end to end: its length is their sum (less the
    repeated joint points, which add nothing), and it starts on an entry lane."""
    net = read_sumo_net(next(iter(run_locations(simulated))) / NET_FILE)
    routes, tokens = sumo_routes(net), sumo_route_centerlines(net)
    assert len(routes) == len(tokens)
    successors = {s for v in net.successors.values() for s in v}
    for route, token in zip(routes, tokens, strict=True):
        total = sum(float(np.hypot(*np.diff(net.lanes[k].shape, axis=0).T).sum()) for k in route)
        gaps = sum(
            float(np.hypot(*(net.lanes[b].shape[0] - net.lanes[a].shape[-1])))
            for a, b in itertools.pairwise(route)
        )
        assert token.length == pytest.approx(total + gaps, abs=1e-6)
        assert route[0] not in successors


def test_level_runs_of_road_seeds() -> None:
    config = SimulationConfig(scenario="roads", road_seeds=(5, 9), demand_levels=(1.0, 2.0))
    runs = level_runs(config)
    assert [name for name, _ in runs] == [
        "road-5-demand-1", "road-5-demand-2", "road-9-demand-1", "road-9-demand-2",
    ]  # fmt: skip
    assert [c.road_seed for _, c in runs] == [5, 5, 9, 9]
    assert [c.seed for _, c in runs] == [0, 1, 2, 3]
    assert runs[1][1].demand_veh_h_lane == 2 * config.demand_veh_h_lane


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"scenario": "us101", "road_seed": 3}, "fixed road"),
        ({"scenario": "merge", "road_seeds": (1, 2)}, "fixed road"),
        ({"scenario": "roads", "road_seeds": (1, 1)}, "distinct"),
    ],
)
def test_road_seeds_are_checked(overrides: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        check_config(SimulationConfig(**overrides))  # type: ignore[arg-type]


def test_generated_roads_take_the_calibrated_drivers() -> None:
    road, us101 = SimulationConfig(scenario="roundabout"), SimulationConfig(scenario="us101")
    for key in ("car_follow_model", "tau", "accel", "decel", "sigma", "lc_strategic"):
        assert getattr(road, key) == getattr(us101, key), key
    assert road.speed_factor_mean == SimulationConfig().speed_factor_mean  # urban limits


def test_drivable_area_of_a_straight_lane_is_its_rectangle(tmp_path: Path) -> None:
    """A 100 m lane 3.5 m wide (hand-written net): area 350 m^2, its bounds the rectangle."""
    path = tmp_path / "n.net.xml"
    path.write_text(
        '<net><edge id="a" from="S" to="E"><lane id="a_0" index="0" width="3.5" '
        'shape="0,0 100,0"/></edge></net>'
    )
    area = sumo_drivable_area(read_sumo_net(path))
    assert area.area == pytest.approx(350.0)
    assert area.bounds == pytest.approx((0.0, -1.75, 100.0, 1.75))


def test_the_on_ramp_joins_from_the_right_into_the_lane_that_drops(tmp_path: Path) -> None:
    """Right-hand traffic: the ramp starts right of the main road (negative cross product
    with its direction), and netconvert gives it the rightmost lane of the acceleration
    section (SUMO index 0), the lane that ends."""
    for seed in range(8):
        road = generate_road("ramp-merge", seed)
        main = np.asarray(road.edge("main_in").shape)
        ramp = np.asarray(road.edge("onramp").shape)
        direction = main[-1] - main[0]
        for point in ramp:
            offset = point - main[0]
            assert direction[0] * offset[1] - direction[1] * offset[0] < 0, (seed, point)
        net = read_sumo_net(build_network(road, tmp_path / str(seed)))
        reached = [
            k for r in sumo_routes(net) if r[0].startswith("onramp") for k in r
            if net.lanes[k].edge == "accel"
        ]  # fmt: skip
        assert reached == ["accel_0"], (seed, reached)
        assert not net.successors.get("accel_0"), seed  # the acceleration lane ends


def test_the_gallery_draws_each_road_of_a_set(simulated: Path, tmp_path: Path) -> None:
    out = tmp_path / "gallery.png"
    assert main(["plot", "roads", "--data", str(simulated), "--out", str(out)]) == 0
    width, height = struct.unpack(">II", out.read_bytes()[16:24])
    assert (width, height) == (1280, 320)  # 4 roads in one row of 4 panels, 3.2 in each
    fixed = tmp_path / "fixed"
    simulate(SimulationConfig(scenario="merge", seconds=5.0, warmup_s=0.0), fixed, progress=False)
    with pytest.raises(DataError, match="no generated road"):
        road_gallery(fixed, tmp_path / "none.png")


def test_docs_sumo_md_lists_every_drawn_parameter() -> None:
    text = (Path(__file__).resolve().parents[1] / "docs" / "sumo.md").read_text()
    for family, ranges in RANGES.items():
        for name in ranges:
            assert f"| `{family}` | `{name}` |" in text, (family, name)
