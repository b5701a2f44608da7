"""Comparing two ``TrafficStats``: two-sample Kolmogorov-Smirnov per distribution, relative
error per scalar.

``compare_stats(a, b)`` returns, per distribution, ``{"ks": D, "p": p-value}`` of
``scipy.stats.ks_2samp(a, b)`` (the largest distance between the two empirical CDFs, 0 =
identical, 1 = disjoint; NaN when either side has no sample), and per scalar ``{"a": .., "b":
.., "relative_error": (a - b) / b}`` (NaN when ``b`` is 0 or NaN). ``b`` is the reference
(the real data when calibrating a simulation ``a``).

With hundreds of thousands of samples every p-value is tiny for any visible difference:
the KS distance is the measure to read, the p-value says whether a small one could be
chance. Samples of one dataset are not independent (consecutive frames of one vehicle),
so p-values are optimistic.
"""

from __future__ import annotations

import math

from sammp_ext.stats.traffic import DISTRIBUTIONS, SCALARS, TrafficStats


def compare_stats(a: TrafficStats, b: TrafficStats) -> dict[str, dict[str, float]]:
    """KS distance and p-value per distribution, values and relative error per scalar."""
    from scipy.stats import ks_2samp

    out: dict[str, dict[str, float]] = {}
    for name in DISTRIBUTIONS:
        sa, sb = a.distributions[name], b.distributions[name]
        if len(sa) == 0 or len(sb) == 0:
            out[name] = {"ks": math.nan, "p": math.nan}
            continue
        result = ks_2samp(sa, sb)
        out[name] = {"ks": float(result.statistic), "p": float(result.pvalue)}
    for name in SCALARS:
        va, vb = float(a.scalars[name]), float(b.scalars[name])
        rel = (va - vb) / vb if vb != 0 and math.isfinite(vb) else math.nan
        out[name] = {"a": va, "b": vb, "relative_error": rel}
    return out
