"""The one table of indicators (``sammp_ext.metrics.registry``): every indicator the
accumulators produce is in it and every entry is produced, labelled and printed; the labels
are spelled nowhere else in the library; ``Scores`` and ``EvaluationResult`` keep the JSON
layout and read it back."""

from __future__ import annotations

import ast
import json
import math
from pathlib import Path

import numpy as np
import pytest

from sammp_ext.ablation.record import RunRecord
from sammp_ext.ablation.report import markdown_text
from sammp_ext.ablation.spec import Ablation, Variant
from sammp_ext.errors import DataError, SammpError
from sammp_ext.evaluation import EvaluationResult, ModelScores, format_table
from sammp_ext.metrics import GROUPS, MetricAccumulator, Scores
from sammp_ext.metrics.registry import INDICATORS, SET_INDICATORS, indicator_named
from sammp_ext.metrics.trajectory_set import TrajectorySetAccumulator
from tests.test_metrics import random_batch

ROOT = Path(__file__).resolve().parents[1]
NAMES = [i.name for i in INDICATORS]
SET_NAMES = [i.name for i in SET_INDICATORS]


def _accumulator() -> MetricAccumulator:
    acc = MetricAccumulator(horizons_s=(0.4, 1.0), keep_scenes=True)
    acc.update(**random_batch(np.random.default_rng(0), B=6, V=3, T=5, M=2))
    return acc


def test_the_accumulator_produces_exactly_the_tables_indicators() -> None:
    acc = _accumulator()
    out = acc.result(0.9, resamples=20)
    for group in GROUPS:
        assert [k for k in out[group] if k not in ("count", "ci_low", "ci_high")] == NAMES
        assert list(out[group]["ci_low"]) == list(out[group]["ci_high"]) == NAMES
        scores = acc.scores(group, 0.9, resamples=20, scene_sums=True)
        assert scores.names == tuple(NAMES)
        assert scores.scene_sums is not None
        assert set(scores.scene_sums) == {i.quantity for i in INDICATORS} | {"count"}
        assert [list(scores[n]) for n in NAMES] == [out[group][n] for n in NAMES]


def test_the_set_accumulator_produces_exactly_the_set_indicators() -> None:
    acc = TrajectorySetAccumulator((0.2, 0.4), rate_hz=5.0)
    errors = {k: np.ones((2, 2)) for k in ("min_de", "min_ade", "top_de")}
    acc.update(errors, np.ones((2, 2), bool), ego=np.array([True, False]), all=np.ones(2, bool))
    for group, row in acc.result().items():
        assert list(row) == SET_NAMES
        assert acc.scores(group).names == tuple(SET_NAMES)


def test_every_entry_is_labelled_and_named_once() -> None:
    for table in (INDICATORS, SET_INDICATORS):
        assert len({i.name for i in table}) == len(table)
        assert len({i.quantity for i in table}) == len(table)
        for ind in table:
            assert ind.label and ind.heading and ind.digits >= 0
            assert ind.accumulate in ("mean", "rmse", "rate")
            assert ind.format(math.nan) == "-" and ind.format(None) == "-"
            assert ind.format(1.0) == f"{1.0:.{ind.digits}f}"
    shared = set(NAMES) & set(SET_NAMES)
    assert shared == {"rmse", "fde", "mr"}
    for name in shared:  # the same indicator on a trajectory set: the same label and digits
        a, b = indicator_named(name), next(i for i in SET_INDICATORS if i.name == name)
        assert (a.label, a.heading, a.digits, a.accumulate) == (
            b.label,
            b.heading,
            b.digits,
            b.accumulate,
        )
    with pytest.raises(KeyError, match="expected one of mnll, rmse, fde, mr"):
        indicator_named("ade")


def test_the_labels_are_spelled_only_in_the_registry() -> None:
    labels = {i.label for i in (*INDICATORS, *SET_INDICATORS)}
    labels |= {i.title for i in (*INDICATORS, *SET_INDICATORS) if i.title}
    found = []
    for package in ("sammp_ext", "lanes"):
        for path in sorted((ROOT / package).rglob("*.py")):
            if path == ROOT / "sammp_ext" / "metrics" / "registry.py":
                continue
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.Constant) and node.value in labels:
                    found.append(f"{path.relative_to(ROOT)}:{node.lineno}: {node.value!r}")
    assert found == []


def _scores(values: dict[str, list[float]], ci: bool = False) -> Scores:
    low = {k: tuple(v - 0.5 for v in vs) for k, vs in values.items()} if ci else None
    high = {k: tuple(v + 0.5 for v in vs) for k, vs in values.items()} if ci else None
    return Scores({k: tuple(v) for k, v in values.items()}, low, high)


def _result(ci: bool = False, tracked: bool = True) -> EvaluationResult:
    forecast = {n: [1.0 + k, math.nan] for k, n in enumerate(NAMES)}
    sets = {n: [2.0 + k, 3.0] for k, n in enumerate(SET_NAMES)}
    run = ModelScores(
        "run",
        {g: _scores(forecast, ci) for g in GROUPS},
        {g: _scores(sets) for g in GROUPS} if tracked else {},
    )
    cv = ModelScores("cv", {g: _scores(forecast, ci) for g in GROUPS})
    return EvaluationResult(
        (0.5, 1.0), (run, cv), split="val", scenes=3, ci=0.9 if ci else 0.0, resamples=7 * ci
    )


def test_the_table_prints_every_entry_with_its_label_and_digits() -> None:
    text = format_table(_result(ci=True))
    assert "| indicator | model | 0.5 s | 1 s |" in text
    for ind in INDICATORS:
        assert f"| {ind.label} | run | {ind.format(1.0 + NAMES.index(ind.name))} [" in text
        assert f"| {ind.label} | cv |" in text
    for ind in SET_INDICATORS:
        assert f"| {ind.label} | run (OT) | {ind.format(2.0 + SET_NAMES.index(ind.name))} |" in text
    assert "90% percentile bootstrap interval over the 3 scenes (7 resamples)" in text
    assert "| - [-, -] |" in text  # NaN: nothing scored at 1 s


def test_the_ablation_report_has_a_section_per_indicator() -> None:
    record = RunRecord(
        variant="a",
        seed=0,
        params=1,
        train_s=1.0,
        epochs=1,
        steps=1,
        scenes=1,
        horizons_s=(5.0,),
        metrics={g: Scores({n: (1.0,) for n in NAMES}) for g in GROUPS},
        config={},
        evaluate={},
    )
    ablation = Ablation(
        path=Path("a.toml"),
        name="a",
        description="",
        base=Path("base.toml"),
        seeds=(0,),
        common=(),
        variants=(Variant("a", ()),),
    )
    from sammp_ext.ablation.report import summarize

    text = markdown_text(ablation, summarize(ablation, [record]), (5.0,), [])
    for ind in INDICATORS:
        assert f"## {ind.label}\n" in text
    assert RunRecord.from_json(json.loads(json.dumps(record.to_json()))) == record


def _legacy_as_json(result: EvaluationResult, group: str) -> dict[str, object]:
    """The JSON of the former EvaluationResult, spelled out from its nested string-keyed
    dicts (``rows[name][group][indicator]``, ``intervals``, ``trajectory_rows``)."""

    def fin(v: float) -> float | None:
        return v if math.isfinite(v) else None

    rows = {m.name: {k: [fin(v) for v in m.group(group)[k]] for k in NAMES} for m in result.models}
    out: dict[str, object] = {
        "horizons_s": [int(h) if float(h).is_integer() else h for h in result.horizons_s],
        "split": result.split,
        "group": group,
        "rows": rows,
    }
    if result.ci:
        out["ci"] = {"level": result.ci, "resamples": result.resamples, "over": "scenes"}
        for m in result.models:
            low, high = m.group(group).ci_low, m.group(group).ci_high
            assert low is not None and high is not None
            rows[m.name]["ci_low"] = {k: [fin(v) for v in low[k]] for k in NAMES}  # type: ignore[assignment]
            rows[m.name]["ci_high"] = {k: [fin(v) for v in high[k]] for k in NAMES}  # type: ignore[assignment]
    tracked = {
        m.name: {k: [fin(v) for v in m.tracked[group][k]] for k in SET_NAMES}  # type: ignore[index]
        for m in result.models
        if m.tracked
    }
    if tracked:
        out["trajectory_rows"] = tracked
    return out


@pytest.mark.parametrize("ci", [False, True])
@pytest.mark.parametrize("tracked", [False, True])
def test_the_json_keeps_its_layout_and_reads_back(ci: bool, tracked: bool) -> None:
    result = _result(ci, tracked)
    for group in GROUPS:
        text = json.dumps(result.as_json(group))
        assert text == json.dumps(_legacy_as_json(result, group))
        again = EvaluationResult.from_json(json.loads(text))
        assert json.dumps(again.as_json(group)) == text
        other = "all" if group == "ego" else "ego"
        with pytest.raises(SammpError, match=f"no scores for group '{other}'"):
            again.model("run").group(other)


def test_scores_refuse_inconsistent_parts() -> None:
    with pytest.raises(DataError, match="different numbers of horizons"):
        Scores({"mnll": (1.0,), "rmse": (1.0, 2.0)})
    with pytest.raises(DataError, match="both ci_low and ci_high"):
        Scores({"mnll": (1.0,)}, ci_low={"mnll": (0.0,)})
    with pytest.raises(KeyError, match="these scores hold mnll"):
        Scores({"mnll": (1.0,)})["rmse"]
    with pytest.raises(SammpError, match="two models of one name"):
        EvaluationResult((1.0,), (ModelScores("a", {}), ModelScores("a", {})))
    with pytest.raises(SammpError, match="no model 'b'"):
        EvaluationResult((1.0,), (ModelScores("a", {}),)).model("b")


def test_each_set_indicator_reads_its_own_entries() -> None:
    # min displacement, min mean displacement and the most probable one's displacement all
    # differ, so an indicator reading another's entries gives another number (worked by hand)
    errors = {
        "min_de": np.array([[1.0, 2.0], [3.0, 4.0]]),
        "min_ade": np.array([[0.5, 1.0], [1.5, 2.0]]),
        "top_de": np.array([[2.0, 3.0], [4.0, 6.0]]),
    }
    acc = TrajectorySetAccumulator((0.2, 0.4), rate_hz=5.0, miss_threshold_m=2.0)
    acc.update(errors, np.ones((2, 2), bool), ego=np.array([True, False]), all=np.ones(2, bool))
    out = acc.result()
    np.testing.assert_allclose(out["all"]["min_ade"], [1.0, 1.5])
    np.testing.assert_allclose(out["all"]["min_fde"], [2.0, 3.0])
    np.testing.assert_allclose(out["all"]["mr"], [0.5, 0.5])  # min_de > 2: agent 1 only
    np.testing.assert_allclose(out["all"]["rmse"], [math.sqrt(10.0), math.sqrt(22.5)])
    np.testing.assert_allclose(out["all"]["fde"], [3.0, 4.5])
    # the ego (agent 0): a min displacement of exactly 2 m is not a miss
    np.testing.assert_allclose(out["ego"]["min_ade"], [0.5, 1.0])
    np.testing.assert_allclose(out["ego"]["min_fde"], [1.0, 2.0])
    np.testing.assert_allclose(out["ego"]["mr"], [0.0, 0.0])
    np.testing.assert_allclose(out["ego"]["rmse"], [2.0, 3.0])
    np.testing.assert_allclose(out["ego"]["fde"], [2.0, 3.0])
