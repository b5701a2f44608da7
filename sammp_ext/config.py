"""Configuration: TOML files read with the standard library into frozen dataclasses.

One dataclass per section (``[data]``, ``[scenes]``, ``[lanes]``, ``[simulation]``,
``[model]``, ``[train]``, ``[evaluation]``). An unknown section or key, a wrong type or a
missing required value is a ``ConfigError`` naming the file, the key and what was expected.
``--set section.key=value`` overrides any key (the value is read as a TOML literal, or as
a bare string). A file may start with ``include = "other.toml"`` (relative to it): the other
file's values apply beneath its own, e.g. a calibrated ``[simulation]`` shared by configs.
Every output folder gets the fully resolved config (``write_config``).

A key's range and roles stand beside it, as the field's metadata (``key(default, range=...,
roles=...)``); the tables the checks read are derived from them (``RANGES``, ``keys_with``,
``MOVED_KEYS``). ``docs/config.md`` is generated from these dataclasses
(``config_reference``), so the field comments below are the documentation: keep them one
line each.
"""

from __future__ import annotations

import dataclasses
import functools
import io
import math
import tokenize
import tomllib
import types
import typing
import warnings
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar

from sammp_ext.errors import ConfigError
from sammp_ext.io import atomic_write_text

# The registries of names, spelled once: a source kind is the module
# sammp_ext.data.sources.<kind with - as _> (its READER), a scenario the function of that name
# in sammp_ext.simulation.scenarios; the command line's choices follow these.
SourceKind = Literal["sumo", "ngsim", "deo-mat", "tracks", "interaction"]
FixedScenario = Literal["ngsim-like", "merge", "curve", "us101"]  # simulation/scenarios.py
RoadFamily = Literal["roundabout", "intersection", "winding-road", "ramp-merge"]  # roads.py
# the fixed roads, the generated families, and "roads": the families in turn by road seed
ScenarioName = Literal[FixedScenario, RoadFamily, "roads"]
GENERATED_SCENARIOS: tuple[ScenarioName, ...] = (*typing.get_args(RoadFamily), "roads")

Frame = Literal["world", "ego_heading"]  # model.frame (sammp_ext.models.frame)


@dataclass(frozen=True)
class Range:
    """The range a numeric key must lie in: ``text`` as docs/config.md shows it."""

    text: str
    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False

    def holds(self, value: float) -> bool:
        if isinstance(value, float) and not math.isfinite(value):
            return False
        above = value > self.low if self.low_open else value >= self.low
        below = value < self.high if self.high_open else value <= self.high
        return above and below


def at_least(low: float) -> Range:
    return Range(f">= {low:g}", low=low)


def above(low: float) -> Range:
    return Range(f"> {low:g}", low=low, low_open=True)


def between(low: float, high: float, *, low_open: bool = False, high_open: bool = False) -> Range:
    text = f"in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
    return Range(text, low, high, low_open, high_open)


POSITIVE, NON_NEGATIVE, AT_LEAST_ONE = above(0), at_least(0), at_least(1)
FINITE = Range("finite")  # every float key without a range of its own

# What a key is to the checks between a config, a checkpoint and a cache:
# - architecture: [model] keys that change what the weights compute; fine-tuning (train.init)
#   between two values is refused, and so is resuming;
# - implementation: [model] keys that choose how the same function is computed (any value
#   loads any checkpoint); a resumed or fine-tuned run may change them;
# - init_free: [model] keys a fine-tuned run may set apart from its init (they change
#   neither the parameters' shapes nor what the weights compute); resuming keeps them;
# - resumable: keys a resumed run may change (they do not alter the weights it reaches);
# - protocol: [scenes] keys that fix the model's inputs and outputs: a trained model and the
#   cache it forecasts on must agree on them (sammp_ext.runs.agreement).
# Every [model] key has exactly one of architecture, implementation and init_free.
Role = Literal["architecture", "implementation", "init_free", "resumable", "protocol"]
ROLE_NAMES: dict[Role, str] = {
    "architecture": "architecture",
    "implementation": "implementation",
    "init_free": "free in fine-tuning",
    "resumable": "resumable",
    "protocol": "protocol",
}  # as docs/config.md shows them
_MODEL_ROLES: frozenset[Role] = frozenset({"architecture", "implementation", "init_free"})
_T = TypeVar("_T")


def key(
    default: _T,
    *,
    range: Range | None = None,
    roles: Iterable[Role] = (),
    moved_from: str | None = None,
    added: bool = False,
) -> _T:
    """A config field with its default, the ``range`` its numbers must lie in, its ``roles``
    and ``moved_from``: the section it was read from before (the old place is still read,
    with a DeprecationWarning). ``added``: a key added after caches (a [scenes] or [lanes]
    key) or simulations (a [simulation] key) were made without it, whose default does what
    they hold; at its default it stays out of what they are compared by
    (``without_added_defaults``: the cache fingerprint, a run's ``simulation.json``), so that
    they stay valid."""
    metadata = {
        "range": range, "roles": frozenset(roles), "moved_from": moved_from, "added": added,
    }  # fmt: skip
    return field(default=default, metadata=metadata)


def without_added_defaults(section: Any) -> dict[str, Any]:
    """The keys of a config section (a dataclass of ``key`` fields) and their values: every
    key, but an ``added`` key at its default."""
    return {
        f.name: getattr(section, f.name)
        for f in dataclasses.fields(section)
        if not (f.metadata.get("added") and getattr(section, f.name) == f.default)
    }


def cache_protocol(section: ScenesConfig | LanesConfig) -> dict[str, Any]:
    """The keys of a [scenes] or [lanes] section that a cache depends on, as plain values:
    every key, but an ``added`` key at its default."""
    return without_added_defaults(section)


def _range_of(f: dataclasses.Field[Any]) -> Range | None:
    found: Range | None = f.metadata.get("range")
    return found


def roles_of(f: dataclasses.Field[Any]) -> frozenset[Role]:
    """The roles of a config field (empty for a key without any)."""
    found: frozenset[Role] = f.metadata.get("roles", frozenset())
    return found


class _Checked:
    """A config section whose numeric keys are checked against their ranges when it is built
    (a float key without a range must still be finite)."""

    def __post_init__(self) -> None:
        section = next(name for name, cls in SECTIONS.items() if cls is type(self))
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            values = value if isinstance(value, tuple) else (value,)
            numbers = [v for v in values if isinstance(v, int | float) and not isinstance(v, bool)]
            found = _range_of(f)
            if found is None and any(isinstance(v, float) for v in numbers):
                found = FINITE
            for v in numbers:
                if found is not None and not found.holds(v):
                    raise ConfigError(
                        f"{section}.{f.name}: expected a value {found.text}, got {value!r}"
                    )


@dataclass(frozen=True)
class DataConfig(_Checked):
    """Where the raw data comes from and where its cache goes."""

    source: SourceKind  # the source adapter (required)
    raw: str = ""  # raw input: a file or folder (sumo: a `simulate` output folder)
    cache: str = "cache/default"  # cache folder written by `prepare`
    hz: float = key(10.0, range=POSITIVE)  # frame rate of a generic tracks file [Hz]
    units: Literal["m", "ft"] = "m"  # units of a generic tracks file
    lanes_dir: str = ""  # NGSIM: folder with the CAD centerlines101.txt / centerlines80.txt
    maps_dir: str = ""  # interaction: lanelet2 maps folder (default: maps/ beside the tracks)
    locations: tuple[str, ...] = ()  # interaction: location folders; sumo: roads (empty: all)
    max_speed_m_s: float = key(
        70.0, range=POSITIVE
    )  # prepare warns of one-second speeds above this (--strict: stop)
    max_accel_m_s2: float = key(15.0, range=POSITIVE)  # ... and of accelerations above this [m/s^2]


@dataclass(frozen=True)
class ScenesConfig(_Checked):
    """The scene protocol of Deo & Trivedi (CS-LSTM), in metres."""

    rate_hz: float = key(
        5.0, range=POSITIVE, roles={"protocol"}
    )  # rate of the scene tracks after resampling by frame number [Hz]
    history: int = key(
        16, range=AT_LEAST_ONE, roles={"protocol"}
    )  # history points, the current one included (3 s at 5 Hz)
    future: int = key(
        25, range=AT_LEAST_ONE, roles={"protocol"}
    )  # future points (5 s at 5 Hz); a shorter future is masked
    neighbour_range_m: float = key(
        27.432, range=POSITIVE
    )  # |along-road distance| < this (90 ft, the 13x3 grid)
    adjacent_lanes: int = key(
        1, range=NON_NEGATIVE
    )  # lanes on each side of the ego's lane that belong to its scene
    sample_stride: int = key(
        1, range=AT_LEAST_ONE
    )  # one ego sample every this many source frames (Deo: 1)
    split_train: float = key(
        0.7, range=between(0, 1, low_open=True)
    )  # vehicle ids <= round(split_train * max id) are train
    split_val: float = key(
        0.8, range=between(0, 1, low_open=True)
    )  # ... <= round(split_val * max id) validation, the rest test
    deo_compat: bool = False  # drop neighbours of another split / short history, as Deo's code
    max_vehicles: int = key(
        40, range=AT_LEAST_ONE
    )  # cap on vehicles per scene (the nearest are kept)
    keep_one_in: int = key(
        1, range=AT_LEAST_ONE
    )  # keep one vehicle in this many per recording (match a sampled set)
    neighbours: Literal["grid", "radius"] = key(
        "grid", added=True
    )  # grid: lanes and range (NGSIM); radius: any road
    neighbour_radius_m: float = key(
        30.0, range=POSITIVE, added=True
    )  # radius: every vehicle closer than this to the ego at t0 [m]
    split: Literal["ids", "files"] = key(
        "ids", added=True
    )  # by vehicle id, or by file (the source's own split)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.split_val < self.split_train:
            raise ConfigError(
                f"scenes.split_val: expected a value >= scenes.split_train = {self.split_train}, "
                f"got {self.split_val}"
            )


@dataclass(frozen=True)
class LanesConfig(_Checked):
    """Lane ids when the data has none, and the lane windows given to the lane variant."""

    assign: Literal["auto", "data", "centerlines", "bands"] = "auto"  # how lane ids are found
    lane_width_m: float = key(
        3.7, range=POSITIVE
    )  # width of the lateral bands when lanes come from bands
    estimate_centerlines: bool = False  # recordings without lanes get centerlines from tracks
    behind_m: float = key(
        30.0, range=NON_NEGATIVE
    )  # lane window starts this far behind the ego along the lane
    ahead_m: float = key(70.0, range=POSITIVE)  # ... and ends this far ahead
    points: int = key(20, range=at_least(2))  # points per lane window (P)
    max_distance_m: float = key(
        12.0, range=POSITIVE
    )  # lanes farther than this from the ego are left out
    max_lanes: int = key(8, range=AT_LEAST_ONE)  # cap on lanes per scene (the nearest are kept)
    tokens: Literal["routes", "lanelets"] = key(
        "routes", added=True
    )  # lanelet2 maps: routes, or single lanelets
    distinct_m: float = key(
        0.0, range=NON_NEGATIVE, added=True
    )  # a window within this of a nearer one at every point is dropped (0 = keep all) [m]


# What a scenario's name gives besides its road (the function of that name in
# sammp_ext.simulation.scenarios): its drivers, demand and traffic-state grid, as the
# [simulation] values they are. A SimulationConfig of that scenario takes them for every key it
# is not given (by a config file or one it includes, --set, a command-line flag or a keyword),
# and SimulationConfig's defaults for the rest; a name without an entry is its road with those
# defaults (SUMO's generic drivers, uncalibrated). docs/sumo.md, "What a scenario name gives".
# us101: the calibration of configs/calibrated/us101.toml at the grid of 3 demand x 3
# bottleneck levels of configs/us101_traffic.toml (tests/test_scenario_definitions.py holds
# them equal).
SCENARIO_DEFAULTS: dict[ScenarioName, dict[str, Any]] = {
    "us101": {
        "warmup_s": 240.0,
        "demand_veh_h_lane": 2141.8549,
        "ramp_demand_veh_h": 1194.3809,
        "truck_fraction": 0.08,
        "speed_factor_dev": 0.2864,
        "speed_factor_mean": 0.8635,
        "car_follow_model": "IDM",
        "sigma": 0.1237,
        "tau": 1.023,
        "accel": 1.7269,
        "decel": 5.2058,
        "bottleneck_speed_m_s": 18.0677,
        "lane_change_duration_s": 5.7951,
        "lc_strategic": 3.4151,
        "lc_cooperative": 0.8421,
        "lc_speed_gain": 0.2636,
        "position_noise_m": 0.0646,
        "demand_levels": (0.6, 1.0, 1.3),
        "bottleneck_levels": (1.0, 0.6, 0.4),
    },
}
# The generated roads (sammp_ext.simulation.roads) take the us101 calibration's drivers where
# they fit (car following and lane changing: the same cars, other roads), SUMO's default
# speed factors (urban limits, not a congested freeway's) and an urban demand per entry lane.
_CALIBRATED_DRIVERS = (
    "car_follow_model", "sigma", "tau", "accel", "decel", "lane_change_duration_s",
    "lc_strategic", "lc_cooperative", "lc_speed_gain", "position_noise_m", "truck_fraction",
)  # fmt: skip
_ROAD_DEFAULTS: dict[str, Any] = {
    **{k: SCENARIO_DEFAULTS["us101"][k] for k in _CALIBRATED_DRIVERS},
    "warmup_s": 60.0,
    "demand_veh_h_lane": 300.0,
    "ramp_demand_veh_h": 500.0,
}
SCENARIO_DEFAULTS.update({name: _ROAD_DEFAULTS for name in GENERATED_SCENARIOS})
_C = TypeVar("_C")


def _scenario_defaults(cls: type[_C]) -> type[_C]:
    """``cls`` (SimulationConfig) built with its scenario's ``SCENARIO_DEFAULTS`` beneath the
    keys it is given, however it is built. ``dataclasses.replace`` passes every key, so a copy
    keeps its values."""
    init: Any = cls.__init__
    fields = dataclasses.fields(cls)  # type: ignore[arg-type]
    names = tuple(f.name for f in fields)
    default = next(f.default for f in fields if f.name == "scenario")

    @functools.wraps(init)
    def __init__(self: Any, *args: Any, **given: Any) -> None:
        if len(args) > len(names):
            raise TypeError(f"{cls.__name__}() takes {len(names)} arguments, got {len(args)}")
        for name, value in zip(names, args, strict=False):  # positional, as the dataclass's
            if name in given:
                raise TypeError(f"{cls.__name__}() got multiple values for {name!r}")
            given[name] = value
        named = SCENARIO_DEFAULTS.get(given.get("scenario", default), {})
        init(self, **{**named, **given})

    setattr(cls, "__init__", __init__)  # noqa: B010 (mypy refuses assigning a method)
    return cls


@_scenario_defaults
@dataclass(frozen=True)
class SimulationConfig(_Checked):
    """A SUMO scenario: `sammp-ext simulate` and `make demo` read this section."""

    scenario: ScenarioName = field(
        default="ngsim-like"
    )  # a fixed road, or a generated family (docs/sumo.md); us101 gives its calibration
    seconds: float = key(600.0, range=POSITIVE)  # simulated time after warm-up [s]
    warmup_s: float = key(60.0, range=NON_NEGATIVE)  # time simulated before recording starts [s]
    seed: int = key(
        0, range=NON_NEGATIVE
    )  # SUMO's random seed; the output is deterministic for a seed
    demand_veh_h_lane: float = key(1200.0, range=NON_NEGATIVE)  # inflow per main-road lane [veh/h]
    ramp_demand_veh_h: float = key(400.0, range=NON_NEGATIVE)  # inflow of the on-ramp [veh/h]
    truck_fraction: float = key(0.08, range=between(0, 1))  # share of trucks in the demand
    speed_factor_dev: float = key(
        0.1, range=NON_NEGATIVE
    )  # driver heterogeneity: std of the desired-speed factor
    speed_factor_mean: float = key(
        1.0, range=POSITIVE
    )  # mean desired speed as a share of the speed limit
    car_follow_model: Literal["Krauss", "IDM", "EIDM"] = "Krauss"  # SUMO car-following model
    sigma: float = key(
        0.5, range=between(0, 1)
    )  # driver imperfection in [0, 1] (Krauss: random braking; IDM: noise)
    tau: float = key(1.0, range=POSITIVE)  # desired time headway [s] (SUMO's tau)
    accel: float = key(2.6, range=POSITIVE)  # cars' maximum acceleration [m/s^2] (trucks keep 1.1)
    decel: float = key(
        4.5, range=POSITIVE
    )  # cars' comfortable deceleration [m/s^2] (trucks keep 4.0)
    bottleneck_speed_m_s: float = key(
        0.0, range=NON_NEGATIVE
    )  # us101: speed limit downstream of the area (0 = none)
    demand_levels: tuple[float, ...] = key(
        (), range=POSITIVE
    )  # demand multipliers, one SUMO run each (docs/sumo.md)
    bottleneck_levels: tuple[float, ...] = key(
        (), range=POSITIVE
    )  # bottleneck speed multipliers, x demand_levels
    lane_change_duration_s: float = key(
        3.0, range=POSITIVE
    )  # duration of a lane change (continuous lateral motion)
    lc_strategic: float = key(
        1.0, range=NON_NEGATIVE
    )  # SUMO lcStrategic: eagerness for route-bound lane changes
    lc_cooperative: float = key(
        1.0, range=between(0, 1)
    )  # SUMO lcCooperative: willingness to let others merge
    lc_speed_gain: float = key(
        1.0, range=NON_NEGATIVE
    )  # SUMO lcSpeedGain: eagerness to change lanes for speed
    position_noise_m: float = key(
        0.0, range=NON_NEGATIVE
    )  # std of NGSIM-like position noise added to x and y [m]
    action_step_s: float = key(
        0.0, range=NON_NEGATIVE, added=True
    )  # drivers decide every this many seconds (SUMO actionStepLength; 0 = every 0.1 s step)
    lateral_resolution_m: float = key(
        0.0, range=NON_NEGATIVE, added=True
    )  # > 0: SUMO's sublane model (SL2015, --lateral-resolution): vehicles move within lanes
    lc_sigma: float = key(
        0.0, range=NON_NEGATIVE, added=True
    )  # sublane model: lateral driving imperfection (SL2015 lcSigma) [m]
    road_seed: int = key(
        0, range=NON_NEGATIVE, added=True
    )  # generated roads: the seed of the geometry (simulation.roads)
    road_seeds: tuple[int, ...] = key(
        (), range=NON_NEGATIVE, added=True
    )  # generated roads: one road per seed, a run each (x demand / bottleneck levels)


@dataclass(frozen=True)
class ModelConfig(_Checked):
    """SAMMP and its lane-attention variant. Defaults are the paper's."""

    lanes: bool = key(False, roles={"architecture"})  # the lane-attention variant
    feature_size: int = key(
        128, range=AT_LEAST_ONE, roles={"architecture"}
    )  # encoder, attention and predictor width
    heads: int = key(
        8, range=AT_LEAST_ONE, roles={"architecture"}
    )  # attention heads (the paper implies at least 8)
    n_mix: int = key(
        6, range=AT_LEAST_ONE, roles={"architecture"}
    )  # mixture components per vehicle and step
    sigma_min: float = key(
        0.1, range=POSITIVE, roles={"init_free"}
    )  # the standard deviations' floor [m]
    sigma_floor: Literal["clamp", "soft"] = key(
        "clamp", roles={"init_free"}
    )  # max(sigma, sigma_min), or sigma_min + sigma
    second_attention: bool = key(
        True, roles={"architecture"}
    )  # the attention layer at every forecast step
    decoder_hidden: int = key(
        128, range=AT_LEAST_ONE, roles={"architecture"}
    )  # width of the decoder's two hidden layers
    dropout: float = key(
        0.0, range=between(0, 1, high_open=True), roles={"init_free"}
    )  # dropout in attention and decoder
    layer_norm: bool = key(
        False, roles={"architecture"}
    )  # layer normalisation after each residual attention
    input_scale_m: float = key(
        10.0, range=POSITIVE, roles={"architecture"}
    )  # positions are divided by this before the encoder [m]
    means: Literal["cumsum", "direct"] = key(
        "cumsum", roles={"architecture"}
    )  # summed per-step displacements, or direct
    sigmas: Literal["direct", "cumsum"] = key(
        "direct", roles={"architecture"}
    )  # per-step sigmas, or summed increments
    lstm: Literal["auto", "fused", "torch"] = key(
        "auto", roles={"implementation"}
    )  # LSTM implementation (same weights)
    frame: Frame = key(  # noqa: RUF009 (key returns its default, a string)
        "world", roles={"architecture"}, moved_from="scenes"
    )  # the model's frame: as recorded, or turned to the ego's heading

    def __post_init__(self) -> None:
        super().__post_init__()
        d = self.feature_size
        if d % self.heads:
            raise ConfigError(
                f"model.heads: expected a divisor of feature_size={d}, got {self.heads}"
            )
        if self.lanes and d % 2:
            raise ConfigError(
                "model.feature_size: expected an even number with lanes = true (two LSTM "
                f"directions of feature_size / 2), got {d}"
            )


@dataclass(frozen=True)
class EvaluationConfig(_Checked):
    """How a trained model's forecasts are scored (docs/metrics.md)."""

    most_probable: Literal["last", "mean"] = key(
        "last", moved_from="model"
    )  # component picked as the most probable


@dataclass(frozen=True)
class TrainConfig(_Checked):
    """The training job."""

    epochs: int = key(10, range=NON_NEGATIVE, roles={"resumable"})  # passes over the training split
    batch_size: int = key(64, range=AT_LEAST_ONE)  # scenes per batch
    lr: float = key(1e-3, range=NON_NEGATIVE)  # Adam learning rate
    lr_schedule: Literal["cosine", "exponential"] = "cosine"  # see docs/training.md
    lr_decay: float = key(
        1.0, range=POSITIVE
    )  # exponential schedule: learning rate multiplied by this every epoch
    warmup_steps: int = key(
        0, range=NON_NEGATIVE
    )  # the rate rises linearly from lr / warmup_steps over these steps
    min_of_k_steps: int = key(
        0, range=NON_NEGATIVE
    )  # the first steps train on the minimum-of-K loss (docs/training.md)
    min_of_k_weight: float = key(
        0.0, range=NON_NEGATIVE
    )  # after the warm start, the NLL plus this times the minimum-of-K loss (docs/training.md)
    weight_decay: float = key(0.0, range=NON_NEGATIVE)  # Adam weight decay
    grad_clip: float = 5.0  # gradient norm clipping threshold (0 = no clipping)
    seed: int = key(0, range=NON_NEGATIVE)  # seed of weights, shuffling and dropout
    device: str = key(
        "auto", roles={"resumable"}
    )  # auto (cuda when present), cpu, cuda, cuda:1 ...
    precision: Literal["fp32", "bf16", "fp16"] = "fp32"  # autocast of the forward; loss in fp32
    compile: bool = False  # wrap the training model in torch.compile
    compile_backend: str = "inductor"  # torch.compile's backend (eager, aot_eager: no compiler)
    out: str = key("runs", roles={"resumable"})  # folder of run folders; a run goes to out/NAME
    max_batches_per_epoch: int = key(
        0, range=NON_NEGATIVE
    )  # 0 = the whole split; else cap (for quick runs)
    max_val_batches: int = key(
        0, range=NON_NEGATIVE, roles={"resumable"}
    )  # 0 = the whole validation split
    num_workers: int | Literal["auto"] = key(
        "auto", range=NON_NEGATIVE, roles={"resumable"}
    )  # loader processes; auto: 0 on CPU, up to 4 on CUDA
    prefetch_factor: int = key(
        4, range=AT_LEAST_ONE, roles={"resumable"}
    )  # batches each loader process keeps ready (with num_workers > 0)
    threads: int = key(
        0, range=NON_NEGATIVE, roles={"resumable"}
    )  # CPU threads per process for torch (0 = torch's default)
    log_every: int = key(
        50, range=AT_LEAST_ONE, roles={"resumable"}
    )  # steps between metrics.jsonl lines
    # the weights come from the checkpoint; a resumed run keeps its own init
    init: str = key(
        "", roles={"resumable"}
    )  # fine-tune: start from this run folder (best.pt, else last.pt) or checkpoint


SECTIONS: dict[str, type] = {
    "data": DataConfig,
    "scenes": ScenesConfig,
    "lanes": LanesConfig,
    "simulation": SimulationConfig,
    "model": ModelConfig,
    "train": TrainConfig,
    "evaluation": EvaluationConfig,
}


def _check_roles() -> None:
    """Each role on the keys its checks read: [model] keys have exactly one of architecture,
    implementation and init_free (the fine-tuning and resume checks compare [model] only),
    protocol keys are in [scenes] (the cache's protocol). A slip fails at import."""
    for section, cls in SECTIONS.items():
        for f in dataclasses.fields(cls):
            roles, where = roles_of(f), f"{section}.{f.name}"
            unknown = roles - set(typing.get_args(Role))
            if unknown:
                raise TypeError(f"{where}: unknown role {sorted(unknown)[0]!r}")
            if section == "model" and len(roles & _MODEL_ROLES) != 1:
                raise TypeError(f"{where}: expected one role of {sorted(_MODEL_ROLES)}")
            if section != "model" and roles & _MODEL_ROLES:
                raise TypeError(f"{where}: {sorted(roles & _MODEL_ROLES)} is for [model] keys")
            if section != "scenes" and "protocol" in roles:
                raise TypeError(f"{where}: protocol is for [scenes] keys")


_check_roles()

# Every numeric key's range, section by section (from the fields' metadata).
RANGES: dict[str, dict[str, Range]] = {
    section: {f.name: r for f in dataclasses.fields(cls) if (r := _range_of(f)) is not None}
    for section, cls in SECTIONS.items()
}
# Keys that moved to another section, (old section, key) -> new section: read at their old
# place with a DeprecationWarning (``_moved_keys``).
MOVED_KEYS: dict[tuple[str, str], str] = {
    (f.metadata["moved_from"], f.name): section
    for section, cls in SECTIONS.items()
    for f in dataclasses.fields(cls)
    if f.metadata.get("moved_from")
}


def keys_with(role: Role) -> tuple[str, ...]:
    """``section.key`` of every key with ``role``, in section and field order."""
    return tuple(
        f"{section}.{f.name}"
        for section, cls in SECTIONS.items()
        for f in dataclasses.fields(cls)
        if role in roles_of(f)
    )


@dataclass(frozen=True)
class Config:
    """A whole resolved configuration. ``name`` names runs made from it."""

    data: DataConfig
    scenes: ScenesConfig = field(default_factory=ScenesConfig)
    lanes: LanesConfig = field(default_factory=LanesConfig)
    simulation: SimulationConfig = field(default_factory=SimulationConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)
    name: str = "run"

    def __post_init__(self) -> None:
        parts = Path(self.name).parts
        if not self.name or Path(self.name).is_absolute() or ".." in parts or "\0" in self.name:
            raise ConfigError(
                f"name: expected a relative folder path inside train.out (no '..', not "
                f"absolute), got {self.name!r}"
            )

    def replace(self, **overrides: Any) -> Config:
        """A copy with ``section.key`` overrides applied and checked, e.g.
        ``config.replace(**{"model.heads": 4})``."""
        raw = to_dict(self)
        _apply_overrides(raw, overrides.items(), "<overrides>")
        return from_dict(raw, "<overrides>")


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if origin in (tuple, list):
        return f"a list of {_type_name(typing.get_args(tp)[0])}"
    if isinstance(tp, types.UnionType) or origin is typing.Union:
        return " or ".join(_type_name(a) for a in typing.get_args(tp))
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string"}.get(
        tp, str(tp)
    )


def _check_value(value: Any, tp: Any, where: str) -> Any:
    """Return ``value`` converted to ``tp`` or raise a ConfigError naming ``where``."""
    origin = typing.get_origin(tp)
    expected = _type_name(tp)
    bad = ConfigError(f"{where}: expected {expected}, got {value!r} ({type(value).__name__})")
    if isinstance(tp, types.UnionType) or origin is typing.Union:
        for member in typing.get_args(tp):
            try:
                return _check_value(value, member, where)
            except ConfigError:
                continue
        raise bad
    if origin is Literal:
        if value not in typing.get_args(tp):
            raise bad
        return value
    if origin in (tuple, list):
        if not isinstance(value, list | tuple):
            raise bad
        (inner, *_) = typing.get_args(tp)
        return tuple(_check_value(v, inner, f"{where}[{i}]") for i, v in enumerate(value))
    if tp is bool:
        if not isinstance(value, bool):
            raise bad
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float) or math.isnan(value):
            raise bad
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise bad
        return value
    raise TypeError(f"unsupported config field type {tp!r} at {where}")


def _section_from_dict(cls: type, values: Mapping[str, Any], where: str) -> Any:
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ConfigError(
            f"{where}: unknown key {unknown[0]!r}; expected one of {', '.join(sorted(fields))}"
        )
    kwargs = {}
    for name, f in fields.items():
        dotted = f"{where}.{name}"
        if name in values:
            kwargs[name] = _check_value(values[name], hints[name], dotted)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"{dotted}: missing required value ({_type_name(hints[name])})")
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        source = where.rpartition(": ")[0]
        raise ConfigError(f"{source}: {exc}" if source else str(exc)) from exc


def _moved_keys(raw: Mapping[str, Any], source: str, *, warn: bool) -> Mapping[str, Any]:
    """``raw`` with each key of ``MOVED_KEYS`` moved to its new section (with ``warn``, a
    DeprecationWarning naming both places); a key set at both places is a ConfigError."""
    out = dict(raw)
    for (old, name), new in MOVED_KEYS.items():
        section = out.get(old)
        if not isinstance(section, Mapping) or name not in section:
            continue
        target = out.get(new, {})
        if isinstance(target, Mapping) and name in target:
            raise ConfigError(
                f"{source}: {old}.{name} and {new}.{name} are both set; {old}.{name} is the old "
                f"name of {new}.{name}: keep only {new}.{name}"
            )
        if warn:
            warnings.warn(
                f"{source}: {old}.{name} is now {new}.{name} (read as that; rename it)",
                DeprecationWarning,
                stacklevel=3,
            )
        moved = {k: v for k, v in section.items() if k != name}
        out[old] = moved
        out[new] = {**(target if isinstance(target, Mapping) else {}), name: section[name]}
    return out


def from_dict(raw: Mapping[str, Any], source: str = "<dict>", *, warn_moved: bool = True) -> Config:
    """Build and check a Config from nested dicts (as ``tomllib`` returns them). A key at its
    old place (``MOVED_KEYS``) is read at its new one, with a DeprecationWarning unless not
    ``warn_moved`` (a file of an older format read as such, e.g. an old checkpoint's config)."""
    unknown = sorted(set(raw) - set(SECTIONS) - {"name"})
    if unknown:
        raise ConfigError(
            f"{source}: unknown section {unknown[0]!r}; expected one of "
            f"{', '.join(['name', *SECTIONS])}"
        )
    raw = _moved_keys(raw, source, warn=warn_moved)
    kwargs: dict[str, Any] = {}
    for section, cls in SECTIONS.items():
        values = raw.get(section)
        if values is None:
            if section == "data":
                raise ConfigError(f"{source}: data: missing required section [data]")
            continue
        if not isinstance(values, Mapping):
            raise ConfigError(f"{source}: {section}: expected a table [{section}]")
        kwargs[section] = _section_from_dict(cls, values, f"{source}: {section}")
    if "name" in raw:
        kwargs["name"] = _check_value(raw["name"], str, f"{source}: name")
    return Config(**kwargs)


def parse_value(text: str) -> Any:
    """A command-line value: a TOML literal (``4``, ``true``, ``[1, 2]``, ``"a"``) or a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_override(item: str) -> tuple[str, Any]:
    """``"section.key=value"`` -> (``"section.key"``, value)."""
    dotted, sep, value = item.partition("=")
    if not sep or not dotted.strip():
        raise ConfigError(f"--set {item!r}: expected section.key=value")
    return dotted.strip(), parse_value(value.strip())


def _apply_overrides(
    raw: dict[str, Any], overrides: Iterable[tuple[str, Any]], source: str
) -> None:
    for dotted, value in overrides:
        if dotted == "name":
            raw["name"] = value
            continue
        section, dot, name = dotted.partition(".")
        if not dot or section not in SECTIONS:
            raise ConfigError(
                f"{source}: override {dotted!r}: expected section.key with section one of "
                f"{', '.join(SECTIONS)}"
            )
        raw.setdefault(section, {})[name] = value


Override = str | tuple[str, Any]


def load_config(path: str | Path | None, overrides: Iterable[Override] = ()) -> Config:
    """Read a TOML config file, apply ``--set`` overrides, check every key.

    The default ``name`` is the file's stem (``configs/tiny.toml`` -> ``tiny``). Without a
    file (``path=None``) the defaults apply, and ``data.source`` defaults to ``sumo``.
    """
    pairs = [parse_override(o) if isinstance(o, str) else o for o in overrides]
    if path is None:
        raw: dict[str, Any] = {"name": "default", "data": {"source": "sumo"}}
        _apply_overrides(raw, pairs, "<command line>")
        return from_dict(raw, "<command line>")
    path = Path(path)
    raw = _read_toml(path, ())
    raw.setdefault("name", path.stem)
    _apply_overrides(raw, pairs, f"{path}")
    return from_dict(raw, str(path))


def read_toml(path: Path, what: str) -> dict[str, Any]:
    """The tables of a TOML file (a UTF-8 byte-order mark, as some editors write, dropped); a
    ConfigError naming it (as ``what``) if unreadable."""
    try:
        return tomllib.loads(path.read_bytes().decode("utf-8-sig"))
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read {what}: {exc.strerror}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text at byte {exc.start}; expected TOML") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from exc


def _read_toml(path: Path, chain: tuple[Path, ...]) -> dict[str, Any]:
    """A config file's tables, with those of the file its ``include`` names (a path
    relative to it) underneath: the including file's keys win, section by section."""
    where = f" (included by {chain[-1]})" if chain else ""
    raw = read_toml(path, f"config file{where}")
    include = raw.pop("include", None)
    if include is None:
        return raw
    if not isinstance(include, str):
        raise ConfigError(f"{path}: include: expected a path (string), got {include!r}")
    base_path = (path.parent / include).resolve()
    if base_path in (*chain, path.resolve()):
        raise ConfigError(f"{path}: include {include!r} includes itself (a cycle)")
    merged = _read_toml(base_path, (*chain, path.resolve()))
    merged.pop("name", None)  # a run is named after the file it was asked for
    for table, value in raw.items():
        if isinstance(value, dict) and isinstance(merged.get(table), dict):
            merged[table] = {**merged[table], **value}
        else:
            merged[table] = value
    return merged


def to_dict(config: Config) -> dict[str, Any]:
    """Nested plain dicts (tuples become lists), the inverse of ``from_dict``."""
    out: dict[str, Any] = {"name": config.name}
    for section in SECTIONS:
        values = dataclasses.asdict(getattr(config, section))
        out[section] = {k: list(v) if isinstance(v, tuple) else v for k, v in values.items()}
    return out


_TOML_ESCAPES = {
    "\\": "\\\\", '"': '\\"', "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r",
}  # fmt: skip


def _escape_control(char: str) -> str:
    """A character as a TOML basic string holds it: control characters escaped."""
    return f"\\u{ord(char):04X}" if ord(char) < 0x20 or ord(char) == 0x7F else char


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return '"' + "".join(_TOML_ESCAPES.get(c) or _escape_control(c) for c in value) + '"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")


def dumps(config: Config, sections: Iterable[str] | None = None) -> str:
    """The config as TOML text that ``load_config`` reads back to an equal Config; with
    ``sections``, only those (the others take their defaults when read back)."""
    raw = to_dict(config)
    lines = [f"name = {_toml_value(raw.pop('name'))}"]
    keep = set(SECTIONS if sections is None else sections)
    for section, values in raw.items():
        if section not in keep:
            continue
        lines.append(f"\n[{section}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in values.items()]
    return "\n".join(lines) + "\n"


def write_config(config: Config, folder: str | Path) -> Path:
    """Write the resolved config as ``folder/config.toml`` (atomically) and return its path."""
    path = Path(folder) / "config.toml"
    atomic_write_text(path, dumps(config))
    return path


_ROLES_TEXT = (
    "The role column says what a key is to the checks between a run, its checkpoint and a "
    "cache. **architecture**: it changes what the weights compute; a fine-tuned "
    "(`train.init`) or resumed run keeps the value of the run it starts from. "
    "**implementation**: it chooses how the same function is computed; any value loads any "
    "checkpoint, and a resumed or fine-tuned run may change it. **free in fine-tuning**: a "
    "fine-tuned run may change it, a resumed one may not. **resumable**: a resumed run may "
    "change it. **protocol**: a run trains, and a trained model forecasts, only on a cache "
    "of the same value; the cache's value is not taken over: `sammp-ext train` stops before "
    "it writes anything, naming the key, both values and the `--set` that agrees "
    '(docs/cache.md, "Training on a cache").'
)


def _field_comments(cls: type) -> dict[str, str]:
    """Each field's comment in ``cls``'s source: the comment on a line of its statement."""
    import ast
    import inspect

    source = inspect.getsource(cls)
    comments = {
        token.start[0]: token.string.removeprefix("#").strip()
        for token in tokenize.generate_tokens(io.StringIO(source).readline)
        if token.type == tokenize.COMMENT
    }
    (node,) = ast.parse(source).body
    assert isinstance(node, ast.ClassDef)
    found: dict[str, str] = {}
    for statement in node.body:
        if isinstance(statement, ast.AnnAssign) and isinstance(statement.target, ast.Name):
            last = statement.end_lineno or statement.lineno
            mine = [comments[n] for n in range(statement.lineno, last + 1) if n in comments]
            if mine:
                found[statement.target.id] = mine[-1]
    return found


def config_reference() -> str:
    """Markdown reference of every section and key, generated from the dataclasses: type,
    default, range and roles from the fields, the meaning from their comments."""
    lines = ["# Configuration reference", "", "Generated by `sammp-ext config-reference`.", ""]
    lines += [_ROLES_TEXT, ""]
    for section, cls in SECTIONS.items():
        lines += [f"## [{section}]", "", (cls.__doc__ or "").strip(), ""]
        with_roles = any(roles_of(f) for f in dataclasses.fields(cls))  # else no role column
        columns = ["key", "type", "default", "range", *(["role"] if with_roles else []), "meaning"]
        lines += ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
        comments = _field_comments(cls)
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            default = "required" if f.default is dataclasses.MISSING else f"`{f.default!r}`"
            meaning = comments.get(f.name, "").replace("|", "\\|")
            old = f.metadata.get("moved_from")
            if old:
                meaning += f" (was `{old}.{f.name}`, still read with a warning)"
            found = _range_of(f)
            if found is None and hints[f.name] is float:
                found = FINITE
            allowed = found.text if found else ""
            roles = [", ".join(ROLE_NAMES[r] for r in ROLE_NAMES if r in roles_of(f))]
            cells = [f"`{f.name}`", _type_name(hints[f.name]), default, allowed]
            cells += [*(roles if with_roles else []), meaning]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)
