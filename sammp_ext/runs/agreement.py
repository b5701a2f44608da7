"""Data, config and checkpoint must agree, or stop.

A checkpoint records the cache it was trained on (``data_identity``: the manifest's
fingerprint and protocol). Whoever runs a trained model on a cache checks it here:

- ``check_protocol``: the keys that fix the model's inputs and outputs (rate, history and
  horizon of the scenes) must be the cache's; any other difference (another road, another
  split) is what evaluating on new data means, and passes.
- ``check_same_data``: resuming a run needs the very cache it started on (same fingerprint).
- ``check_lanes``: a lane model on a cache without centerlines would attend to no lane and
  silently become the base model; refused unless the caller allows it.
- ``check_config_on_cache``: a run's config and the cache it trains on must agree on the
  protocol keys (the config's values shape the model, the cache's the batches) and, for a
  lane model, on the keys that decide which lane geometry the cache holds;
  ``check_training_data`` makes it with the cache's own checks and ``check_lanes``, before a
  run writes anything.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from sammp_ext.config import Config, keys_with
from sammp_ext.data.cache import verify_files
from sammp_ext.data.manifest import Manifest, read_manifest
from sammp_ext.errors import SammpError
from sammp_ext.runs.loading import TrainedModel

# The [scenes] keys of the "protocol" role (sammp_ext.config): rate_hz, history, future.
MODEL_PROTOCOL_KEYS = tuple(key.removeprefix("scenes.") for key in keys_with("protocol"))
# The [lanes] keys that decide which lane geometry a cache holds (the lane model's tokens);
# the lane-window keys are applied when batches are read, with the run's own values.
LANE_GEOMETRY_KEYS = ("tokens", "estimate_centerlines")


class DataMismatch(SammpError):
    """A trained model and a cache (or a run and its cache) do not belong together."""


def data_identity(manifest: Manifest) -> dict[str, Any]:
    """What a checkpoint records of its training cache: fingerprint and protocol."""
    return {"fingerprint": manifest.fingerprint, "protocol": manifest.protocol}


def check_protocol(
    trained: Mapping[str, Any] | None, manifest: Manifest, cache: str | Path, what: str
) -> None:
    """Refuse ``cache`` (its ``manifest``) for a model trained on ``trained`` (its checkpoint's
    ``data_identity``; None for a checkpoint from before it was recorded: nothing to compare)
    when a key of ``MODEL_PROTOCOL_KEYS`` differs; the message names the key and both values."""
    if trained is None:
        return
    for key in MODEL_PROTOCOL_KEYS:
        mine, theirs = trained["protocol"]["scenes"].get(key), manifest.protocol["scenes"][key]
        if mine != theirs:
            raise DataMismatch(
                f"{what}: scenes.{key}: the model was trained on scenes with {mine}, the cache "
                f"{cache} has {theirs}; expected the same (rebuild the cache with "
                f"scenes.{key} = {mine}, or use a model trained for it)"
            )


def check_same_data(
    trained: Mapping[str, Any] | None, manifest: Manifest, cache: str | Path, what: str
) -> None:
    """Refuse to resume on another cache than the one the run started on."""
    if trained is None:
        return
    if trained["fingerprint"] != manifest.fingerprint:
        raise DataMismatch(
            f"{what}: the run was trained on a cache with fingerprint "
            f"{trained['fingerprint'][:12]}, {cache} has {manifest.fingerprint[:12]}; "
            "expected the same data to resume (rebuilt or edited since?). Start a new run, "
            "or fine-tune from this one with --init"
        )


def check_lanes(
    config: Config, manifest: Manifest, cache: str | Path, what: str, *, allow: bool
) -> None:
    """Refuse a lane model on a cache without centerlines, unless ``allow``."""
    if config.model.lanes and not allow and not manifest.has_lanes:
        raise DataMismatch(
            f"{what}: the lane-attention model needs lane centerlines, and no recording of "
            f"{cache} has any; expected a cache with lanes (lanes.estimate_centerlines = true "
            "builds them from the tracks), or pass --allow-missing-lanes to run it without "
            "(it then forecasts as the base model)"
        )


def check_run_on_cache(
    trained: TrainedModel, cache: str | Path, what: str, *, allow_missing_lanes: bool
) -> None:
    """The checks of a trained model (``sammp_ext.runs.load_trained``) that is about to
    forecast on ``cache``: ``check_protocol`` and ``check_lanes``."""
    manifest = read_manifest(cache)
    where = f"{what} {trained.checkpoint}"
    check_protocol(trained.protocol, manifest, cache, where)
    check_lanes(trained.config, manifest, cache, where, allow=allow_missing_lanes)


def check_config_on_cache(config: Config, manifest: Manifest, cache: str | Path, what: str) -> None:
    """Refuse to train ``config`` on ``cache`` (its ``manifest``) when a key of
    ``MODEL_PROTOCOL_KEYS`` differs (the model forecasts ``scenes.future`` steps of
    ``scenes.rate_hz`` from ``scenes.history`` points: the cache's scenes must be those), or,
    for a lane model, a key of ``LANE_GEOMETRY_KEYS`` (the config would name lane tokens the
    run never saw). The message names the key and both values."""
    checked: list[tuple[str, str, Any, Any]] = [
        ("scenes", key, config.scenes, manifest.scenes_config) for key in MODEL_PROTOCOL_KEYS
    ]
    if config.model.lanes:
        checked += [
            ("lanes", key, config.lanes, manifest.lanes_config) for key in LANE_GEOMETRY_KEYS
        ]
    for section, key, mine, theirs in checked:
        ours, cached = getattr(mine, key), getattr(theirs, key)
        if ours != cached:
            raise DataMismatch(
                f"{what}: {section}.{key} is {ours!r} in the config, but the cache {cache} was "
                f"prepared with {section}.{key} = {cached!r}; expected the same (train on it "
                f"with --set {section}.{key}={_toml(cached)}, or prepare a cache with "
                f"{section}.{key} = {_toml(ours)})"
            )


def _toml(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return f'"{value}"' if isinstance(value, str) else str(value)


def check_training_data(
    config: Config, cache: str | Path, what: str, *, allow_missing_lanes: bool
) -> Manifest:
    """The checks a training run makes of its cache before it writes anything: the cache's
    own (its manifest, its files' sizes, the protocol its files record:
    ``sammp_ext.data.cache.verify_files``), ``check_config_on_cache`` and ``check_lanes``.
    Returns the cache's manifest."""
    manifest = read_manifest(cache)
    verify_files(cache, manifest=manifest)
    check_config_on_cache(config, manifest, cache, what)
    check_lanes(config, manifest, cache, what, allow=allow_missing_lanes)
    return manifest
