"""Configuration: TOML files read with the standard library into frozen dataclasses.

One dataclass per section (``[data]``, ``[scenes]``, ``[lanes]``, ``[simulation]``,
``[model]``, ``[train]``). An unknown section or key, a wrong type or a missing required
value is a ``ConfigError`` naming the file, the key and what was expected.
``--set section.key=value`` overrides any key (the value is read as a TOML literal, or as
a bare string). A file may start with ``include = "other.toml"`` (relative to it): the other
file's values apply beneath its own, e.g. a calibrated ``[simulation]`` shared by configs.
Every output folder gets the fully resolved config (``write_config``).

``docs/config.md`` is generated from these dataclasses (``config_reference``), so the
field comments below are the documentation: keep them one line each.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
import warnings
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from sammp_ext.errors import ConfigError
from sammp_ext.io import atomic_write_text

Frame = Literal["world", "ego_heading"]  # scenes.frame (sammp_ext.models.frame)
# Keys of [scenes] the model applies when it reads a scene, not the cache when it writes one.
MODEL_TIME_SCENE_KEYS = ("frame",)


@dataclass(frozen=True)
class Rule:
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


def at_least(low: float) -> Rule:
    return Rule(f">= {low:g}", low=low)


def above(low: float) -> Rule:
    return Rule(f"> {low:g}", low=low, low_open=True)


def between(low: float, high: float, *, low_open: bool = False, high_open: bool = False) -> Rule:
    text = f"in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
    return Rule(text, low, high, low_open, high_open)


POSITIVE, NON_NEGATIVE, COUNT = above(0), at_least(0), at_least(1)
FINITE = Rule("finite")
# Every numeric key's range, checked whenever a section is built (``_Checked``); a float key
# without a rule must still be finite.
RULES: dict[str, dict[str, Rule]] = {
    "data": {"hz": POSITIVE, "max_speed_m_s": POSITIVE, "max_accel_m_s2": POSITIVE},
    "scenes": {
        "rate_hz": POSITIVE, "history": COUNT, "future": COUNT, "neighbour_range_m": POSITIVE,
        "adjacent_lanes": NON_NEGATIVE, "sample_stride": COUNT,
        "split_train": between(0, 1, low_open=True),
        "split_val": between(0, 1, low_open=True), "max_vehicles": COUNT, "keep_one_in": COUNT,
    },
    "lanes": {
        "lane_width_m": POSITIVE, "behind_m": NON_NEGATIVE, "ahead_m": POSITIVE,
        "points": at_least(2), "max_distance_m": POSITIVE, "max_lanes": COUNT,
    },
    "simulation": {
        "seconds": POSITIVE, "warmup_s": NON_NEGATIVE, "seed": NON_NEGATIVE,
        "demand_veh_h_lane": NON_NEGATIVE, "ramp_demand_veh_h": NON_NEGATIVE,
        "truck_fraction": between(0, 1), "speed_factor_dev": NON_NEGATIVE,
        "speed_factor_mean": POSITIVE, "sigma": between(0, 1), "tau": POSITIVE,
        "accel": POSITIVE, "decel": POSITIVE, "bottleneck_speed_m_s": NON_NEGATIVE,
        "demand_levels": POSITIVE, "bottleneck_levels": POSITIVE,
        "lane_change_duration_s": POSITIVE, "lc_strategic": NON_NEGATIVE,
        "lc_cooperative": between(0, 1), "lc_speed_gain": NON_NEGATIVE,
        "position_noise_m": NON_NEGATIVE,
    },
    "model": {
        "feature_size": COUNT, "heads": COUNT, "n_mix": COUNT, "sigma_min": POSITIVE,
        "decoder_hidden": COUNT, "dropout": between(0, 1, high_open=True),
        "input_scale_m": POSITIVE,
    },
    "train": {
        "epochs": NON_NEGATIVE, "batch_size": COUNT, "lr": NON_NEGATIVE, "lr_decay": POSITIVE,
        "warmup_steps": NON_NEGATIVE, "min_of_k_steps": NON_NEGATIVE, "weight_decay": NON_NEGATIVE,
        "seed": NON_NEGATIVE,
        "max_batches_per_epoch": NON_NEGATIVE, "max_val_batches": NON_NEGATIVE,
        "num_workers": NON_NEGATIVE, "prefetch_factor": COUNT, "threads": NON_NEGATIVE,
        "log_every": COUNT,
    },
    "evaluation": {},
}  # fmt: skip


class _Checked:
    """A config section whose numeric keys are checked against ``RULES`` when it is built."""

    def __post_init__(self) -> None:
        section = next(name for name, cls in SECTIONS.items() if cls is type(self))
        rules = RULES[section]
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            values = value if isinstance(value, tuple) else (value,)
            numbers = [v for v in values if isinstance(v, int | float) and not isinstance(v, bool)]
            rule = rules.get(f.name, FINITE if any(isinstance(v, float) for v in numbers) else None)
            for v in numbers:
                if rule is not None and not rule.holds(v):
                    raise ConfigError(
                        f"{section}.{f.name}: expected a value {rule.text}, got {value!r}"
                    )


@dataclass(frozen=True)
class DataConfig(_Checked):
    """Where the raw data comes from and where its cache goes."""

    source: Literal["sumo", "ngsim", "deo-mat", "tracks"]  # the source adapter (required)
    raw: str = ""  # raw input: a file or folder (sumo: a `simulate` output folder)
    cache: str = "cache/default"  # cache folder written by `prepare`
    hz: float = 10.0  # frame rate of a generic tracks file [Hz]
    units: Literal["m", "ft"] = "m"  # units of a generic tracks file
    lanes_dir: str = ""  # NGSIM: folder with the CAD centerlines101.txt / centerlines80.txt
    max_speed_m_s: float = 70.0  # prepare warns of one-second speeds above this (--strict: stop)
    max_accel_m_s2: float = 15.0  # ... and of accelerations above this [m/s^2]


@dataclass(frozen=True)
class ScenesConfig(_Checked):
    """The scene protocol of Deo & Trivedi (CS-LSTM), in metres."""

    rate_hz: float = 5.0  # rate of the scene tracks after resampling by frame number [Hz]
    history: int = 16  # history points, the current one included (3 s at 5 Hz)
    future: int = 25  # future points (5 s at 5 Hz); a shorter future is masked
    neighbour_range_m: float = 27.432  # |along-road distance| < this (90 ft, the 13x3 grid)
    adjacent_lanes: int = 1  # lanes on each side of the ego's lane that belong to its scene
    sample_stride: int = 1  # one ego sample every this many source frames (Deo: 1)
    split_train: float = 0.7  # vehicle ids <= round(split_train * max id) are train
    split_val: float = 0.8  # ... <= round(split_val * max id) validation, the rest test
    deo_compat: bool = False  # drop neighbours of another split / short history, as Deo's code
    max_vehicles: int = 40  # cap on vehicles per scene (the nearest are kept)
    keep_one_in: int = 1  # keep one vehicle in this many per recording (match a sampled set)
    frame: Frame = "world"  # the model's frame: as recorded, or turned to the ego's heading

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
    lane_width_m: float = 3.7  # width of the lateral bands when lanes come from bands
    estimate_centerlines: bool = False  # recordings without lanes get centerlines from tracks
    behind_m: float = 30.0  # lane window starts this far behind the ego along the lane
    ahead_m: float = 70.0  # ... and ends this far ahead
    points: int = 20  # points per lane window (P)
    max_distance_m: float = 12.0  # lanes farther than this from the ego are left out
    max_lanes: int = 8  # cap on lanes per scene (the nearest are kept)


@dataclass(frozen=True)
class SimulationConfig(_Checked):
    """A SUMO scenario: `sammp-ext simulate` and `make demo` read this section."""

    scenario: Literal["ngsim-like", "merge", "curve", "us101"] = "ngsim-like"  # built-in scenario
    seconds: float = 600.0  # simulated time after warm-up [s]
    warmup_s: float = 60.0  # time simulated before recording starts [s]
    seed: int = 0  # SUMO's random seed; the output is deterministic for a seed
    demand_veh_h_lane: float = 1200.0  # inflow per main-road lane [veh/h]
    ramp_demand_veh_h: float = 400.0  # inflow of the on-ramp [veh/h]
    truck_fraction: float = 0.08  # share of trucks in the demand
    speed_factor_dev: float = 0.1  # driver heterogeneity: std of the desired-speed factor
    speed_factor_mean: float = 1.0  # mean desired speed as a share of the speed limit
    car_follow_model: Literal["Krauss", "IDM"] = "Krauss"  # SUMO car-following model
    sigma: float = 0.5  # driver imperfection in [0, 1] (Krauss: random braking; IDM: noise)
    tau: float = 1.0  # desired time headway [s] (SUMO's tau)
    accel: float = 2.6  # cars' maximum acceleration [m/s^2] (trucks keep 1.1)
    decel: float = 4.5  # cars' comfortable deceleration [m/s^2] (trucks keep 4.0)
    bottleneck_speed_m_s: float = 0.0  # us101: speed limit downstream of the area (0 = none)
    demand_levels: tuple[float, ...] = ()  # demand multipliers, one SUMO run each (docs/sumo.md)
    bottleneck_levels: tuple[float, ...] = ()  # bottleneck speed multipliers, x demand_levels
    lane_change_duration_s: float = 3.0  # duration of a lane change (continuous lateral motion)
    lc_strategic: float = 1.0  # SUMO lcStrategic: eagerness for route-bound lane changes
    lc_cooperative: float = 1.0  # SUMO lcCooperative: willingness to let others merge
    lc_speed_gain: float = 1.0  # SUMO lcSpeedGain: eagerness to change lanes for speed
    position_noise_m: float = 0.0  # std of NGSIM-like position noise added to x and y [m]


@dataclass(frozen=True)
class ModelConfig(_Checked):
    """SAMMP and its lane-attention variant. Defaults are the paper's."""

    lanes: bool = False  # the lane-attention variant
    feature_size: int = 128  # encoder, attention and predictor width
    heads: int = 8  # attention heads (the paper implies at least 8)
    n_mix: int = 6  # mixture components per vehicle and step
    sigma_min: float = 0.1  # the standard deviations' floor [m]
    sigma_floor: Literal["clamp", "soft"] = "clamp"  # max(sigma, sigma_min), or sigma_min + sigma
    second_attention: bool = True  # the attention layer at every forecast step
    decoder_hidden: int = 128  # width of the decoder's two hidden layers
    dropout: float = 0.0  # dropout in attention and decoder
    layer_norm: bool = False  # layer normalisation after each residual attention
    input_scale_m: float = 10.0  # positions are divided by this before the encoder [m]
    means: Literal["cumsum", "direct"] = "cumsum"  # summed per-step displacements, or direct
    sigmas: Literal["direct", "cumsum"] = "direct"  # per-step sigmas, or summed increments
    lstm: Literal["auto", "fused", "torch"] = "auto"  # LSTM implementation (same weights)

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

    most_probable: Literal["last", "mean"] = "last"  # component picked as the most probable


@dataclass(frozen=True)
class TrainConfig(_Checked):
    """The training job."""

    epochs: int = 10  # passes over the training split
    batch_size: int = 64  # scenes per batch
    lr: float = 1e-3  # Adam learning rate
    lr_schedule: Literal["cosine", "exponential"] = "cosine"  # see docs/training.md
    lr_decay: float = 1.0  # exponential schedule: learning rate multiplied by this every epoch
    warmup_steps: int = 0  # the rate rises linearly from lr / warmup_steps over these steps
    min_of_k_steps: int = 0  # the first steps train on the minimum-of-K loss (docs/training.md)
    weight_decay: float = 0.0  # Adam weight decay
    grad_clip: float = 5.0  # gradient norm clipping threshold (0 = no clipping)
    seed: int = 0  # seed of weights, shuffling and dropout
    device: str = "auto"  # auto (cuda when present), cpu, cuda, cuda:1 ...
    precision: Literal["fp32", "bf16", "fp16"] = "fp32"  # autocast of the forward; loss in fp32
    compile: bool = False  # wrap the training model in torch.compile
    compile_backend: str = "inductor"  # torch.compile's backend (eager, aot_eager: no compiler)
    out: str = "runs"  # folder of run folders; a run goes to out/NAME
    max_batches_per_epoch: int = 0  # 0 = the whole split; else cap (for quick runs)
    max_val_batches: int = 0  # 0 = the whole validation split
    num_workers: int | Literal["auto"] = "auto"  # loader processes; auto: 0 on CPU, up to 4 on CUDA
    prefetch_factor: int = 4  # batches each loader process keeps ready (with num_workers > 0)
    threads: int = 0  # CPU threads per process for torch (0 = torch's default)
    log_every: int = 50  # steps between metrics.jsonl lines
    init: str = ""  # fine-tune: start from this run folder (best.pt, else last.pt) or checkpoint


SECTIONS: dict[str, type] = {
    "data": DataConfig,
    "scenes": ScenesConfig,
    "lanes": LanesConfig,
    "simulation": SimulationConfig,
    "model": ModelConfig,
    "train": TrainConfig,
    "evaluation": EvaluationConfig,
}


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
        key = f"{where}.{name}"
        if name in values:
            kwargs[name] = _check_value(values[name], hints[name], key)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"{key}: missing required value ({_type_name(hints[name])})")
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        source = where.rpartition(": ")[0]
        raise ConfigError(f"{source}: {exc}" if source else str(exc)) from exc


# Keys that moved to another section: read at their old place with a DeprecationWarning.
MOVED_KEYS = {("model", "most_probable"): "evaluation"}


def _moved_keys(raw: Mapping[str, Any], source: str) -> Mapping[str, Any]:
    """``raw`` with each key of ``MOVED_KEYS`` moved to its new section (a warning naming
    both places); a key set at both places is a ConfigError."""
    out = dict(raw)
    for (old, key), new in MOVED_KEYS.items():
        section = out.get(old)
        if not isinstance(section, Mapping) or key not in section:
            continue
        target = out.get(new, {})
        if isinstance(target, Mapping) and key in target:
            raise ConfigError(
                f"{source}: {old}.{key} and {new}.{key} are both set; {old}.{key} is the old "
                f"name of {new}.{key}: keep only {new}.{key}"
            )
        warnings.warn(
            f"{source}: {old}.{key} is now {new}.{key} (read as that; rename it)",
            DeprecationWarning,
            stacklevel=3,
        )
        moved = {k: v for k, v in section.items() if k != key}
        out[old] = moved
        out[new] = {**(target if isinstance(target, Mapping) else {}), key: section[key]}
    return out


def from_dict(raw: Mapping[str, Any], source: str = "<dict>") -> Config:
    """Build and check a Config from nested dicts (as ``tomllib`` returns them)."""
    unknown = sorted(set(raw) - set(SECTIONS) - {"name"})
    if unknown:
        raise ConfigError(
            f"{source}: unknown section {unknown[0]!r}; expected one of "
            f"{', '.join(['name', *SECTIONS])}"
        )
    raw = _moved_keys(raw, source)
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
    key, sep, value = item.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set {item!r}: expected section.key=value")
    return key.strip(), parse_value(value.strip())


def _apply_overrides(
    raw: dict[str, Any], overrides: Iterable[tuple[str, Any]], source: str
) -> None:
    for key, value in overrides:
        if key == "name":
            raw["name"] = value
            continue
        section, dot, name = key.partition(".")
        if not dot or section not in SECTIONS:
            raise ConfigError(
                f"{source}: override {key!r}: expected section.key with section one of "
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
    """The tables of a TOML file; a ConfigError naming it (as ``what``) if unreadable."""
    try:
        return tomllib.loads(path.read_text())
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read {what}: {exc.strerror}") from exc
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
    for key, value in raw.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = {**merged[key], **value}
        else:
            merged[key] = value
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


def config_reference() -> str:
    """Markdown reference of every section and key, generated from the dataclasses' source."""
    import inspect

    lines = ["# Configuration reference", "", "Generated by `sammp-ext config-reference`.", ""]
    for section, cls in SECTIONS.items():
        lines += [f"## [{section}]", "", (cls.__doc__ or "").strip(), ""]
        lines += ["| key | type | default | range | meaning |", "|---|---|---|---|---|"]
        comments: dict[str, str] = {}
        for line in inspect.getsource(cls).splitlines():
            stripped = line.strip()
            if ":" in stripped and "#" in stripped and not stripped.startswith("#"):
                comments[stripped.split(":")[0]] = stripped.split("#", 1)[1].strip()
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            default = "required" if f.default is dataclasses.MISSING else f"`{f.default!r}`"
            meaning = comments.get(f.name, "").replace("|", "\\|")
            rule = RULES[section].get(f.name)
            if rule is None and hints[f.name] is float:
                rule = FINITE
            allowed = rule.text if rule else ""
            lines.append(
                f"| `{f.name}` | {_type_name(hints[f.name])} | {default} | {allowed} | {meaning} |"
            )
        lines.append("")
    return "\n".join(lines)
