"""A scenario's network: plain-XML nodes, edges and connections, compiled by netconvert."""

from __future__ import annotations

import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

from lanes.sumo_net import LANE_ID_PARAM
from sammp_ext.io import atomic_path
from sammp_ext.simulation.binaries import SumoError, find_binary, sumo_env
from sammp_ext.simulation.roads import Road, road_plain_xml
from sammp_ext.simulation.scenarios import Scenario
from sammp_ext.simulation.xml_files import write_xml

NET_FILE = "network.net.xml"


def _fmt(v: float) -> str:
    return f"{v:.3f}"


def plain_xml(scenario: Scenario) -> dict[str, ET.Element]:
    """The ``nod``, ``edg`` and ``con`` plain-XML documents of the scenario."""
    nodes = ET.Element("nodes")
    for node_id, (x, y) in scenario.nodes.items():
        ET.SubElement(nodes, "node", id=node_id, x=_fmt(x), y=_fmt(y), type="priority")
    edges = ET.Element("edges")
    for e in scenario.edges:
        attrib = {
            "id": e.id,
            "from": e.start,
            "to": e.end,
            "numLanes": str(len(e.lanes)),
            "speed": _fmt(e.speed),
            "width": _fmt(scenario.lane_width_m),
            "spreadType": "right",
            "shape": " ".join(f"{_fmt(x)},{_fmt(y)}" for x, y in e.shape),
        }
        edge = ET.SubElement(edges, "edge", attrib)
        # SUMO indexes lanes from the right (0); road lane ids count from the left (1).
        for index, lane_id in enumerate(reversed(e.lanes)):
            lane = ET.SubElement(edge, "lane", index=str(index))
            ET.SubElement(lane, "param", key=LANE_ID_PARAM, value=str(lane_id))
    connections = ET.Element("connections")
    for link in scenario.links:
        src, dst = scenario.edge(link.src), scenario.edge(link.dst)
        for a, b in link.lanes:
            attrib = {
                "from": src.id,
                "to": dst.id,
                "fromLane": str(len(src.lanes) - 1 - src.lanes.index(a)),
                "toLane": str(len(dst.lanes) - 1 - dst.lanes.index(b)),
            }
            ET.SubElement(connections, "connection", attrib)
    return {"nod": nodes, "edg": edges, "con": connections}


def build_network(scenario: Scenario | Road, out: Path) -> Path:
    """Write ``out/network.{nod,edg,con}.xml`` and compile ``out/network.net.xml``; a
    generated road has no ``con`` file: netconvert makes its connections."""
    documents = road_plain_xml(scenario) if isinstance(scenario, Road) else plain_xml(scenario)
    files = {}
    for kind, root in documents.items():
        files[kind] = write_xml(root, out / f"network.{kind}.xml")
    connections = ["--connection-files", str(files["con"])] if "con" in files else []
    # a generated road's junctions: internal lanes of 20 points instead of 5, so that a path
    # through a roundabout or a turn is a smooth curve (a 5-point left turn has 27 degree kinks)
    detail = ["--junctions.internal-link-detail", "20"] if isinstance(scenario, Road) else []
    net = out / NET_FILE
    with atomic_path(net, suffix=".net.xml") as tmp:  # netconvert reads the format from it
        cmd = [
            str(find_binary("netconvert")),
            "--node-files", str(files["nod"]),
            "--edge-files", str(files["edg"]),
            *connections,
            *detail,
            "--output-file", str(tmp),
            "--offset.disable-normalization", "true",  # network frame = scenario frame
            "--no-turnarounds", "true",
        ]  # fmt: skip
        done = subprocess.run(cmd, capture_output=True, text=True, env=sumo_env(), check=False)
        if done.returncode != 0 or tmp.stat().st_size == 0:
            raise SumoError(
                f"netconvert failed for scenario {scenario.name!r} (exit {done.returncode}): "
                f"{(done.stderr or done.stdout)[-2000:]}"
            )
    return net
