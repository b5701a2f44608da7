"""Rigid 2-D transforms (rotation + translation) and their least-squares fit.

NGSIM raw rows carry both Global_X/Y (state plane) and Local_X/Y; fitting global -> local
on them brings the CAD lane drawings into the local frame. On the I-80 sample the map is a
proper rotation (RMS residual 8.5 mm, lanes 1..6 land at increasing Local_X, i.e. left to
right): Local_X points right of the direction of travel and Local_Y along it, a right-handed
frame like the state plane. So reflections are not supported, and the fit rejects them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

import numpy as np

from lanes.centerline import Centerline


@dataclass(frozen=True)
class RigidTransform:
    """``p -> R(angle) p + translation``; ``angle`` [rad] counter-clockwise, translation [m]."""

    angle: float
    translation: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        t = np.asarray(self.translation, dtype=np.float64)
        if t.shape != (2,) or not np.isfinite(t).all() or not math.isfinite(self.angle):
            raise ValueError(
                f"RigidTransform: expected a finite angle and translation of shape (2,), "
                f"got {self.angle!r}, {self.translation!r}"
            )
        object.__setattr__(self, "angle", float(self.angle))
        object.__setattr__(self, "translation", (float(t[0]), float(t[1])))

    @property
    def rotation(self) -> np.ndarray:
        """(2, 2) rotation matrix."""
        c, s = math.cos(self.angle), math.sin(self.angle)
        return np.array([[c, -s], [s, c]])

    def apply(self, points: np.ndarray) -> np.ndarray:
        """``points`` (..., 2) -> (..., 2)."""
        pts = np.asarray(points, dtype=np.float64)
        return cast(np.ndarray, pts @ self.rotation.T + np.asarray(self.translation))

    def inverse(self) -> RigidTransform:
        back = -(self.rotation.T @ np.asarray(self.translation))
        return RigidTransform(-self.angle, (back[0], back[1]))

    def apply_centerline(self, centerline: Centerline) -> Centerline:
        """The same lane, its points mapped by this transform."""
        return Centerline.from_points(
            centerline.name, self.apply(centerline.points), centerline.lane_id
        )

    def residual_rms(self, src: np.ndarray, dst: np.ndarray) -> float:
        """RMS distance [m] between ``apply(src)`` and ``dst``, both (N, 2)."""
        src, dst = _pair(src, dst)
        return float(np.sqrt(np.mean(np.sum((self.apply(src) - dst) ** 2, axis=1))))


def _pair(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(src, dtype=np.float64)
    b = np.asarray(dst, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 2 or a.shape != b.shape or len(a) == 0:
        raise ValueError(f"expected src and dst of the same shape (N, 2), got {a.shape}, {b.shape}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("src and dst must be finite")
    return a, b


def fit_rigid_transform(src: np.ndarray, dst: np.ndarray) -> RigidTransform:
    """Least-squares rigid transform with ``apply(src) ~ dst``; src, dst (N, 2), N >= 2.

    In 2-D the Kabsch / Procrustes optimum over proper rotations has a closed form: with
    centred a_i, b_i, angle = atan2(sum a_i x b_i, sum a_i . b_i). Reflections are never
    returned (see the module docstring). Check the fit with ``residual_rms(src, dst)``.
    """
    a, b = _pair(src, dst)
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    a0, b0 = a - ca, b - cb
    if len(a) < 2 or not np.any(np.abs(a0) > 1e-12 * (1.0 + np.abs(ca))):
        raise ValueError("fit_rigid_transform: src needs at least 2 distinct points")
    dot = float(np.sum(a0 * b0))
    cross = float(np.sum(a0[:, 0] * b0[:, 1] - a0[:, 1] * b0[:, 0]))
    angle = math.atan2(cross, dot)
    c, s = math.cos(angle), math.sin(angle)
    t = cb - np.array([c * ca[0] - s * ca[1], s * ca[0] + c * ca[1]])
    return RigidTransform(angle, (t[0], t[1]))
