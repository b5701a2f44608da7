"""The ablation report's comparison with the first variant: Welch's t-test over seeds,
against scipy on hand-made records."""

from __future__ import annotations

import pytest
from scipy import stats

from sammp_ext.ablation.record import RunRecord
from sammp_ext.ablation.report import welch_table


def _record(variant: str, seed: int, mnll: float, rmse: float) -> RunRecord:
    metrics = {"ego": {"mnll": [mnll], "rmse": [rmse], "fde": [0.0], "mr": [0.0]}}
    return RunRecord(
        variant=variant,
        seed=seed,
        params=1,
        train_s=1.0,
        epochs=1,
        steps=1,
        scenes=1,
        horizons_s=(5.0,),
        metrics=metrics,
        config={},
        evaluate={},
    )


def test_welch_over_seeds_as_scipy_and_marked_below_005() -> None:
    base = [2.0, 2.1, 1.9]
    far = [3.0, 3.2, 3.1]  # clearly worse
    near = [2.05, 1.95, 2.2]  # within the spread
    records = [_record("base", s, v, 1.0 + v) for s, v in enumerate(base)]
    records += [_record("far", s, v, 1.0 + v) for s, v in enumerate(far)]
    records += [_record("near", s, v, 1.0 + v) for s, v in enumerate(near)]
    records.append(_record("lonely", 0, 9.0, 9.0))
    table = welch_table(records, ["base", "far", "near", "lonely"], (5.0,))
    p_far = stats.ttest_ind(far, base, equal_var=False).pvalue
    p_near = stats.ttest_ind(near, base, equal_var=False).pvalue
    lines = {line.split(" | ")[0].strip("| "): line for line in table.splitlines()[2:]}
    assert f"+1.10 (p {p_far:.2f})*" in lines["far"]
    assert f"(p {p_near:.2f}) |" in lines["near"] and "*" not in lines["near"]
    assert lines["lonely"].count("| -") == 2  # one seed: no test
    assert p_far < 0.05 < p_near
    assert "variant - base" in table.splitlines()[0]


@pytest.mark.parametrize("level", [0.001])
def test_the_level_is_the_threshold(level: float) -> None:
    records = [_record("a", s, v, v) for s, v in enumerate([1.0, 1.1, 0.9])]
    records += [_record("b", s, v, v) for s, v in enumerate([1.5, 1.6, 1.4])]
    p = stats.ttest_ind([1.5, 1.6, 1.4], [1.0, 1.1, 0.9], equal_var=False).pvalue
    assert level < p < 0.05
    assert "*" not in welch_table(records, ["a", "b"], (5.0,), level=level)
    assert "*" in welch_table(records, ["a", "b"], (5.0,))
