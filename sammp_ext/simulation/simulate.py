"""``simulate``: a built-in scenario run in SUMO, into an output folder that ``read_sumo`` reads.

Output folder (see docs/sumo.md): ``network.{nod,edg,con}.xml`` (plain XML),
``network.net.xml`` (netconvert), ``routes.rou.xml``, ``fcd.parquet`` (SUMO's FCD, after
the warm-up), ``statistics.xml`` and ``sumo.log`` (SUMO's), and ``simulation.json``, written
last: the config, the SUMO version, the scenario's lane roles, vehicle types and counts.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import pyarrow.compute as pc
import pyarrow.parquet as pq

from sammp_ext.config import GENERATED_SCENARIOS, SimulationConfig, without_added_defaults
from sammp_ext.data.sources.noise import NOISE_CORRELATION_S
from sammp_ext.data.sources.sumo_format import FCD_FILE, INFO_FILE, INFO_FORMAT, SET_FORMAT
from sammp_ext.errors import ConfigError
from sammp_ext.io import atomic_write_text, check_folder_path
from sammp_ext.progress import progress_bar
from sammp_ext.simulation.binaries import sumo_version
from sammp_ext.simulation.demand import ROUTES_FILE, VEHICLE_TYPES, write_routes
from sammp_ext.simulation.network import NET_FILE, build_network
from sammp_ext.simulation.roads import LANE_WIDTH_M, Road, generate_road
from sammp_ext.simulation.run import (
    STEP_S,
    read_statistics,
    run_sumo,
    sumo_arguments,
)
from sammp_ext.simulation.scenarios import SCENARIOS, Scenario


@dataclass(frozen=True)
class SimulationResult:
    """What ``simulate`` wrote: the folder, its main files and counts."""

    out: Path
    net_file: Path
    fcd_file: Path
    info_file: Path
    rows: int  # FCD rows (vehicle x frame) after the warm-up
    vehicles: int  # distinct vehicles in the FCD
    sumo_version: str
    sumo_s: float  # wall time of the SUMO run(s) [s]
    runs: tuple[Path, ...] = ()  # a set of demand levels: each run's folder (net/fcd: the first)

    def summary(self) -> str:
        runs = f" in {len(self.runs)} runs" if self.runs else ""
        return (
            f"SUMO {self.sumo_version}: {self.rows:,} rows, {self.vehicles:,} vehicles{runs} "
            f"in {self.sumo_s:.1f} s, written to {self.out}/"
        )


def simulation_is_current(config: SimulationConfig, out: Path) -> bool:
    """True when ``out`` holds a finished run of exactly this config (same seed included)."""
    info = Path(out) / INFO_FILE
    try:
        recorded = json.loads(info.read_text())
    except (OSError, ValueError):
        return False
    if recorded.get("config") != _as_dict(config):
        return False
    if is_set(config):
        return all(
            simulation_is_current(level_config, Path(out) / name)
            for name, level_config in level_runs(config)
        )
    return all((Path(out) / name).is_file() for name in (NET_FILE, FCD_FILE))


def _as_dict(config: SimulationConfig) -> dict[str, Any]:
    """The config as JSON stores it (tuples as lists); a key added later (``added``) only
    when it is not at its default, so that the runs written before it stay current."""
    return cast(dict[str, Any], json.loads(json.dumps(without_added_defaults(config))))


def is_set(config: SimulationConfig) -> bool:
    """The config asks for several runs (road seeds, demand or bottleneck levels)."""
    return bool(config.road_seeds or config.demand_levels or config.bottleneck_levels)


def level_runs(config: SimulationConfig) -> list[tuple[str, SimulationConfig]]:
    """The runs of a set: (subfolder, config of that run), one per road seed x demand level
    x bottleneck level (roads, and a grid of traffic states from free flow to jam). A demand
    level scales both demands, a bottleneck level the bottleneck's speed limit; run k uses
    seed ``seed + k``, so the runs are independent draws."""
    roads = config.road_seeds or (config.road_seed,)
    demands = config.demand_levels or (1.0,)
    bottlenecks = config.bottleneck_levels or (1.0,)
    runs = []
    grid = itertools.product(roads, demands, bottlenecks)
    for k, (road, level, bottleneck) in enumerate(grid):
        parts = [f"road-{road}"] if config.road_seeds else []
        if config.demand_levels or not parts:
            parts.append(f"demand-{level:g}")
        if config.bottleneck_levels:
            parts.append(f"bottleneck-{bottleneck:g}")
        run = dataclasses.replace(
            config,
            demand_veh_h_lane=config.demand_veh_h_lane * level,
            ramp_demand_veh_h=config.ramp_demand_veh_h * level,
            bottleneck_speed_m_s=config.bottleneck_speed_m_s * bottleneck,
            seed=config.seed + k,
            road_seed=road,
            road_seeds=(),
            demand_levels=(),
            bottleneck_levels=(),
        )
        runs.append(("-".join(parts), run))
    return runs


def check_config(config: SimulationConfig) -> Scenario | Road:
    """The config's road (a fixed scenario or the generated road of ``road_seed``);
    ConfigError for values SUMO would refuse or silently misread."""
    generated = config.scenario in GENERATED_SCENARIOS
    if config.scenario not in SCENARIOS and not generated:
        names = [*SCENARIOS, *GENERATED_SCENARIOS]
        raise ConfigError(
            f"simulation.scenario: expected one of {', '.join(names)}, got {config.scenario!r}"
        )
    if not generated and (config.road_seeds or config.road_seed):
        raise ConfigError(
            f"simulation.road_seed / road_seeds: scenario {config.scenario!r} is a fixed road; "
            f"expected them for a generated one ({', '.join(GENERATED_SCENARIOS)})"
        )
    if config.lc_sigma > 0 and config.lateral_resolution_m == 0:
        raise ConfigError(
            f"simulation.lc_sigma = {config.lc_sigma:g}: lateral imperfection needs the sublane "
            "model; expected simulation.lateral_resolution_m > 0 (or lc_sigma = 0)"
        )
    if len(set(config.road_seeds)) < len(config.road_seeds):
        raise ConfigError(
            f"simulation.road_seeds: expected distinct seeds, got {config.road_seeds!r}"
        )
    scenario: Scenario | Road = (
        generate_road(config.scenario, config.road_seed)
        if generated
        else SCENARIOS[config.scenario]()
    )
    checks: list[tuple[str, bool, str]] = [
        ("seconds", config.seconds >= STEP_S, f">= {STEP_S}"),
        ("warmup_s", config.warmup_s >= 0, ">= 0"),
        ("seed", 0 <= config.seed < 2**31, "in [0, 2^31)"),
        ("demand_veh_h_lane", config.demand_veh_h_lane >= 0, ">= 0"),
        ("ramp_demand_veh_h", config.ramp_demand_veh_h >= 0, ">= 0"),
        ("truck_fraction", 0 <= config.truck_fraction <= 1, "in [0, 1]"),
        ("speed_factor_dev", config.speed_factor_dev >= 0, ">= 0"),
        ("sigma", 0 <= config.sigma <= 1, "in [0, 1]"),
        ("speed_factor_mean", 0.2 <= config.speed_factor_mean <= 2, "in [0.2, 2]"),
        ("tau", config.tau > 0, "> 0"),
        ("accel", config.accel > 0, "> 0"),
        ("decel", config.decel > 0, "> 0"),
        ("bottleneck_speed_m_s", config.bottleneck_speed_m_s >= 0, ">= 0"),
        ("lane_change_duration_s", config.lane_change_duration_s >= 0, ">= 0"),
        ("lc_strategic", config.lc_strategic >= 0, ">= 0"),
        ("lc_cooperative", 0 <= config.lc_cooperative <= 1, "in [0, 1]"),
        ("lc_speed_gain", config.lc_speed_gain >= 0, ">= 0"),
        ("position_noise_m", config.position_noise_m >= 0, ">= 0"),
    ]
    for key, ok, expected in checks:
        if not ok or not math.isfinite(float(getattr(config, key))):
            raise ConfigError(
                f"simulation.{key}: expected a finite value {expected}, "
                f"got {getattr(config, key)!r}"
            )
    for key in ("demand_levels", "bottleneck_levels"):
        levels = getattr(config, key)
        if any(not (math.isfinite(v) and v > 0) for v in levels) or len(set(levels)) < len(levels):
            raise ConfigError(
                f"simulation.{key}: expected distinct finite values > 0, got {levels!r}"
            )
    if config.bottleneck_levels and config.bottleneck_speed_m_s <= 0:
        raise ConfigError(
            "simulation.bottleneck_levels: multiply simulation.bottleneck_speed_m_s, which is "
            f"0 (no bottleneck); expected a bottleneck speed > 0 with levels "
            f"{config.bottleneck_levels!r}"
        )
    if config.bottleneck_speed_m_s > 0:
        if scenario.bottleneck_edge is None:
            raise ConfigError(
                f"simulation.bottleneck_speed_m_s / bottleneck_levels: scenario "
                f"{config.scenario!r} has no bottleneck; expected 0 and []"
            )
        edges = tuple(
            dataclasses.replace(e, speed=config.bottleneck_speed_m_s)
            if e.id == scenario.bottleneck_edge
            else e
            for e in scenario.edges
        )
        scenario = dataclasses.replace(scenario, edges=edges)
    if config.demand_veh_h_lane == 0 and (config.ramp_demand_veh_h == 0 or not scenario.has_ramp):
        raise ConfigError(
            "simulation.demand_veh_h_lane: no traffic (the main-road demand is 0 and the "
            f"scenario {config.scenario!r} gets no ramp demand); expected a demand > 0"
        )
    return scenario


def simulate(config: SimulationConfig, out: Path, *, progress: bool = True) -> SimulationResult:
    """Build the scenario's network and demand, run SUMO, write ``out`` (created if needed).

    ``config`` holds what its scenario's name gives for every key it was not given
    (``sammp_ext.config.SCENARIO_DEFAULTS``: ``us101`` is the calibrated study area at its
    grid of traffic states), however it was built.

    With ``demand_levels`` and/or ``bottleneck_levels``, one run per level into
    ``out/demand-<level>[-bottleneck-<speed>]/`` (``level_runs``) and a ``simulation.json``
    listing them: one folder that ``read_sumo`` reads as one recording per run, from free
    flow to jam. Deterministic: the same config (seed
    included) gives the same ``fcd.parquet`` files.
    """
    check_config(config)
    out = check_folder_path(out, "the simulation's output folder")
    out.mkdir(parents=True, exist_ok=True)
    (out / INFO_FILE).unlink(missing_ok=True)  # a folder without it is not a finished run
    if not is_set(config):
        return _simulate_one(config, out, progress=progress)
    results = []
    for name, level_config in progress_bar(
        level_runs(config), desc="demand levels", unit="run", disable=not progress, leave=False
    ):
        if simulation_is_current(level_config, out / name):  # a killed set resumes
            results.append(_finished(level_config, out / name))
        else:
            results.append(_simulate_one(level_config, out / name, progress=progress))
    info = {
        "format": SET_FORMAT,
        "config": _as_dict(config),
        "runs": [r.out.name for r in results],
    }
    atomic_write_text(out / INFO_FILE, json.dumps(info, indent=2) + "\n")
    first = results[0]
    return SimulationResult(
        out=out,
        net_file=first.net_file,
        fcd_file=first.fcd_file,
        info_file=out / INFO_FILE,
        rows=sum(r.rows for r in results),
        vehicles=sum(r.vehicles for r in results),
        sumo_version=first.sumo_version,
        sumo_s=sum(r.sumo_s for r in results),
        runs=tuple(r.out for r in results),
    )


def _finished(config: SimulationConfig, out: Path) -> SimulationResult:
    """The result of a run already in ``out`` (``simulation_is_current``)."""
    info = json.loads((out / INFO_FILE).read_text())
    return SimulationResult(
        out=out,
        net_file=out / NET_FILE,
        fcd_file=out / FCD_FILE,
        info_file=out / INFO_FILE,
        rows=int(info["counts"]["rows"]),
        vehicles=int(info["counts"]["vehicles"]),
        sumo_version=str(info["sumo_version"]),
        sumo_s=float(info["sumo_s"]),
    )


def _simulate_one(config: SimulationConfig, out: Path, *, progress: bool) -> SimulationResult:
    scenario = check_config(config)
    out.mkdir(parents=True, exist_ok=True)
    (out / INFO_FILE).unlink(missing_ok=True)
    version = sumo_version()
    net = build_network(scenario, out)
    routes = write_routes(scenario, config, out)
    if isinstance(scenario, Road):
        about: dict[str, Any] = {
            "name": scenario.name,
            "family": scenario.family,
            "road_seed": scenario.seed,
            "parameters": scenario.parameters,
            "lane_tokens": "routes",
            "lane_width_m": LANE_WIDTH_M,
            "study_area": None,
            "reference_lane": None,
            "lane_roles": {},
        }
    else:
        about = {
            "name": scenario.name,
            "lane_tokens": "road lanes",
            "lane_width_m": scenario.lane_width_m,
            "study_area": None if scenario.study_area is None else list(scenario.study_area),
            "reference_lane": scenario.reference_lane,
            "lane_roles": {str(k): v for k, v in sorted(scenario.lane_roles.items())},
        }
    start = time.perf_counter()
    fcd = run_sumo(net, routes, config, out, progress=progress)
    sumo_s = time.perf_counter() - start
    rows, vehicles = 0, 0  # SUMO writes no id column when no vehicle was recorded
    if "id" in pq.read_schema(fcd).names:
        ids = pq.read_table(fcd, columns=["id"])["id"]
        rows, vehicles = len(ids), int(pc.count_distinct(ids).as_py())
    info: dict[str, Any] = {
        "format": INFO_FORMAT,
        "config": _as_dict(config),
        "sumo_version": version,
        "hz": round(1 / STEP_S),
        "files": {"net": NET_FILE, "routes": ROUTES_FILE, "fcd": FCD_FILE},
        "scenario": about,
        "vehicle_types": {
            vt.id: {"vehicle_class": vt.vehicle_class, "length": vt.length, "width": vt.width}
            for vt in VEHICLE_TYPES
        },
        "position_noise": {
            "std_m": config.position_noise_m,
            "correlation_s": NOISE_CORRELATION_S,
            "seed": config.seed,
        },
        "counts": {"rows": rows, "vehicles": vehicles},
        "sumo_statistics": read_statistics(out),
        "sumo_arguments": sumo_arguments(net.name, routes.name, FCD_FILE, config),
        "sumo_s": round(sumo_s, 3),
    }
    atomic_write_text(out / INFO_FILE, json.dumps(info, indent=2) + "\n")
    return SimulationResult(
        out=out,
        net_file=net,
        fcd_file=fcd,
        info_file=out / INFO_FILE,
        rows=rows,
        vehicles=vehicles,
        sumo_version=version,
        sumo_s=sumo_s,
    )
