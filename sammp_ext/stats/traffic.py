"""Traffic statistics of recordings: the distributions and rates that characterise traffic.

``traffic_stats(recordings)`` computes, over every recording's tracks (``TRACKS_SCHEMA``,
metres, seconds), the samples of eight distributions and five scalars (``TrafficStats``).
Everything is vectorised numpy over rows (one Python iteration per recording, none per
vehicle or frame).

Frames and coordinates
    "Along the road" is ``s`` and "lateral" is ``lat``: without a reference line (NGSIM's
    local frame, straight SUMO roads) ``s = y`` and ``lat = x``; with one (SUMO) they are the
    arc length on it and the signed offset from it, positive to the right of the direction
    of travel (``sammp_ext.data.scenes.road_coordinates``).

Thinning (``thin = k``)
    Before anything else, one vehicle in ``k`` of each recording is kept: ``round(V / k)``
    (at least 1) of its ``V`` vehicles drawn uniformly without replacement by a generator
    seeded with ``(seed, crc32(recording name))`` (deterministic, independent of the other
    recordings). The shared real NGSIM US-101 subset kept about one vehicle in 15, so a
    simulation compared with it is thinned the same way (``thin=15``).

Derivatives (``speed``, ``acceleration``, ``jerk``, ``lateral_speed``)
    On each vehicle's gap-free runs of consecutive frames (``dt = 1 / hz``). Positions are
    noisy (NGSIM), so ``x``, ``y`` and ``lat`` are first smoothed by a centred moving
    average of ``2 * h + 1`` frames, ``h = round(smooth_s * hz / 2)`` (``smooth_s = 1.0``
    s: 11 frames at 10 Hz; ``smooth_s = 0``: no smoothing), then differentiated by central
    differences over one frame on each side: speed = ``|(dx/dt, dy/dt)|`` of the smoothed
    world positions, lateral speed = d(lat)/dt (signed, > 0 to the right). With
    ``smooth_derivatives`` (default) speed and acceleration pass through the same moving
    average again before they are differentiated: acceleration = d(MA(speed))/dt
    (longitudinal, along the path), jerk = d(MA(acceleration))/dt. Each difference
    multiplies high-frequency noise by up to ``1 / dt``; white position noise of 5 cm at 10
    Hz leaves a noise of std 0.045 m/s in speed, 0.062 m/s² in acceleration and 0.094 m/s³
    in jerk, against 0.32 m/s² and 2.8 m/s³ when only positions are smoothed
    (``smooth_derivatives=False``: acceleration = d(speed)/dt, jerk = d(acceleration)/dt).
    A value is given only where its whole stencil lies in the run: speed needs ``h + 1``
    frames on each side, acceleration ``2h + 2`` and jerk ``3h + 3`` (``h + 2`` and ``h +
    3`` without ``smooth_derivatives``); the ends of each run give no sample. A centred
    moving average keeps a linear function as it is and shifts a quadratic by a constant,
    and central differences are exact on both, so constant speed and constant
    acceleration are recovered exactly.

Lanes (``lane_source``)
    ``"data"``: the table's ``lane_id`` (every row must have one); ``"bands"``: lateral
    bands of ``lane_width_m`` counted from the recording's smallest ``lat`` (band 1 is
    ``[min lat, min lat + lane_width_m)``, as ``lanes.assign.lateral_bands`` and the scene
    protocol's ``bands``), computed on the whole recording before thinning; ``"auto"``:
    ``data`` when no row's lane id is missing, else ``bands``. ``band_origin`` moves band
    1's left border: ``"min"`` (default) the smallest ``lat``; ``"fit"`` puts the band
    centres at the circular mean of ``lat`` modulo ``lane_width_m`` (where vehicles drive:
    borders fall between the lanes even when the smallest ``lat`` is a lane centre, as on
    noise-free SUMO tracks); a number [m] gives it. Bands only match the real lanes when
    ``lane_width_m`` is their width (US-101: 3.5 m, left border 0.45 m; "fit" finds 0.47).

Headways (``space_headway``, ``time_headway``)
    The leader of a row is the nearest vehicle ahead (strictly larger ``s``) in the same
    lane at the same frame of the same recording (rows sorted by frame, lane and ``s``;
    the leader is the next row). Space headway = leader's ``s`` - own ``s`` on the raw
    positions (front bumper to front bumper, as NGSIM's ``Space_Headway``); time headway =
    space headway / own speed, where the own speed is known and > ``min_speed_ms`` (0.5
    m/s). Rows without a leader give no sample.

Lane changes (``lane_changes_per_vehicle_km``)
    A vehicle's track is cut into maximal runs of rows with one lane id; runs shorter
    than ``round(lane_change_persist_s * hz)`` rows (1 s) are noise (bands flicker near a
    border) and ignored. One lane change is counted between two consecutive remaining runs
    of a vehicle whose lane ids differ (a move of two lanes at once counts once; going to
    a lane and back within less than 1 s counts nothing). The rate divides the changes by
    the vehicle-kilometres: per vehicle ``|s_last - s_first|`` (its distance along the
    road, the sum of ``|ds|`` for forward motion without the position noise), summed, in
    km.

``share_below_5_ms``
    The share of the rows with a speed whose speed is < ``low_speed_ms`` (5 m/s).

Scenes (``vehicles_per_scene``, ``scene_speed_variance``)
    Every ``scene_interval_s`` (1 s: frames that are multiples of ``round(hz)``), every
    vehicle present is the centre of a scene: the vehicles of that frame with ``|s - s_c|
    < scene_range_m`` (30 m: the 60 m segment of the Deo & Trivedi protocol) in its lane
    and the ``adjacent_lanes`` (1) lanes on each side, itself included. vehicles per scene
    = their number; scene speed variance = the population variance (ddof 0) of the speeds
    of those of them with a known speed, where there are at least 2.

Scalars: ``rows`` and ``vehicles`` (after thinning), ``vehicle_km`` as above.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
import pyarrow.compute as pc

from sammp_ext.data.scenes import block_sort
from sammp_ext.data.schema import Recording
from sammp_ext.data.thinning import thinned_rows
from sammp_ext.errors import ConfigError, DataError

DISTRIBUTIONS: tuple[str, ...] = (
    "speed",
    "acceleration",
    "jerk",
    "lateral_speed",
    "time_headway",
    "space_headway",
    "vehicles_per_scene",
    "scene_speed_variance",
)
SCALARS: tuple[str, ...] = (
    "lane_changes_per_vehicle_km",
    "share_below_5_ms",
    "rows",
    "vehicles",
    "vehicle_km",
)
UNITS: dict[str, str] = {
    "speed": "m/s",
    "acceleration": "m/s²",
    "jerk": "m/s³",
    "lateral_speed": "m/s",
    "time_headway": "s",
    "space_headway": "m",
    "vehicles_per_scene": "vehicles",
    "scene_speed_variance": "m²/s²",
    "lane_changes_per_vehicle_km": "1/km",
    "share_below_5_ms": "",
    "rows": "",
    "vehicles": "",
    "vehicle_km": "km",
}
LANE_SOURCES: tuple[str, ...] = ("auto", "data", "bands")
BAND_ORIGINS: tuple[str, ...] = ("min", "fit")
TIME_SPACE_POINTS = 100_000  # points kept for the time-space diagram


@dataclass(frozen=True, eq=False)
class TimeSpace:
    """Rows of one recording for a time-space diagram: time ``t`` [s], along-road ``s``
    [m], ``speed`` [m/s] and ``lane`` (each (P,)), rows with a speed only, subsampled to at
    most ``TIME_SPACE_POINTS``."""

    recording: str
    t: np.ndarray
    s: np.ndarray
    speed: np.ndarray
    lane: np.ndarray


@dataclass(frozen=True, eq=False)
class TrafficStats:
    """The traffic statistics of a set of recordings (see the module doc for definitions).

    ``distributions``: name -> (n,) float64 samples, keys ``DISTRIBUTIONS``; ``scalars``:
    name -> float, keys ``SCALARS``; ``params``: the parameters they were computed with;
    ``time_space``: rows of the largest recording for the figure (not compared).
    """

    name: str
    distributions: dict[str, np.ndarray]
    scalars: dict[str, float]
    params: dict[str, Any] = field(default_factory=dict)
    time_space: TimeSpace | None = field(default=None, repr=False)

    def percentiles(self, name: str, q: Sequence[float] = (10, 50, 90)) -> tuple[float, ...]:
        """Percentiles ``q`` (0-100, linear interpolation) of distribution ``name``; NaN
        for an empty one."""
        if name not in self.distributions:
            raise KeyError(f"{name!r}: not a distribution; expected one of {DISTRIBUTIONS}")
        values = self.distributions[name]
        if len(values) == 0:
            return tuple(float("nan") for _ in q)
        return tuple(float(v) for v in np.percentile(values, list(q)))


def traffic_stats(
    recordings: Sequence[Recording],
    *,
    lane_source: str = "auto",
    lane_width_m: float = 3.7,
    thin: int = 1,
    seed: int = 0,
    name: str = "",
    band_origin: float | str = "min",
    smooth_s: float = 1.0,
    smooth_derivatives: bool = True,
    lane_change_persist_s: float = 1.0,
    scene_interval_s: float = 1.0,
    scene_range_m: float = 30.0,
    adjacent_lanes: int = 1,
    min_speed_ms: float = 0.5,
    low_speed_ms: float = 5.0,
) -> TrafficStats:
    """The traffic statistics of ``recordings`` (definitions and parameters: module doc).

    ``ConfigError`` on a bad parameter; ``DataError`` when there is no row at all, or with
    ``lane_source="data"`` on a recording with missing lane ids.
    """
    if lane_source not in LANE_SOURCES:
        raise ConfigError(f"lane_source {lane_source!r}: expected one of {', '.join(LANE_SOURCES)}")
    if not (isinstance(thin, int | np.integer) and thin >= 1):
        raise ConfigError(f"thin {thin!r}: expected an integer >= 1 (keep one vehicle in thin)")
    positive = {"lane_width_m": lane_width_m, "scene_interval_s": scene_interval_s}
    positive["scene_range_m"] = scene_range_m
    for key, value in positive.items():
        if not (np.isfinite(value) and value > 0):
            raise ConfigError(f"{key} {value!r}: expected a number > 0")
    for key, value in {
        "smooth_s": smooth_s,
        "lane_change_persist_s": lane_change_persist_s,
        "min_speed_ms": min_speed_ms,
        "low_speed_ms": low_speed_ms,
    }.items():
        if not (np.isfinite(value) and value >= 0):
            raise ConfigError(f"{key} {value!r}: expected a number >= 0")
    if isinstance(band_origin, str) and band_origin not in BAND_ORIGINS:
        raise ConfigError(
            f"band_origin {band_origin!r}: expected {' or '.join(BAND_ORIGINS)} or a number [m]"
        )
    if not isinstance(band_origin, str) and not np.isfinite(band_origin):
        raise ConfigError(f"band_origin {band_origin!r}: expected a finite number [m]")
    if adjacent_lanes < 0:
        raise ConfigError(f"adjacent_lanes {adjacent_lanes!r}: expected an integer >= 0")
    params: dict[str, Any] = {
        "lane_source": lane_source,
        "lane_width_m": float(lane_width_m),
        "band_origin": band_origin if isinstance(band_origin, str) else float(band_origin),
        "thin": int(thin),
        "seed": int(seed),
        "smooth_s": float(smooth_s),
        "smooth_derivatives": bool(smooth_derivatives),
        "lane_change_persist_s": float(lane_change_persist_s),
        "scene_interval_s": float(scene_interval_s),
        "scene_range_m": float(scene_range_m),
        "adjacent_lanes": int(adjacent_lanes),
        "min_speed_ms": float(min_speed_ms),
        "low_speed_ms": float(low_speed_ms),
    }
    parts: dict[str, list[np.ndarray]] = {k: [] for k in DISTRIBUTIONS}
    totals = dict.fromkeys(("rows", "vehicles", "meters", "changes", "with_speed", "slow"), 0.0)
    lane_methods: dict[str, str] = {}
    time_space: TimeSpace | None = None
    largest = -1
    for recording in recordings:
        if recording.num_rows == 0:
            continue
        result = _recording_stats(recording, params)
        for k in DISTRIBUTIONS:
            parts[k].append(result.samples[k])
        for k in totals:
            totals[k] += result.totals[k]
        lane_methods[recording.name] = result.lane_method
        if result.totals["rows"] > largest:
            largest = int(result.totals["rows"])
            time_space = result.time_space
    if totals["rows"] == 0:
        raise DataError(
            f"traffic_stats{f' ({name})' if name else ''}: the recordings hold no rows; "
            "expected tracks with at least one row"
        )
    km = totals["meters"] / 1000.0
    scalars = {
        "lane_changes_per_vehicle_km": totals["changes"] / km if km > 0 else float("nan"),
        "share_below_5_ms": (
            totals["slow"] / totals["with_speed"] if totals["with_speed"] else float("nan")
        ),
        "rows": float(totals["rows"]),
        "vehicles": float(totals["vehicles"]),
        "vehicle_km": float(km),
    }
    params["lane_methods"] = lane_methods
    distributions = {
        k: np.concatenate(v).astype(np.float64) if v else np.zeros(0) for k, v in parts.items()
    }
    return TrafficStats(name, distributions, scalars, params, time_space)


@dataclass
class _RecordingResult:
    samples: dict[str, np.ndarray]
    totals: dict[str, float]
    lane_method: str
    time_space: TimeSpace | None


def _sorted_columns(recording: Recording) -> dict[str, np.ndarray]:
    """vehicle_id, frame, x, y (and the row order) sorted by (vehicle_id, frame)."""
    tracks = recording.tracks
    vid = np.asarray(tracks["vehicle_id"].to_numpy(), dtype=np.int64)
    frm = np.asarray(tracks["frame"].to_numpy(), dtype=np.int64)
    dv, df = np.diff(vid), np.diff(frm)
    order: np.ndarray | None = None
    if not np.all((dv > 0) | ((dv == 0) & (df > 0))):
        order = np.lexsort((frm, vid))
        vid, frm = vid[order], frm[order]
        if np.any((np.diff(vid) == 0) & (np.diff(frm) == 0)):
            i = int(np.flatnonzero((np.diff(vid) == 0) & (np.diff(frm) == 0))[0])
            raise DataError(
                f"recording {recording.name!r}: vehicle {int(vid[i])} has two rows at frame "
                f"{int(frm[i])}; expected one row per (vehicle_id, frame)"
            )
    x = np.asarray(tracks["x"].to_numpy(), dtype=np.float64)
    y = np.asarray(tracks["y"].to_numpy(), dtype=np.float64)
    columns = {"vid": vid, "frame": frm, "x": x, "y": y}
    if order is not None:
        columns["x"], columns["y"] = x[order], y[order]
        columns["order"] = order
    return columns


def band_origin_of(lat: np.ndarray, width: float, origin: float | str = "min") -> float:
    """The left border ``x0`` of band 1 for lateral positions ``lat`` (N,): ``"min"`` the
    smallest; ``"fit"`` band centres at the circular mean of ``lat`` modulo ``width`` (where
    the vehicles drive), band 1 the one holding the smallest; a number: that value."""
    if not isinstance(origin, str):
        return float(origin)
    low = float(lat.min())
    if origin == "min":
        return low
    angle = (2.0 * np.pi / width) * lat
    centre = width / (2.0 * np.pi) * float(np.arctan2(np.sin(angle).sum(), np.cos(angle).sum()))
    border = centre - width / 2.0
    return cast(float, border + np.floor((low - border) / width) * width)


def _lanes(
    recording: Recording,
    method: str,
    lat: np.ndarray,
    width: float,
    origin: float | str,
    order: np.ndarray | None,
) -> tuple[np.ndarray, str]:
    """(N,) int64 lane of every row (in sorted order) and the method used."""
    column = recording.tracks["lane_id"]
    nulls = column.null_count
    if method == "auto":
        method = "data" if nulls == 0 else "bands"
    if method == "data":
        if nulls:
            missing = pc.is_null(column).to_numpy(zero_copy_only=False)
            row = int(np.flatnonzero(missing)[0])
            raise DataError(
                f"recording {recording.name!r}: {nulls} of {len(column)} rows have no "
                f"'lane_id' (the first: row {row}); expected a lane id on every row with "
                "lane_source='data' (use 'bands' or 'auto')"
            )
        lane = np.asarray(column.to_numpy(), dtype=np.int64)
        return (lane if order is None else lane[order]), method
    x0 = band_origin_of(lat, width, origin)
    return np.floor((lat - x0) / width).astype(np.int64) + 1, method


def _moving_average(values: np.ndarray, half: int) -> np.ndarray:
    """Centred moving average over ``2 * half + 1`` rows (edge rows padded: only rows with
    ``half`` rows of their run on each side are meaningful)."""
    if half == 0:
        return values
    n = len(values)
    padded = np.pad(values, half, mode="edge")
    total = padded[:n].copy()
    for k in range(1, 2 * half + 1):
        total += padded[k : k + n]
    return total / (2 * half + 1)


def _central(values: np.ndarray, dt: float) -> np.ndarray:
    """Central difference ``(v[i+1] - v[i-1]) / (2 dt)``; NaN on the first and last row."""
    out = np.empty_like(values)
    out[1:-1] = (values[2:] - values[:-2]) / (2.0 * dt)
    out[[0, -1]] = np.nan
    return out


def _recording_stats(recording: Recording, params: dict[str, Any]) -> _RecordingResult:
    hz = float(recording.hz)
    dt = 1.0 / hz
    cols = _sorted_columns(recording)
    vid, frame, x, y = cols["vid"], cols["frame"], cols["x"], cols["y"]
    order = cols.get("order")
    if recording.reference_line is None:
        s, lat = y, x
    else:
        s, left = recording.reference_line.project(np.column_stack([x, y]))
        lat = -left
        if not (np.isfinite(s).all() and np.isfinite(lat).all()):
            raise DataError(
                f"recording {recording.name!r}: positions could not be projected on its "
                "reference line; expected finite road coordinates"
            )
    lane, lane_method = _lanes(
        recording,
        params["lane_source"],
        lat,
        params["lane_width_m"],
        params["band_origin"],
        order,
    )
    keep = thinned_rows(vid, params["thin"], params["seed"], recording.name)
    if keep is not None:
        vid, frame, x, y, s, lat, lane = (a[keep] for a in (vid, frame, x, y, s, lat, lane))
    n = len(vid)

    # Gap-free runs and each row's distance to the nearer end of its run.
    new_vehicle = np.ones(n, dtype=bool)
    new_vehicle[1:] = vid[1:] != vid[:-1]
    new_run = new_vehicle.copy()
    new_run[1:] |= np.diff(frame) != 1
    run_start = np.flatnonzero(new_run)
    run_end = np.append(run_start[1:], n) - 1
    run = np.cumsum(new_run) - 1
    index = np.arange(n)
    margin = np.minimum(index - run_start[run], run_end[run] - index)

    # Derivatives of the smoothed positions (speed and acceleration smoothed again).
    half = round(params["smooth_s"] * hz / 2.0)
    again = half if params["smooth_derivatives"] else 0
    xs = _moving_average(x, half)
    ys = _moving_average(y, half)
    lats = xs if lat is x else _moving_average(lat, half)
    with np.errstate(invalid="ignore"):
        speed = np.hypot(_central(xs, dt), _central(ys, dt))
        lateral_speed = _central(lats, dt)
        acceleration = _central(_moving_average(speed, again), dt)
        jerk = _central(_moving_average(acceleration, again), dt)
    has_speed = margin >= half + 1
    speed[~has_speed] = np.nan
    samples = {
        "speed": speed[has_speed],
        "acceleration": acceleration[margin >= half + again + 2],
        "jerk": jerk[margin >= half + 2 * again + 3],
        "lateral_speed": lateral_speed[has_speed],
    }

    # Leaders: the next row in (frame, lane, s) order, if in the same (frame, lane) block.
    by_block = block_sort(frame, lane, s, 0, 0.0)[0]
    cur, nxt = by_block[:-1], by_block[1:]
    gap = s[nxt] - s[cur]
    led = (frame[nxt] == frame[cur]) & (lane[nxt] == lane[cur]) & (gap > 0)
    gap, follower = gap[led], cur[led]
    own = speed[follower]
    with np.errstate(invalid="ignore"):
        moving = own > params["min_speed_ms"]
    samples["space_headway"] = gap
    samples["time_headway"] = gap[moving] / own[moving]

    # Lane changes between consecutive persistent same-lane runs of a vehicle.
    new_segment = new_vehicle.copy()
    new_segment[1:] |= lane[1:] != lane[:-1]
    seg = np.flatnonzero(new_segment)
    seg_len = np.diff(np.append(seg, n))
    persist = max(1, round(params["lane_change_persist_s"] * hz))
    stable = seg[seg_len >= persist]
    sv, sl = vid[stable], lane[stable]
    changes = int(np.count_nonzero((sv[1:] == sv[:-1]) & (sl[1:] != sl[:-1])))
    firsts = np.flatnonzero(new_vehicle)
    lasts = np.append(firsts[1:], n) - 1
    meters = float(np.abs(s[lasts] - s[firsts]).sum())

    samples.update(_scenes(frame, lane, s, speed, hz, params))
    totals = {
        "rows": float(n),
        "vehicles": float(len(firsts)),
        "meters": meters,
        "changes": float(changes),
        "with_speed": float(np.count_nonzero(has_speed)),
        "slow": float(np.count_nonzero(speed[has_speed] < params["low_speed_ms"])),
    }
    shown = np.flatnonzero(has_speed)
    stride = max(1, -(-len(shown) // TIME_SPACE_POINTS))
    shown = shown[::stride]
    time_space = TimeSpace(recording.name, frame[shown] * dt, s[shown], speed[shown], lane[shown])
    return _RecordingResult(samples, totals, lane_method, time_space)


def _scenes(
    frame: np.ndarray,
    lane: np.ndarray,
    s: np.ndarray,
    speed: np.ndarray,
    hz: float,
    params: dict[str, Any],
) -> dict[str, np.ndarray]:
    """vehicles_per_scene and scene_speed_variance samples (module doc), by binary searches
    in rows sorted by (frame, lane, s) and prefix sums of the speeds."""
    step = max(1, round(params["scene_interval_s"] * hz))
    rows = np.flatnonzero(frame % step == 0)
    if len(rows) == 0:
        return {"vehicles_per_scene": np.zeros(0), "scene_speed_variance": np.zeros(0)}
    adjacent = int(params["adjacent_lanes"])
    reach = float(params["scene_range_m"])
    order, keys, width = block_sort(frame[rows], lane[rows], s[rows], adjacent, reach)
    v = speed[rows][order]
    known = np.isfinite(v)
    centred = np.where(known, v - (v[known].mean() if known.any() else 0.0), 0.0)
    prefix = [
        np.concatenate([[0.0], np.cumsum(a, dtype=np.float64)])
        for a in (known.astype(np.float64), centred, centred * centred)
    ]
    count = np.zeros(len(rows), dtype=np.int64)
    sums = [np.zeros(len(rows)) for _ in prefix]
    for delta in range(-adjacent, adjacent + 1):
        centre = keys + delta * width
        lo = np.searchsorted(keys, centre - reach, side="right")
        hi = np.searchsorted(keys, centre + reach, side="left")
        count += hi - lo
        for acc, p in zip(sums, prefix, strict=True):
            acc += p[hi] - p[lo]
    k, s1, s2 = sums
    enough = k >= 2
    mean = s1[enough] / k[enough]
    variance = np.maximum(s2[enough] / k[enough] - mean * mean, 0.0)
    return {"vehicles_per_scene": count.astype(np.float64), "scene_speed_variance": variance}
