"""The traffic: vehicle types (car and truck, heterogeneous drivers) and Poisson inflows.

Each lane of each entry gets its own flow with exponential headways (``period="exp(r)"``),
so arrivals are random but fixed by SUMO's seed. A vehicle draws its type from the
``traffic`` distribution and its route from its entry's route distribution.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from sammp_ext.config import SimulationConfig
from sammp_ext.simulation.roads import Road, road_flows
from sammp_ext.simulation.scenarios import Scenario
from sammp_ext.simulation.xml_files import write_xml

ROUTES_FILE = "routes.rou.xml"


@dataclass(frozen=True)
class VehicleType:
    """A SUMO vType; ``vehicle_class`` is the tracks table's class."""

    id: str
    vehicle_class: str
    sumo_class: str
    length: float  # [m]
    width: float  # [m]
    max_speed: float  # [m/s]
    accel: float  # [m/s^2]
    decel: float  # [m/s^2]
    min_gap: float  # standstill gap [m]


VEHICLE_TYPES = (
    VehicleType("car", "car", "passenger", 4.8, 1.8, 45.0, 2.6, 4.5, 2.5),
    VehicleType("truck", "truck", "truck", 12.0, 2.55, 25.0, 1.1, 4.0, 3.0),
)


def _g(v: float) -> str:
    return f"{v:.6g}"


def _driver_options(config: SimulationConfig) -> dict[str, str]:
    """The vType attributes of the options left out at their defaults, so that a config
    without them writes the routes it always wrote: the action step and, with the sublane
    model, its lateral imperfection."""
    options = {}
    if config.action_step_s > 0:
        options["actionStepLength"] = _g(config.action_step_s)
    if config.lateral_resolution_m > 0 and config.lc_sigma > 0:
        options["lcSigma"] = _g(config.lc_sigma)
    return options


def routes_xml(scenario: Scenario | Road, config: SimulationConfig) -> ET.Element:
    """The ``routes`` document for the scenario's entries, from time 0 to the end (a
    generated road: its origin-destination flows, ``roads.road_flows``)."""
    root = ET.Element("routes")
    dist = ET.SubElement(root, "vTypeDistribution", id="traffic")
    share = {"car": 1.0 - config.truck_fraction, "truck": config.truck_fraction}
    mean = _g(config.speed_factor_mean)
    speed_factor = (
        f"normc({mean},{_g(config.speed_factor_dev)},0.2,2)"
        if config.speed_factor_dev > 0
        else mean
    )
    for vt in VEHICLE_TYPES:
        car = vt.id == "car"
        ET.SubElement(
            dist,
            "vType",
            id=vt.id,
            vClass=vt.sumo_class,
            length=_g(vt.length),
            width=_g(vt.width),
            maxSpeed=_g(vt.max_speed),
            accel=_g(config.accel if car else vt.accel),
            decel=_g(config.decel if car else vt.decel),
            minGap=_g(vt.min_gap),
            carFollowModel=config.car_follow_model,
            sigma=_g(config.sigma),
            tau=_g(config.tau),
            speedFactor=speed_factor,
            laneChangeModel="SL2015" if config.lateral_resolution_m > 0 else "LC2013",
            lcStrategic=_g(config.lc_strategic),
            lcCooperative=_g(config.lc_cooperative),
            lcSpeedGain=_g(config.lc_speed_gain),
            probability=_g(share[vt.id]),
            attrib=_driver_options(config),
        )
    end = config.warmup_s + config.seconds
    if isinstance(scenario, Road):
        root.extend(road_flows(scenario, config, end))
        return root
    for entry in scenario.entries:
        routes = ET.SubElement(root, "routeDistribution", id=f"from_{entry.edge}")
        for k, (edges, probability) in enumerate(entry.routes):
            ET.SubElement(
                routes,
                "route",
                id=f"{entry.edge}.{k}",
                edges=" ".join(edges),
                probability=_g(probability),
            )
    flows = []
    for entry in scenario.entries:
        lanes = len(scenario.edge(entry.edge).lanes)
        veh_h = config.demand_veh_h_lane if entry.main else config.ramp_demand_veh_h / lanes
        if veh_h <= 0:
            continue
        for index in range(lanes):
            flows.append(
                ET.Element(
                    "flow",
                    id=f"{entry.edge}.{index}",
                    type="traffic",
                    route=f"from_{entry.edge}",
                    begin="0",
                    end=_g(end),
                    period=f"exp({_g(veh_h / 3600.0)})",
                    departLane=str(index),
                    departSpeed="max",
                )
            )
    root.extend(flows)
    return root


def write_routes(scenario: Scenario | Road, config: SimulationConfig, out: Path) -> Path:
    """Write ``out/routes.rou.xml`` (atomically) and return its path."""
    return write_xml(routes_xml(scenario, config), out / ROUTES_FILE)
