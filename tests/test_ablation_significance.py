"""The ablation report's comparison with the first variant: Welch's t-test over seeds
against scipy, and the paired scene-bootstrap interval that a difference must also survive,
on hand-made records."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from sammp_ext.ablation.record import RunRecord
from sammp_ext.ablation.report import compare, p_text, significance_table
from sammp_ext.metrics import Scores


def _record(variant: str, seed: int, mnll: float, rmse: float) -> RunRecord:
    metrics = {"ego": Scores({"mnll": (mnll,), "rmse": (rmse,), "fde": (0.0,), "mr": (0.0,)})}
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
    table = significance_table(records, ["base", "far", "near", "lonely"], (5.0,))
    p_far = stats.ttest_ind(far, base, equal_var=False).pvalue
    p_near = stats.ttest_ind(near, base, equal_var=False).pvalue
    lines = {line.split(" | ")[0].strip("| "): line for line in table.splitlines()[2:]}
    assert f"+1.10 ({p_text(p_far)})*" in lines["far"]
    assert f"({p_text(p_near)}) |" in lines["near"] and "*" not in lines["near"]
    assert lines["lonely"].count("| -") == 2  # one seed: no test
    assert p_far < 0.05 < p_near
    assert "variant - base" in table.splitlines()[0]


def test_the_p_value_is_welchs_not_students() -> None:
    """Three close seeds against six spread ones: Student's pooled variance gives p 0.27,
    Welch's 0.14; ``compare`` gives scipy's Welch p to rounding (1e-12 relative: the same
    formula in double precision) and the difference of the seed means."""
    base = [2.0, 2.02, 1.98]
    wide = [2.6, 1.4, 3.1, 1.9, 2.9, 3.3]
    records = [_record("base", s, v, v) for s, v in enumerate(base)]
    records += [_record("wide", s, v, v) for s, v in enumerate(wide)]
    welch = stats.ttest_ind(wide, base, equal_var=False).pvalue
    student = stats.ttest_ind(wide, base, equal_var=True).pvalue
    assert abs(welch - student) > 0.1  # the two tests differ clearly on these samples
    (cell,) = compare(records, "base", "wide", "mnll", (5.0,))
    assert cell is not None
    assert cell.p == pytest.approx(welch, rel=1e-12)
    assert cell.difference == pytest.approx(np.mean(wide) - np.mean(base), rel=1e-12)
    assert not cell.significant
    table = significance_table(records, ["base", "wide"], (5.0,))
    assert f"({p_text(welch)})" in table and p_text(welch) != p_text(student)


@pytest.mark.parametrize("level", [0.001])
def test_the_level_is_the_threshold(level: float) -> None:
    records = [_record("a", s, v, v) for s, v in enumerate([1.0, 1.1, 0.9])]
    records += [_record("b", s, v, v) for s, v in enumerate([1.5, 1.6, 1.4])]
    p = stats.ttest_ind([1.5, 1.6, 1.4], [1.0, 1.1, 0.9], equal_var=False).pvalue
    assert level < p < 0.05
    assert "*" not in significance_table(records, ["a", "b"], (5.0,), level=level)
    assert "*" in significance_table(records, ["a", "b"], (5.0,))


def _sums(rng: np.random.Generator, nll: np.ndarray, shift: float, noise: float) -> dict:
    """Per-scene sums of one run on S scenes of one entry each: NLL ``nll + shift + noise``."""
    run = nll + shift + rng.normal(0.0, noise, size=nll.shape)
    return {"nll": run, "sq_err": run**2, "err": run, "miss": run * 0, "count": np.ones_like(run)}


def test_a_difference_must_also_survive_the_scene_interval() -> None:
    """Seeds agree (p < 0.05) in both comparisons; only the one whose shift is large against
    the scenes' spread of the paired difference keeps its *."""
    rng = np.random.default_rng(0)
    nll = rng.normal(2.0, 1.0, size=(200, 1))  # shared per-scene difficulty
    seed_means = {"a": [2.0, 2.01, 1.99], "clear": [2.5, 2.51, 2.49], "noisy": [2.03, 2.04, 2.02]}
    records, sums = [], {}
    for variant, means in seed_means.items():
        for seed, mean in enumerate(means):
            records.append(_record(variant, seed, mean, mean + 1.0))
            noise = 0.05 if variant != "noisy" else 3.0  # noisy: scenes disagree widely
            sums[variant, seed] = _sums(rng, nll, mean - 2.0, noise)
    table = significance_table(records, ["a", "clear", "noisy"], (5.0,), sums)
    lines = {line.split(" | ")[0].strip("| "): line for line in table.splitlines()[2:]}
    mnll_clear, mnll_noisy = lines["clear"].split(" | ")[1], lines["noisy"].split(" | ")[1]
    assert mnll_clear.endswith(")*") and "[+0.5" in mnll_clear
    assert stats.ttest_ind(seed_means["noisy"], seed_means["a"], equal_var=False).pvalue < 0.05
    assert not mnll_noisy.endswith("*") and ", [-" in mnll_noisy  # the interval holds 0
    # without the scene sums the same seeds mark both
    seeds_only = significance_table(records, ["a", "clear", "noisy"], (5.0,))
    assert seeds_only.splitlines()[3].split(" | ")[1].endswith(")*")
