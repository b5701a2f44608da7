"""A gallery of generated roads: each simulated road's lanes and some of its traffic.

One panel per road of a ``simulate`` output folder (a set of ``road_seeds``): the lanes of
its network in grey, the junctions' internal lanes (the paths through a roundabout or an
intersection, which are lane tokens too) in orange, and the tracks of up to
``TRACKS_PER_ROAD`` vehicles (the first to enter) in thin colours; world frame, metres,
equal aspect; the title names the road and its drawn parameters.
"""

from __future__ import annotations

import math
from pathlib import Path

import pyarrow.compute as pc
import pyarrow.parquet as pq
from matplotlib.collections import LineCollection

from lanes.sumo_net import read_sumo_net
from sammp_ext.canvas import new_figure, save_png
from sammp_ext.data.sources.sumo import road_of, run_infos
from sammp_ext.data.sources.sumo_format import FCD_FILE
from sammp_ext.errors import DataError
from sammp_ext.simulation.network import NET_FILE

TRACKS_PER_ROAD = 40
_SHOWN = {  # parameters named in a panel's title, per family
    "roundabout": ("radius_m", "ring_lanes", "arms"),
    "intersection": ("arms", "control", "pocket"),
    "winding-road": ("lanes", "bends"),
    "ramp-merge": ("lanes", "accel_lane_m", "second_drop"),
}


def road_gallery(folder: str | Path, out: str | Path, *, columns: int = 4) -> Path:
    """Draw every generated road of the ``simulate`` output ``folder`` into the PNG ``out``;
    a DataError when the folder holds no generated road."""
    runs = {run: info for run, info in run_infos(folder).items() if road_of(info)}
    if not runs:
        raise DataError(
            f"{folder}: no generated road (simulate a road family, e.g. --scenario roads)"
        )
    rows = math.ceil(len(runs) / columns)
    fig = new_figure((3.2 * columns, 3.2 * rows))
    for k, (run, run_info) in enumerate(runs.items()):
        ax = fig.add_subplot(rows, columns, k + 1)
        net = read_sumo_net(run / NET_FILE)
        normal = [lane.shape for lane in net.lanes.values() if not lane.internal]
        internal = [lane.shape for lane in net.lanes.values() if lane.internal]
        ax.add_collection(LineCollection(normal, colors="0.55", linewidths=1.2))
        ax.add_collection(LineCollection(internal, colors="tab:orange", linewidths=0.8))
        fcd = pq.read_table(run / FCD_FILE, columns=["id", "x", "y"])
        fcd = fcd.filter(pc.invert(pc.is_null(fcd["id"])))
        ids = fcd["id"].to_numpy(zero_copy_only=False)
        first = list(dict.fromkeys(ids))[:TRACKS_PER_ROAD]
        x, y = fcd["x"].to_numpy(), fcd["y"].to_numpy()
        colors = [f"C{i % 10}" for i in range(len(first))]
        for vehicle, color in zip(first, colors, strict=True):
            sel = ids == vehicle
            ax.plot(x[sel], y[sel], color=color, linewidth=0.5, alpha=0.7)
        info = run_info["scenario"]
        shown = ", ".join(
            f"{name}={info['parameters'][name]}" for name in _SHOWN.get(info["family"], ())
        )
        ax.set_title(f"{road_of(run_info)}\n{shown}", fontsize=8)
        ax.set_aspect("equal")
        ax.autoscale_view()
        ax.tick_params(labelsize=6)
    fig.tight_layout()
    return save_png(fig, out)
