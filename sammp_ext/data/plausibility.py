"""Physically plausible tracks: speeds and accelerations against limits, reported by
``prepare`` with counts and examples (``--strict`` refuses them), and the units hint.

Speeds are displacements over one second (``round(hz)`` frames), accelerations the changes
of those speeds over one second, so that position noise (NGSIM's, a tracker's) does not
pass for motion: per-frame differences of 0.1 m noise at 10 Hz alone are 1 m/s and
10 m/s^2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sammp_ext.data.schema import Recording

EXAMPLES = 3


@dataclass(frozen=True)
class Limits:
    """Above these, a track is not a road vehicle's: ``max_speed_m_s`` (70 m/s = 252 km/h)
    and ``max_accel_m_s2`` (15 m/s^2, 1.5 g)."""

    max_speed_m_s: float = 70.0
    max_accel_m_s2: float = 15.0


DEFAULT_LIMITS = Limits()


@dataclass(frozen=True)
class PlausibilityReport:
    """One recording's check: ``speeds`` one-second speeds measured, ``too_fast`` and
    ``too_sharp`` those above the limits, with up to ``EXAMPLES`` (vehicle, frame, value)
    each, and the median and 95th percentile speed of the moving samples (> 1 m/s)."""

    recording: str
    speeds: int
    too_fast: int
    fast_examples: tuple[tuple[int, int, float], ...]
    accelerations: int
    too_sharp: int
    sharp_examples: tuple[tuple[int, int, float], ...]
    median_speed_m_s: float
    p95_speed_m_s: float
    limits: Limits

    @property
    def ok(self) -> bool:
        return self.too_fast == 0 and self.too_sharp == 0 and self.units_hint() is None

    def units_hint(self) -> str | None:
        """The fastest road traffic (95th percentile of the moving samples) stays below
        about 55 m/s; far above that, with a plausible value in feet, the positions were
        feet read as metres."""
        fast, median = self.p95_speed_m_s, self.median_speed_m_s
        if fast > 55 and 10 <= fast * 0.3048 <= 55:
            return (
                f"looks like feet: median speed {median:.0f} m/s and 95th percentile "
                f"{fast:.0f} m/s, {median * 0.3048:.0f} and {fast * 0.3048:.0f} m/s if the "
                "positions were feet (give --units ft)"
            )
        return None

    def problems(self) -> list[str]:
        """One line per finding, with counts and examples."""

        def shown(examples: tuple[tuple[int, int, float], ...], unit: str) -> str:
            return ", ".join(f"vehicle {v} at frame {f}: {x:.0f} {unit}" for v, f, x in examples)

        out = []
        if self.too_fast:
            out.append(
                f"recording {self.recording!r}: {self.too_fast} of {self.speeds} one-second "
                f"speeds above {self.limits.max_speed_m_s:g} m/s "
                f"({shown(self.fast_examples, 'm/s')})"
            )
        if self.too_sharp:
            out.append(
                f"recording {self.recording!r}: {self.too_sharp} of {self.accelerations} "
                f"accelerations above {self.limits.max_accel_m_s2:g} m/s^2 "
                f"({shown(self.sharp_examples, 'm/s^2')})"
            )
        hint = self.units_hint()
        if hint:
            out.append(f"recording {self.recording!r}: {hint}")
        return out


def _lagged(vehicle: np.ndarray, frame: np.ndarray, lag: int) -> tuple[np.ndarray, np.ndarray]:
    """Row pairs (i, i + k) of one vehicle exactly ``lag`` frames apart (rows sorted by
    vehicle and frame), k = ``lag`` rows ahead: the common case of gap-free tracks."""
    if len(frame) <= lag:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty
    i = np.arange(len(frame) - lag)
    j = i + lag
    keep = (vehicle[i] == vehicle[j]) & (frame[j] - frame[i] == lag)
    return i[keep], j[keep]


def check_recording(recording: Recording, limits: Limits = DEFAULT_LIMITS) -> PlausibilityReport:
    """Speeds and accelerations of ``recording``'s tracks against ``limits``."""
    t = recording.tracks
    vehicle = t["vehicle_id"].to_numpy()
    frame = t["frame"].to_numpy()
    xy = np.stack([t["x"].to_numpy(), t["y"].to_numpy()], axis=1)
    lag = max(1, round(recording.hz))
    dt = lag / recording.hz
    i, j = _lagged(vehicle, frame, lag)
    speed = np.full(len(frame), np.nan)
    speed[i] = np.linalg.norm(xy[j] - xy[i], axis=1) / dt
    a, b = _lagged(vehicle, frame, lag)  # speeds one second apart
    both = np.isfinite(speed[a]) & np.isfinite(speed[b])
    a, b = a[both], b[both]
    accel = np.abs(speed[b] - speed[a]) / dt

    def examples(rows: np.ndarray, values: np.ndarray) -> tuple[tuple[int, int, float], ...]:
        top = np.argsort(-values)[:EXAMPLES]
        return tuple((int(vehicle[rows[k]]), int(frame[rows[k]]), float(values[k])) for k in top)

    fast = speed[i] > limits.max_speed_m_s
    sharp = accel > limits.max_accel_m_s2
    moving = speed[i][speed[i] > 1.0]
    return PlausibilityReport(
        recording=recording.name,
        speeds=len(i),
        too_fast=int(fast.sum()),
        fast_examples=examples(i[fast], speed[i][fast]),
        accelerations=len(a),
        too_sharp=int(sharp.sum()),
        sharp_examples=examples(a[sharp], accel[sharp]),
        median_speed_m_s=float(np.median(moving)) if len(moving) else 0.0,
        p95_speed_m_s=float(np.percentile(moving, 95)) if len(moving) else 0.0,
        limits=limits,
    )
