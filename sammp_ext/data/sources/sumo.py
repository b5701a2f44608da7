"""SUMO source adapter: a ``sammp-ext simulate`` output folder -> its ``Recording`` (one per
run of a set).

Reads ``simulation.json`` (the config and vehicle types), ``fcd.parquet`` (SUMO's FCD) and
``network.net.xml`` (lanes). Columns, all vectorised:

- ``frame`` = SUMO time / 0.1 s minus the warm-up's frames (0 = first recorded step);
- ``vehicle_id`` = 1, 2, ... in order of first appearance (ties by SUMO id), so that ids
  grow with time as NGSIM's and the id-based split of the scene protocol is a time split;
- ``x``, ``y`` = FCD x, y (the front bumper's centre, as NGSIM's Local_X/Y) in the network
  frame, which is the lanes' frame; plus the configured position noise;
- ``lane_id`` = the road lane id of the SUMO lane (``lanes.sumo_net``: 1 = leftmost);
- ``length``, ``width``, ``vehicle_class`` from the vehicle type.

``centerlines`` are the network's joined road lanes, ``reference_line`` the centerline of
the scenario's reference lane (a main lane spanning the road). A generated road
(``simulation.roads``: ``scenario.lane_tokens = "routes"`` in ``simulation.json``) has no
reference lane and no road axis: its centerlines are the routes through the network,
entry lane to exit lane through the junctions' internal lanes
(``lanes.sumo_net.sumo_route_centerlines``, the lanelet2 maps' lane tokens), and its
recording is named ``<road>/seed<seed>`` (``roundabout-3/seed7``): the road is its location,
as an INTERACTION location, which ``locations`` selects.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from lanes import Centerline
from lanes.errors import LaneFileError
from lanes.sumo_net import read_sumo_net, sumo_centerlines, sumo_route_centerlines
from sammp_ext.data.schema import Recording, make_tracks_table
from sammp_ext.data.sources._parse import decode_text
from sammp_ext.data.sources.noise import position_noise
from sammp_ext.data.sources.sumo_format import FCD_COLUMNS, INFO_FILE, INFO_FORMAT, SET_FORMAT
from sammp_ext.errors import DataError


def _key(info: dict[str, Any], path: Path, *keys: str) -> Any:
    value: Any = info
    for i, key in enumerate(keys):
        if not isinstance(value, dict) or key not in value:
            raise DataError(f"{path}: missing key {'.'.join(keys[: i + 1])!r}")
        value = value[key]
    return value


def _read_info(folder: Path) -> dict[str, Any]:
    path = folder / INFO_FILE
    if not path.is_file():
        raise DataError(
            f"{folder}: no {INFO_FILE}; expected a finished `sammp-ext simulate` output folder"
        )
    try:
        info = json.loads(decode_text(path, expected=f"the JSON file {INFO_FILE}"))
    except (OSError, json.JSONDecodeError) as exc:
        raise DataError(f"{path}: not readable JSON: {exc}") from exc
    if _key(info, path, "format") not in (INFO_FORMAT, SET_FORMAT):
        raise DataError(
            f"{path}: format {info['format']!r}, expected {INFO_FORMAT!r} or {SET_FORMAT!r}"
        )
    return cast(dict[str, Any], info)


def _codes(table: pa.Table, name: str) -> tuple[np.ndarray, list[str]]:
    """Dictionary codes (N,) and the distinct strings of a dictionary column."""
    column = table[name].combine_chunks()
    return column.indices.to_numpy(), column.dictionary.to_pylist()


def _read_fcd(path: Path) -> pa.Table:
    """The FCD columns; strings as one dictionary per column (cheap: parquet stores them so)."""
    strings = ["id", "type", "lane"]
    try:
        present = pq.read_schema(path).names
        missing = [c for c in FCD_COLUMNS if c not in present]
        if missing:
            raise DataError(f"{path}: no column {missing[0]!r}; expected {list(FCD_COLUMNS)}")
        table = pq.read_table(path, columns=list(FCD_COLUMNS), read_dictionary=strings)
    except (OSError, pa.ArrowInvalid) as exc:
        raise DataError(f"{path}: cannot read the FCD parquet file: {exc}") from exc
    # SUMO writes a step without vehicles (before the first one enters) as a row holding only
    # its time: no vehicle, not an empty value
    no_vehicle = pc.is_null(table["id"])
    for name in FCD_COLUMNS[2:]:  # x, y, type, lane
        no_vehicle = pc.and_(no_vehicle, pc.is_null(table[name]))
    if pc.any(no_vehicle).as_py():
        table = table.filter(pc.invert(no_vehicle))
    if table.num_rows == 0:
        raise DataError(f"{path}: no rows; expected vehicles after the warm-up")
    for name in FCD_COLUMNS:
        if table[name].null_count:
            row = int(np.flatnonzero(table[name].is_null().to_numpy(zero_copy_only=False))[0])
            raise DataError(f"{path}: row {row + 1}: column {name!r} is empty")
    return table.unify_dictionaries()


def _vehicle_ids(codes: np.ndarray, names: list[str], frame: np.ndarray) -> np.ndarray:
    """1, 2, ... by first frame then SUMO id, for each row (N,)."""
    first = np.full(len(names), np.iinfo(np.int64).max)
    np.minimum.at(first, codes, frame)
    order = np.lexsort((np.argsort(np.argsort(np.array(names, dtype=object))), first))
    rank = np.empty(len(names), dtype=np.int64)
    rank[order] = np.arange(1, len(names) + 1)
    return cast(np.ndarray, rank[codes])


def _lookup(
    codes: np.ndarray,
    names: list[str],
    table: dict[str, Any],
    path: Path,
    column: str,
    dtype: type | str,
) -> np.ndarray:
    """``table[name]`` for each row (N,), a DataError naming the first unknown value."""
    unknown = [n for n in names if n not in table]
    if unknown:
        raise DataError(
            f"{path}: column {column!r} has value {unknown[0]!r}, "
            f"expected one of {sorted(table)[:12]}"
        )
    return cast(np.ndarray, np.array([table[n] for n in names], dtype=dtype)[codes])


def read_sumo(path: str | Path, *, locations: Sequence[str] = ()) -> Iterator[Recording]:
    """The recordings of a ``simulate`` output folder: one ``Recording`` at 10 Hz, or for a
    set (road seeds, demand or bottleneck levels) one per run, in the set's order.
    ``locations``: only the runs of these generated roads (``run_locations``; empty: all),
    a name that no run has is a DataError.

    The folder's ``simulation.json`` is read and checked at the call; each run's files are
    read when its recording is asked for."""
    folder = Path(path)
    runs = run_infos(folder)
    if locations:
        roads = {road_of(info) for info in runs.values()}
        unknown = sorted(set(locations) - roads)
        if unknown:
            raise DataError(
                f"{folder}: no run of the road {unknown[0]!r}; the folder has "
                f"{', '.join(sorted(roads - {''})) or 'no generated road'}"
            )
        runs = {run: info for run, info in runs.items() if road_of(info) in locations}
    return _recordings(runs)


def run_infos(path: str | Path) -> dict[Path, dict[str, Any]]:
    """Each run folder of a ``simulate`` output folder (itself, or the runs of a set) -> its
    ``simulation.json``, read and checked."""
    folder = Path(path)
    info = _read_info(folder)
    if info["format"] == SET_FORMAT:
        out: dict[Path, dict[str, Any]] = {}
        for run in _key(info, folder / INFO_FILE, "runs"):
            out.update(run_infos(folder / str(run)))
        return out
    return {folder: info}


def road_of(info: dict[str, Any]) -> str:
    """The generated road a run's ``simulation.json`` names (its location), ``""`` for a
    fixed scenario."""
    scenario = info.get("scenario", {})
    return str(scenario["name"]) if scenario.get("lane_tokens") == "routes" else ""


def run_locations(path: str | Path) -> dict[Path, str]:
    """Each run folder of a ``simulate`` output folder -> its location (``road_of``)."""
    return {run: road_of(info) for run, info in run_infos(path).items()}


def _recordings(runs: dict[Path, dict[str, Any]]) -> Iterator[Recording]:
    for folder, info in runs.items():
        yield _read_run(folder, info)


def _read_run(folder: Path, info: dict[str, Any]) -> Recording:
    info_path = folder / INFO_FILE
    config = _key(info, info_path, "config")
    hz = float(_key(info, info_path, "hz"))
    fcd_path = folder / _key(info, info_path, "files", "fcd")
    net_path = folder / _key(info, info_path, "files", "net")
    try:
        net = read_sumo_net(net_path)
    except LaneFileError as exc:
        raise DataError(str(exc)) from exc
    fcd = _read_fcd(fcd_path)
    study_area = info.get("scenario", {}).get("study_area")
    if study_area is not None:  # as NGSIM, only the study area is recorded
        y_all = fcd["y"].to_numpy()
        fcd = fcd.filter(pa.array((y_all >= study_area[0]) & (y_all <= study_area[1])))
        if fcd.num_rows == 0:
            raise DataError(f"{fcd_path}: no rows in the study area y in {study_area}")

    warmup_frames = round(float(_key(info, info_path, "config", "warmup_s")) * hz)
    frame = np.round(fcd["time"].to_numpy() * hz).astype(np.int64) - warmup_frames
    id_codes, id_names = _codes(fcd, "id")
    vehicle_id = _vehicle_ids(id_codes, id_names, frame)
    lane_codes, lane_names = _codes(fcd, "lane")
    lane_id = _lookup(lane_codes, lane_names, net.lane_ids, fcd_path, "lane", np.int32)
    type_codes, type_names = _codes(fcd, "type")
    types = _key(info, info_path, "vehicle_types")
    length, width, cls = (
        _lookup(type_codes, type_names, {k: v[key] for k, v in types.items()}, fcd_path, "type", dt)
        for key, dt in (("length", np.float32), ("width", np.float32), ("vehicle_class", object))
    )
    x, y = fcd["x"].to_numpy(), fcd["y"].to_numpy()
    std = float(_key(info, info_path, "position_noise", "std_m"))
    if std > 0:
        # Drawn in (vehicle, frame) order, so the noise is a function of the tracks alone.
        order = np.lexsort((frame, vehicle_id))
        e = np.empty((len(order), 2))
        e[order] = position_noise(
            vehicle_id[order],
            2,
            std=std,
            dt=1.0 / hz,
            seed=int(_key(info, info_path, "position_noise", "seed")),
            correlation_s=float(_key(info, info_path, "position_noise", "correlation_s")),
        )
        x, y = x + e[:, 0], y + e[:, 1]
    road = road_of(info)  # a generated road: its name is the recording's location
    name = (
        f"{road}/seed{config['seed']}"
        if road
        else f"sumo-{config['scenario']}-seed{config['seed']}"
    )
    tracks = make_tracks_table(
        source=fcd_path,
        recording=name,
        vehicle_id=vehicle_id,
        frame=frame,
        hz=hz,
        x=x,
        y=y,
        lane_id=lane_id,
        length=length,
        width=width,
        vehicle_class=cls,
    )
    if road:
        return Recording(
            name=name,
            hz=hz,
            tracks=tracks,
            centerlines=tuple(sumo_route_centerlines(net)),
            reference_line=None,
            sources=(info_path, fcd_path, net_path),
        )
    centerlines = sumo_centerlines(net)
    return Recording(
        name=name,
        hz=hz,
        tracks=tracks,
        centerlines=tuple(centerlines),
        reference_line=_reference_line(
            centerlines, int(_key(info, info_path, "scenario", "reference_lane")), net_path
        ),
        sources=(info_path, fcd_path, net_path),
    )


def _reference_line(centerlines: list[Centerline], lane_id: int, net_path: Path) -> Centerline:
    """The longest centerline of the reference lane."""
    candidates = [c for c in centerlines if c.lane_id == lane_id]
    if not candidates:
        raise DataError(f"{net_path}: no centerline for the reference lane id {lane_id}")
    return max(candidates, key=lambda c: c.length)


READER = read_sumo  # the reader of this source kind (sammp_ext.data.sources.SOURCES)
