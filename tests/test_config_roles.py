"""Each key's range and roles stand beside it (the config fields' metadata); the tables the
checks read are derived from them. These are pinned here to the hand-written tables they
replaced, so a range or a role dropped or added by mistake fails (change a pin only with the
behaviour it stands for)."""

from __future__ import annotations

import dataclasses

import pytest

from sammp_ext import config as config_module
from sammp_ext.config import (
    AT_LEAST_ONE,
    MOVED_KEYS,
    NON_NEGATIVE,
    POSITIVE,
    RANGES,
    SECTIONS,
    ModelConfig,
    at_least,
    between,
    config_reference,
    key,
    keys_with,
    roles_of,
)
from sammp_ext.runs.agreement import MODEL_PROTOCOL_KEYS
from sammp_ext.runs.checkpoint import IMPLEMENTATION_KEYS
from sammp_ext.training.resume import INIT_FREE_MODEL_KEYS, RESUMABLE_CHANGES

# config.RULES as it was written by hand, and the keys added since (neighbour_radius_m,
# distinct_m, min_of_k_weight)
HAND_WRITTEN_RANGES = {
    "data": {"hz": POSITIVE, "max_speed_m_s": POSITIVE, "max_accel_m_s2": POSITIVE},
    "scenes": {
        "rate_hz": POSITIVE, "history": AT_LEAST_ONE, "future": AT_LEAST_ONE,
        "neighbour_range_m": POSITIVE, "adjacent_lanes": NON_NEGATIVE,
        "sample_stride": AT_LEAST_ONE, "split_train": between(0, 1, low_open=True),
        "split_val": between(0, 1, low_open=True), "max_vehicles": AT_LEAST_ONE,
        "keep_one_in": AT_LEAST_ONE, "neighbour_radius_m": POSITIVE,
    },
    "lanes": {
        "lane_width_m": POSITIVE, "behind_m": NON_NEGATIVE, "ahead_m": POSITIVE,
        "points": at_least(2), "max_distance_m": POSITIVE, "max_lanes": AT_LEAST_ONE,
        "distinct_m": NON_NEGATIVE,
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
        "position_noise_m": NON_NEGATIVE, "action_step_s": NON_NEGATIVE,
        "lateral_resolution_m": NON_NEGATIVE, "lc_sigma": NON_NEGATIVE,
        "road_seed": NON_NEGATIVE,
        "road_seeds": NON_NEGATIVE,
    },
    "model": {
        "feature_size": AT_LEAST_ONE, "heads": AT_LEAST_ONE, "n_mix": AT_LEAST_ONE,
        "sigma_min": POSITIVE, "decoder_hidden": AT_LEAST_ONE,
        "dropout": between(0, 1, high_open=True), "input_scale_m": POSITIVE,
    },
    "train": {
        "epochs": NON_NEGATIVE, "batch_size": AT_LEAST_ONE, "lr": NON_NEGATIVE,
        "lr_decay": POSITIVE, "warmup_steps": NON_NEGATIVE, "min_of_k_steps": NON_NEGATIVE,
        "min_of_k_weight": NON_NEGATIVE,
        "weight_decay": NON_NEGATIVE, "seed": NON_NEGATIVE,
        "max_batches_per_epoch": NON_NEGATIVE, "max_val_batches": NON_NEGATIVE,
        "num_workers": NON_NEGATIVE, "prefetch_factor": AT_LEAST_ONE, "threads": NON_NEGATIVE,
        "log_every": AT_LEAST_ONE,
    },
    "evaluation": {},
}  # fmt: skip


def test_the_ranges_are_the_hand_written_table() -> None:
    assert RANGES == HAND_WRITTEN_RANGES
    assert (POSITIVE.text, NON_NEGATIVE.text, AT_LEAST_ONE.text) == ("> 0", ">= 0", ">= 1")


def test_the_derived_role_tables_are_the_hand_written_ones() -> None:
    # runs/agreement.MODEL_PROTOCOL_KEYS, in this order (the first difference is reported)
    assert MODEL_PROTOCOL_KEYS == ("rate_hz", "history", "future")
    # runs/checkpoint.IMPLEMENTATION_KEYS
    assert frozenset({"model.lstm"}) == IMPLEMENTATION_KEYS
    # training/resume.RESUMABLE_CHANGES
    assert RESUMABLE_CHANGES == {
        "train.epochs", "train.device", "train.out", "train.num_workers",
        "train.prefetch_factor", "train.threads", "train.log_every", "train.max_val_batches",
        "train.init", "model.lstm",
    }  # fmt: skip
    # training/resume.INIT_FREE_MODEL_KEYS
    assert INIT_FREE_MODEL_KEYS == {
        "model.dropout", "model.sigma_min", "model.sigma_floor", "model.lstm",
    }  # fmt: skip
    # config.MOVED_KEYS, and scenes.frame since it became model.frame
    assert MOVED_KEYS == {("model", "most_probable"): "evaluation", ("scenes", "frame"): "model"}
    # config.MODEL_TIME_SCENE_KEYS is gone: no key of [scenes] is the model's any more
    assert not hasattr(config_module, "MODEL_TIME_SCENE_KEYS")
    assert "frame" not in {f.name for f in dataclasses.fields(SECTIONS["scenes"])}


def test_every_model_key_is_architecture_implementation_or_free_in_fine_tuning() -> None:
    architecture = set(keys_with("architecture"))
    assert architecture == {
        "model.lanes", "model.feature_size", "model.heads", "model.n_mix",
        "model.second_attention", "model.decoder_hidden", "model.layer_norm",
        "model.input_scale_m", "model.means", "model.sigmas", "model.frame",
    }  # fmt: skip
    model = {f"model.{f.name}" for f in dataclasses.fields(ModelConfig)}
    assert architecture | INIT_FREE_MODEL_KEYS == model
    assert not architecture & INIT_FREE_MODEL_KEYS


@dataclasses.dataclass(frozen=True)
class _Misplaced:
    history: int = key(16, roles={"architecture"})


@dataclasses.dataclass(frozen=True)
class _Roleless:
    heads: int = key(8)


@pytest.mark.parametrize(
    ("section", "cls", "said"),
    [
        ("scenes", _Misplaced, r"scenes.history: \['architecture'\] is for \[model\] keys"),
        ("model", _Roleless, "model.heads: expected one role of"),
    ],
)
def test_a_role_in_the_wrong_place_fails_at_import(
    section: str, cls: type, said: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(config_module.SECTIONS, section, cls)
    with pytest.raises(TypeError, match=said):
        config_module._check_roles()


def test_the_reference_shows_every_keys_comment_and_roles() -> None:
    text = config_reference()
    rows = [line for line in text.splitlines() if line.startswith("| `")]
    assert len(rows) == sum(len(dataclasses.fields(cls)) for cls in SECTIONS.values())
    assert all(not line.endswith("|  |") for line in rows), "a key without its comment"
    assert (
        "| `frame` | one of 'world', 'ego_heading' | `'world'` |  | architecture | the model's "
        "frame: as recorded, or turned to the ego's heading (was `scenes.frame`, still read "
        "with a warning) |"
    ) in rows
    assert "| `lstm` | one of 'auto', 'fused', 'torch' | `'auto'` |  | implementation |" in text
    for f in dataclasses.fields(ModelConfig):
        assert roles_of(f), f.name
