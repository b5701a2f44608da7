"""``sammp-ext stats``: statistics of one dataset, or two compared, as a markdown table, JSON
and a figure.

``run_stats(config, data, against=...)`` reads both datasets (``load_recordings_for_stats``),
computes their statistics (``traffic_stats``) and comparison (``compare_stats``), and with
``out`` writes ``stats.json``, ``stats.md``, ``stats.png`` and the resolved ``config.toml``
(each atomically). ``StatsResult.table()`` is the markdown the command prints,
``StatsResult.as_json()`` its JSON.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np

from sammp_ext.config import Config, write_config
from sammp_ext.errors import ConfigError
from sammp_ext.io import atomic_write_text, check_output
from sammp_ext.stats.compare import compare_stats
from sammp_ext.stats.load import load_recordings_for_stats
from sammp_ext.stats.traffic import (
    BAND_ORIGINS,
    DISTRIBUTIONS,
    SCALARS,
    UNITS,
    TrafficStats,
    traffic_stats,
)

JSON_FILE = "stats.json"
TABLE_FILE = "stats.md"
FIGURE_FILE = "stats.png"


def _fmt(value: float) -> str:
    """A number for the table: about 3 significant digits, at most 3 decimals; '-' for NaN."""
    if value is None or not math.isfinite(value):
        return "-"
    a = abs(value)
    if a >= 1000 or (a == int(a) and a >= 1):
        return f"{value:,.0f}"
    if a >= 100:
        return f"{value:.0f}"
    if a >= 10:
        return f"{value:.1f}"
    if a >= 1:
        return f"{value:.2f}"
    if a < 0.0005:
        return "0.00"
    return f"{value:.3f}"


def _plain(value: Any) -> Any:
    """JSON-safe: NaN and infinities become null, numpy scalars Python numbers."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def summary(stats: TrafficStats) -> dict[str, Any]:
    """JSON-ready summary of one dataset: per distribution n, mean, std, p10, p50, p90; the
    scalars; the parameters."""
    distributions = {}
    for name in DISTRIBUTIONS:
        values = stats.distributions[name]
        p10, p50, p90 = stats.percentiles(name)
        empty = len(values) == 0
        distributions[name] = {
            "unit": UNITS[name],
            "n": len(values),
            "mean": math.nan if empty else float(values.mean()),
            "std": math.nan if empty else float(values.std()),
            "p10": p10,
            "p50": p50,
            "p90": p90,
        }
    return cast(
        dict[str, Any],
        _plain(
            {
                "name": stats.name,
                "distributions": distributions,
                "scalars": dict(stats.scalars),
                "params": stats.params,
            }
        ),
    )


@dataclass(frozen=True, eq=False)
class StatsResult:
    """What ``sammp-ext stats`` computed: ``data`` and, with ``--against``, ``against`` and
    ``comparison`` (``compare_stats(data, against)``); ``files`` written with ``out``."""

    data: TrafficStats
    against: TrafficStats | None = None
    comparison: dict[str, dict[str, float]] | None = None
    files: tuple[Path, ...] = field(default=())

    def as_json(self) -> dict[str, Any]:
        return {
            "data": summary(self.data),
            "against": None if self.against is None else summary(self.against),
            "comparison": None if self.comparison is None else _plain(self.comparison),
        }

    def table(self) -> str:
        return stats_table(self.data, self.against, self.comparison)


def stats_table(
    data: TrafficStats,
    against: TrafficStats | None = None,
    comparison: dict[str, dict[str, float]] | None = None,
) -> str:
    """Markdown: per distribution n and p10 / p50 / p90 of DATA (and OTHER, with the KS
    distance and p-value), then the scalars (and their relative error (DATA - OTHER) /
    OTHER)."""

    def pct(stats: TrafficStats, name: str) -> str:
        return " / ".join(_fmt(v) for v in stats.percentiles(name))

    lines = [f"DATA: {data.name}" + ("" if against is None else f"; OTHER: {against.name}")]
    if against is not None and _lanes(data) != _lanes(against):
        lines.append(f"lanes: DATA {_lanes(data)}; OTHER {_lanes(against)}")
    lines.append("")
    if against is None:
        lines += ["| statistic | unit | n | p10 / p50 / p90 |", "|---|---|---:|---:|"]
    else:
        lines += [
            "| statistic | unit | DATA n | DATA p10 / p50 / p90 | OTHER n | OTHER p10 / p50 / p90 "
            "| KS | p |",
            "|---|---|---:|---:|---:|---:|---:|---:|",
        ]
    for name in DISTRIBUTIONS:
        row = f"| {name} | {UNITS[name]} | {len(data.distributions[name]):,} | {pct(data, name)} |"
        if against is not None:
            ks = (comparison or {}).get(name, {})
            row += (
                f" {len(against.distributions[name]):,} | {pct(against, name)} "
                f"| {_fmt(ks.get('ks', math.nan))} | {ks.get('p', math.nan):.2g} |"
            )
        lines.append(row)
    lines.append("")
    if against is None:
        lines += ["| scalar | unit | value |", "|---|---|---:|"]
    else:
        lines += [
            "| scalar | unit | DATA | OTHER | relative error |",
            "|---|---|---:|---:|---:|",
        ]
    for name in SCALARS:
        row = f"| {name} | {UNITS[name]} | {_fmt(data.scalars[name])} |"
        if against is not None:
            rel = (comparison or {}).get(name, {}).get("relative_error", math.nan)
            shown = f"{rel:+.1%}" if math.isfinite(rel) else "-"
            row += f" {_fmt(against.scalars[name])} | {shown} |"
        lines.append(row)
    return "\n".join(lines)


def _lanes(stats: TrafficStats) -> str:
    """A dataset's lane settings, as the table names them: "auto, 3.7 m bands from min"."""
    params = stats.params
    origin = params["band_origin"]
    where = origin if isinstance(origin, str) else f"{origin:g} m"
    return f"{params['lane_source']}, {params['lane_width_m']:g} m bands from {where}"


def parse_band_origin(value: float | str) -> float | str:
    """``"min"``, ``"fit"`` or a number of metres (also given as text, as on the command
    line); a ``ConfigError`` otherwise."""
    if not isinstance(value, str) or value in BAND_ORIGINS:
        return value
    try:
        number = float(value)
    except ValueError:
        number = math.nan
    if not math.isfinite(number):
        raise ConfigError(
            f"band origin {value!r}: expected {' or '.join(BAND_ORIGINS)} or a number of metres"
        )
    return number


def run_stats(
    config: Config,
    data: str | Path,
    *,
    against: str | Path | None = None,
    against_source: str | None = None,
    thin: int = 1,
    against_thin: int = 1,
    lane_source: str = "auto",
    band_origin: float | str = "min",
    lane_width_m: float | None = None,
    against_lane_source: str | None = None,
    against_band_origin: float | str | None = None,
    against_lane_width_m: float | None = None,
    seed: int = 0,
    out: str | Path | None = None,
) -> StatsResult:
    """Statistics of ``data`` (and ``against``, compared) read with ``config``'s ``[data]``
    section (``against_source`` replaces ``data.source`` for ``against``); with ``out`` the
    files of the module doc.

    Each dataset has its own lane settings: ``data``'s are ``lane_source``, ``band_origin``
    and ``lane_width_m`` (default ``config.lanes.lane_width_m``), ``against``'s the
    ``against_`` ones, each defaulting to ``data``'s (two roads with lanes of different
    widths are compared with bands of each one's width)."""
    if out is not None:
        check_output(out, "--out", folder=True)  # before the statistics are computed
    width = config.lanes.lane_width_m if lane_width_m is None else lane_width_m
    options: dict[str, Any] = {
        "lane_source": lane_source,
        "band_origin": parse_band_origin(band_origin),
        "lane_width_m": width,
        "seed": seed,
    }
    other: dict[str, Any] = {
        "lane_source": lane_source if against_lane_source is None else against_lane_source,
        "band_origin": options["band_origin"]
        if against_band_origin is None
        else parse_band_origin(against_band_origin),
        "lane_width_m": width if against_lane_width_m is None else against_lane_width_m,
        "seed": seed,
    }
    a = traffic_stats(
        load_recordings_for_stats(data, config=config), thin=thin, name=str(data), **options
    )
    b = comparison = None
    if against is not None:
        recordings = load_recordings_for_stats(against, config=config, source=against_source)
        b = traffic_stats(recordings, thin=against_thin, name=str(against), **other)
        comparison = compare_stats(a, b)
    result = StatsResult(a, b, comparison)
    if out is None:
        return result
    out = Path(out)
    from sammp_ext.stats.figure import plot_stats

    files = [out / JSON_FILE, out / TABLE_FILE, out / FIGURE_FILE]
    atomic_write_text(files[0], json.dumps(result.as_json(), indent=2) + "\n")
    atomic_write_text(files[1], result.table() + "\n")
    labels = [f"DATA: {Path(data).name}"]
    if b is not None:
        labels.append(f"OTHER: {Path(str(against)).name}")
    plot_stats([a] if b is None else [a, b], files[2], labels=labels)
    files.append(write_config(config, out))
    return StatsResult(a, b, comparison, tuple(files))
