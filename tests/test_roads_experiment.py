"""The held-out experiment on generated roads: held-out groups, compared pairs, the run's seed
in an override, the seen roads' test split as a target, the networks' drivable areas, and a
tiny run end to end (simulated set -> caches -> 2 variants x 3 seeds -> scores once)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from needs_sumo import skip_without_sumo

from sammp_ext.config import load_config
from sammp_ext.errors import ConfigError
from sammp_ext.experiments.interaction import (
    POOLED,
    SEEN_TEST,
    VALIDATION,
    drivable_areas,
    held_out_config,
    load_interaction,
    run_config,
    run_interaction,
    seen_targets,
    training_config,
)

skip_without_sumo()

TRAIN = ["roundabout-0", "intersection-1"]
UNSEEN = ["winding-road-2", "ramp-merge-3"]


def _files(tmp_path: Path, extra: str = "") -> Path:
    """A repository-like folder: configs/roads/{tiny,exp}.toml (experiment paths are relative
    to the folder two above the file's)."""
    folder = tmp_path / "configs" / "roads"
    folder.mkdir(parents=True)
    (folder / "tiny.toml").write_text(
        'name = "t"\n'
        f'[data]\nsource = "sumo"\nraw = "{tmp_path}/sim"\ncache = "{tmp_path}/cache/roads"\n'
        f"locations = {json.dumps(TRAIN)}\n"
        '[simulation]\nscenario = "roads"\nroad_seeds = [0, 1, 2, 3]\nseconds = 120.0\n'
        "warmup_s = 30.0\n"
        "[scenes]\nrate_hz = 10.0\nhistory = 5\nfuture = 30\nsample_stride = 10\n"
        'neighbours = "radius"\nmax_vehicles = 6\nsplit = "ids"\n'
        "[lanes]\nbehind_m = 10.0\nahead_m = 40.0\npoints = 8\nmax_lanes = 4\n"
        '[model]\nframe = "ego_heading"\nfeature_size = 8\nheads = 2\nn_mix = 2\n'
        "decoder_hidden = 8\n"
        "[train]\nepochs = 1\nbatch_size = 8\nmax_batches_per_epoch = 2\nmax_val_batches = 1\n"
        "threads = 1\n"
    )
    (folder / "exp.toml").write_text(
        'config = "configs/roads/tiny.toml"\nout = "out"\n'
        f'held_out = [{{ name = "unseen", locations = {json.dumps(UNSEEN)} }}]\n'
        "seeds = [0, 1, 2]\ntrajectories = false\nmax_scenes = 64\n"
        "[variants.base.model]\nlanes = false\n[variants.lane.model]\nlanes = true\n" + extra
    )
    return folder / "exp.toml"


def test_held_out_groups_compare_pairs_and_the_seed_in_overrides(tmp_path: Path) -> None:
    path = _files(
        tmp_path,
        "[variants.tuned.model]\nlanes = true\n[variants.tuned.train]\n"
        'init = "runs/lane-s{seed}"\n',
    )
    experiment = load_interaction(path)
    assert experiment.held_out == {"unseen": tuple(UNSEEN)}
    assert experiment.held_out_locations == tuple(UNSEEN)
    assert experiment.compare == (("lane", "base"),)  # the default where both exist
    assert run_config(experiment, "tuned", 2).train.init == "runs/lane-s2"
    assert run_config(experiment, "tuned", 0).name == "tuned-s0"
    held = held_out_config(training_config(experiment), "unseen", UNSEEN)
    assert held.data.locations == tuple(UNSEEN)
    assert held.data.cache == f"{tmp_path}/cache/roads-unseen"
    text = path.read_text()
    path.write_text(text.replace("trajectories", 'compare = [["tuned", "lane"]]\ntrajectories'))
    assert load_interaction(path).compare == (("tuned", "lane"),)
    path.write_text(text.replace("trajectories", 'compare = [["tuned", "nope"]]\ntrajectories'))
    with pytest.raises(ConfigError, match="compare: expected pairs"):
        load_interaction(path)
    path.write_text(text + '[as_trained]\nlane = "elsewhere/lane-s{seed}"\n')
    with pytest.raises(ConfigError, match="as_trained: expected a table"):
        load_interaction(path)  # a name of a variant
    path.write_text(text + '[as_trained]\nother = "elsewhere/lane-s0"\n')
    with pytest.raises(ConfigError, match="as_trained: expected a table"):
        load_interaction(path)  # no {seed}
    path.write_text(text + '[as_trained]\nother = "elsewhere/lane-s{seed}"\n')
    other = load_interaction(path)
    assert other.run_dir("other", 1) == tmp_path / "elsewhere" / "lane-s1"
    assert other.run_dir("lane", 1) == other.out / "runs" / "lane-s1"
    path.write_text(text.replace('{ name = "unseen", locations', '{ title = "x", locations'))
    with pytest.raises(ConfigError, match="held_out: expected location names or tables"):
        load_interaction(path)
    leak = text.replace(json.dumps(UNSEEN), json.dumps([TRAIN[0]]))
    path.write_text(leak)
    with pytest.raises(ConfigError, match="none of them held out"):
        training_config(load_interaction(path))


def test_a_split_by_id_scores_the_seen_roads_test_split_too(tmp_path: Path) -> None:
    config = load_config(_files(tmp_path).parent / "tiny.toml")
    assert {k: v[1] for k, v in seen_targets(config).items()} == {
        VALIDATION: ("val",), SEEN_TEST: ("test",),
    }  # fmt: skip
    by_file = config.replace(**{"scenes.split": "files"})
    assert {k: v[1] for k, v in seen_targets(by_file).items()} == {VALIDATION: ("val",)}


@pytest.mark.slow
def test_the_roads_experiment_end_to_end(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    # the lane runs again, as a model trained elsewhere: scored as they are, equal to lane's
    experiment = load_interaction(
        _files(tmp_path, '[as_trained]\nlane-again = "out/runs/lane-s{seed}"\n')
    )
    assert experiment.models == ("base", "lane", "lane-again")
    result = run_interaction(experiment, jobs=1, progress=False)
    summary = json.loads((result.out / "results.json").read_text())
    assert set(summary["targets"]) == {VALIDATION, SEEN_TEST, "unseen"}
    unseen = summary["targets"]["unseen"]
    assert set(unseen) == {POOLED, *UNSEEN}  # a row per held-out road, and pooled
    assert set(summary["targets"][SEEN_TEST]) == {POOLED, *TRAIN}
    entry = unseen[POOLED]
    assert entry["lane"]["min_fde"][2]["n"] == 3 and "lane_minus_base" in entry
    assert entry["lane-again"]["mnll"] == entry["lane"]["mnll"]
    assert not (result.out / "runs" / "lane-again-s0").exists()  # scored, never trained
    # the drivable area of the networks: every ground-truth position on it, nearly
    assert all(v is not None and v < 0.02 for v in entry["cv"]["truth_off_road"])
    areas = drivable_areas(training_config(experiment), [*TRAIN, *UNSEEN, "nowhere"])
    assert set(areas) == {*TRAIN, *UNSEEN}
    text = (result.out / "results.md").read_text()
    assert "test split of the training locations" in text
    assert f"held-out unseen: {', '.join(UNSEEN)}" in text
    written = {p: p.stat().st_mtime_ns for p in (result.out / "scores").iterdir()}
    run_interaction(experiment, jobs=1, progress=False)
    assert {p: p.stat().st_mtime_ns for p in (result.out / "scores").iterdir()} == written


def _entry(values: list[float]) -> dict[str, object]:
    return {"values": values, "mean": sum(values) / 3, "low": 0.0, "high": 0.0, "n": 3}


def _location(fde: list[float], nll: float, count: float, cv: float) -> dict[str, object]:
    """One location's row as results.json holds it: the same values at every horizon."""
    model = {
        "min_fde": [_entry(fde)] * 3,
        "mnll": [_entry([nll, nll + 0.1, nll + 0.2])] * 3,
        "count": [_entry([count] * 3)] * 3,
    }
    baseline = {"min_fde": [cv] * 3, "mnll": [nll + 1.0] * 3, "count": [count] * 3}
    return {"base": model, "lane": model, "cv": baseline}


def _results(out: Path, world: bool) -> None:
    """A results.json as run_interaction writes it: seen roads roundabout-0 (100 egos),
    roundabout-4 (300) and intersection-1; unseen roundabout-1000 and intersection-1001;
    pooled rows minFDE 10 % (ego) or 50 % (world) worse unseen, MNLL +0.5 or +1.5 nats."""
    worse = 1.5 if world else 1.1
    seen = {
        POOLED: _location([1.0, 2.0, 4.0], 1.0, 500, 3.0),
        "roundabout-0": _location([1.0, 2.0, 4.0], 1.0, 100, 3.0),
        "roundabout-4": _location([3.0, 3.0, 3.0], 1.0, 300, 3.0),
        "intersection-1": _location([2.0, 2.0, 2.0], 1.0, 100, 3.0),
    }
    unseen = {
        POOLED: _location([worse, 2 * worse, 4 * worse], 1.0 + (worse - 1) * 5, 500, 3.3),
        "roundabout-1000": _location([1.5, 3.0, 6.0], 1.0, 200, 3.3),
        "intersection-1001": _location([2.0, 2.0, 2.0], 1.0, 300, 3.3),
    }
    out.mkdir(parents=True)
    summary = {"targets": {VALIDATION: {}, SEEN_TEST: seen, "unseen": unseen}}
    (out / "results.json").write_text(json.dumps(summary))


def test_the_unseen_report_takes_each_seeds_gap(tmp_path: Path) -> None:
    """Gaps per seed against hand-worked values: minFDE 10 % worse for every seed (an
    interval of width 0), MNLL +0.5 nats; the ego-heading frame's gap minus the world's."""
    from sammp_ext.cli import main

    ego = _files(tmp_path)
    world = ego.with_name("world.toml")
    world.write_text(
        ego.read_text().replace('lanes = false\n', 'lanes = false\nframe = "world"\n')
        .replace('lanes = true\n', 'lanes = true\nframe = "world"\n')
        .replace('out = "out"', 'out = "out-world"')
    )  # fmt: skip
    _results(tmp_path / "out", world=False)
    _results(tmp_path / "out-world", world=True)
    assert main(["unseen", str(ego), str(world), "--out", str(tmp_path / "report")]) == 0
    summary = json.loads((tmp_path / "report" / "unseen.json").read_text())
    gaps = summary["experiments"]["exp"]["models"]["base"]
    assert gaps["min_fde"]["gap"][2]["values"] == pytest.approx([0.1, 0.1, 0.1])
    assert gaps["min_fde"]["gap"][2]["low"] == pytest.approx(0.1)
    assert gaps["mnll"]["gap"][0]["values"] == pytest.approx([0.5, 0.5, 0.5])
    cv = summary["experiments"]["exp"]["models"]["cv"]["min_fde"]["gap"][0]
    assert cv["values"] == pytest.approx([0.1])  # 3.3 / 3.0 - 1, one value
    # a family's roads pooled by their egos: seen roundabouts (100 [1, 2, 4] + 300 [3, 3, 3])
    # / 400 = [2.5, 2.75, 3.25], unseen [1.5, 3, 6]
    family = summary["experiments"]["exp"]["families"]["roundabout"]["base"]["min_fde"][0]
    assert family["values"] == pytest.approx([1.5 / 2.5 - 1, 3 / 2.75 - 1, 6 / 3.25 - 1])
    same = summary["experiments"]["exp"]["families"]["intersection"]["lane"]["min_fde"][0]
    assert same["values"] == pytest.approx([0.0, 0.0, 0.0])
    assert summary["experiments"]["exp"]["roads"] == len(TRAIN)
    assert summary["experiments"]["world"]["frame"] == "world"
    diff = summary["ego_minus_world"][str(len(TRAIN))]["base"]["min_fde"][2]
    assert diff["diff"] == pytest.approx(0.1 - 0.5)
    assert "cv" not in summary["ego_minus_world"][str(len(TRAIN))]
    assert (tmp_path / "report" / "unseen.png").stat().st_size > 0
    assert "+10.0 ± 0.0 %*" in (tmp_path / "report" / "unseen.md").read_text()
