"""Forecasts from recent tracks with a trained run: ``Forecaster`` and the ``Forecast`` it returns.

``Forecaster.from_checkpoint(run)`` loads a run folder or checkpoint (weights only);
``predict(tracks)`` takes the recent positions of any number of vehicles in world
coordinates [m] and returns every vehicle's mixture sequence and OT trajectories, in the same
world frame. Inside, the scene is built as the training data are: positions relative to the
ego's current position, no rotation; ``scenes.history`` points at ``scenes.rate_hz``; for the
lane variant the lane windows of the run's ``[lanes]`` section around the ego. See
docs/forecasting.md.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TypeAlias

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from lanes import Centerline
from lanes.window import LaneWindows
from sammp_ext.config import Config
from sammp_ext.data.batch import SceneBatch, lane_window_batch, one_scene_batch
from sammp_ext.data.recent import checked_tracks_table, histories_at, read_tracks_file_recording
from sammp_ext.data.scenes import frame_step
from sammp_ext.errors import DataError
from sammp_ext.inference.track import TRAJECTORY_SCHEMA, TrackedBatch, track_batch, tracked_rows
from sammp_ext.io import atomic_path
from sammp_ext.models import SAMMP
from sammp_ext.runs.loading import load_model
from sammp_ext.runs.pretrained import pretrained_path
from sammp_ext.trajectories import TrackingParams, Trajectories, TrajectoryBatch

Tracks: TypeAlias = np.ndarray | pa.Table | str | Path


@dataclass(frozen=True)
class Forecast:
    """The forecast of V vehicles at one time, in the world frame of the input [m].

    ``vehicle_ids`` (V,) int64; ``mixtures`` (V, T, M, 6) float64 in the canonical mixture
    format (``sammp_ext.mixture``); ``trajectories`` the OT trajectories, agent i =
    vehicle i; ``ego`` the index of the vehicle the scene was centred on, ``origin`` (2,) its
    current position; ``t0`` the frame of the current time (0 for arrays without one);
    ``rate_hz`` the forecast rate (step k is ``(k + 1) / rate_hz`` s ahead); ``batch`` the
    model's input (ego-centred, one scene: ``sammp_ext.plots.Scene.from_batch`` draws it).
    """

    vehicle_ids: np.ndarray
    mixtures: np.ndarray
    trajectories: TrajectoryBatch
    ego: int
    origin: np.ndarray
    t0: int
    rate_hz: float
    batch: SceneBatch

    def __len__(self) -> int:
        return len(self.vehicle_ids)

    def index_of(self, vehicle_id: int) -> int:
        """The index of a vehicle id; ``DataError`` if it is not in the forecast."""
        hits = np.flatnonzero(self.vehicle_ids == vehicle_id)
        if not len(hits):
            raise DataError(f"forecast: no vehicle {vehicle_id}; it holds {self.vehicle_ids}")
        return int(hits[0])

    def trajectories_of(self, vehicle_id: int) -> Trajectories:
        """One vehicle's trajectories (world frame), most probable first."""
        return self.trajectories[self.index_of(vehicle_id)]

    def table(self) -> pa.Table:
        """One row per (vehicle, trajectory, step) in the table ``sammp-ext track`` writes
        (``sammp_ext.inference.track.TRAJECTORY_SCHEMA``), world frame; ``scene_id`` is
        ``t0``."""
        v = len(self)
        slots = np.stack([np.zeros(v, dtype=np.int64), np.arange(v)], axis=1)
        world = dataclasses.replace(
            self.batch,
            origin=torch.zeros_like(self.batch.origin),
            scene_id=torch.tensor([self.t0], dtype=torch.long),
        )
        return tracked_rows(TrackedBatch(self.trajectories, slots), world, self.rate_hz)


def write_forecast(forecast: Forecast, out: str | Path) -> Path:
    """Write ``forecast.table()`` to ``out`` (parquet, zstd, atomically); returns the path."""
    out = Path(out)
    with atomic_path(out) as tmp:
        pq.write_table(forecast.table(), tmp, compression="zstd")
    return out


def _check_points(points: np.ndarray, mask: np.ndarray | None, ids: np.ndarray) -> np.ndarray:
    """``(V, H)`` validity of ``points`` (V, H, 2); ``DataError`` on a bad shape or value."""
    v, h, _ = points.shape
    if mask is None:
        valid = np.ones((v, h), dtype=bool)
    else:
        valid = np.asarray(mask)
        if valid.dtype != np.bool_ or valid.shape != (v, h):
            raise DataError(
                f"tracks: mask: expected a bool array (V, H) = {(v, h)}, "
                f"got {valid.dtype} {valid.shape}"
            )
    bad = valid & ~np.isfinite(points).all(axis=-1)
    if bad.any():
        i, k = (int(a) for a in np.argwhere(bad)[0])
        raise DataError(
            f"tracks: vehicle {int(ids[i])} (row {i}), history point {k}: {points[i, k]} is not "
            "finite; mark missing points False in mask instead"
        )
    missing = np.flatnonzero(~valid[:, -1])
    if len(missing):
        i = int(missing[0])
        raise DataError(
            f"tracks: vehicle {int(ids[i])} (row {i}) has no current position (the last "
            "history point, at t0, is masked); every vehicle of a scene must be present at t0"
        )
    return valid


def _vehicle_ids(ids: Sequence[int] | np.ndarray | None, v: int) -> np.ndarray:
    if ids is None:
        return np.arange(v, dtype=np.int64)
    out = np.asarray(ids)
    if out.shape != (v,) or not np.issubdtype(out.dtype, np.integer):
        raise DataError(
            f"tracks: vehicle_ids: expected {v} integers (one per vehicle), got "
            f"{out.dtype} {out.shape}"
        )
    uniq, counts = np.unique(out, return_counts=True)
    if (counts > 1).any():
        raise DataError(f"tracks: vehicle_ids: id {int(uniq[counts > 1][0])} appears twice")
    return out.astype(np.int64)


class Forecaster:
    """A trained model ready to forecast from world-coordinate tracks (see the module doc)."""

    def __init__(
        self,
        model: SAMMP,
        config: Config,
        *,
        device: str | torch.device = "cpu",
        tracking: TrackingParams | None = None,
    ) -> None:
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.config = config
        self.tracking = tracking or TrackingParams()
        self._windows: tuple[tuple[Centerline, ...], LaneWindows] | None = None

    @classmethod
    def from_checkpoint(
        cls,
        path: str | Path,
        *,
        device: str | torch.device = "cpu",
        tracking: TrackingParams | None = None,
    ) -> Forecaster:
        """From a run folder (its ``best.pt``, else ``last.pt``) or a checkpoint file."""
        model, config = load_model(path, map_location=device)
        return cls(model, config, device=device, tracking=tracking)

    @classmethod
    def from_pretrained(
        cls,
        name: str,
        *,
        device: str | torch.device = "cpu",
        tracking: TrackingParams | None = None,
    ) -> Forecaster:
        """A model that ships with the library (``sammp-ext models``; cards in
        docs/models.md), its file checked against the list first."""
        return cls.from_checkpoint(pretrained_path(name), device=device, tracking=tracking)

    @property
    def rate_hz(self) -> float:
        """The model's rate: history points and forecast steps are ``1 / rate_hz`` s apart."""
        return self.config.scenes.rate_hz

    @property
    def history(self) -> int:
        """History points the model was trained with, the current one included."""
        return self.config.scenes.history

    @property
    def lanes(self) -> bool:
        """Whether the model is the lane variant."""
        return self.config.model.lanes

    def predict(
        self,
        tracks: Tracks,
        *,
        mask: np.ndarray | None = None,
        vehicle_ids: Sequence[int] | np.ndarray | None = None,
        lanes: Sequence[Centerline] | None = None,
        t0: int | None = None,
        ego: int | None = None,
        hz: float = 10.0,
        units: str = "m",
        recording: str | None = None,
        min_history: int = 2,
    ) -> Forecast:
        """Forecast every vehicle of ``tracks``, centred on vehicle id ``ego``.

        ``tracks``: an array (V, H, 2) of world positions [m] at ``rate_hz``, the current
        one last, with an optional ``mask`` (V, H) (False: missing) and ``vehicle_ids`` (V,)
        (default 0 ... V-1); ``t0`` then only labels the output. Or a tracks table (columns
        ``frame``, ``vehicle_id``, ``x``, ``y`` [m], optionally ``recording``) or a tracks
        file as ``prepare --source tracks`` reads (``hz`` its frame rate, ``units`` m or ft):
        the vehicles present at frame ``t0`` (default: the last frame) with their positions
        at frames ``t0 - k * hz / rate_hz``, ordered by id. A longer history keeps its last
        ``history`` points, a shorter one is padded with missing points.
        ``lanes``: centerlines in the same world frame (lane variant; ignored, with a
        warning, by the base model). ``ego`` defaults to the first vehicle; it needs at least
        ``min_history`` known points.
        """
        if isinstance(tracks, str | Path | pa.Table):
            if mask is not None or vehicle_ids is not None:
                raise DataError(
                    "tracks: mask and vehicle_ids go with an array of positions; a tracks "
                    "table or file carries its own vehicle ids and gaps"
                )
            points, mask, vehicle_ids, t0 = self._histories(tracks, t0, hz, units, recording)
        else:
            points = np.asarray(tracks)
        if (
            points.ndim != 3
            or points.shape[-1] != 2
            or points.shape[0] < 1
            or points.shape[1] < 1
            or points.dtype.kind not in "iuf"
        ):
            raise DataError(
                "tracks: expected an array (V, H, 2) of positions [m] of V >= 1 vehicles over "
                f"H >= 1 points, got {points.dtype} {points.shape}"
            )
        ids = _vehicle_ids(vehicle_ids, len(points))
        points = points.astype(np.float64)
        valid = _check_points(points, mask, ids)
        points, valid = self._fit_history(points, valid)
        ego_index = self._ego_index(ids, ego, valid, min_history)
        batch = self._batch(points, valid, ids, ego_index, lanes, 0 if t0 is None else t0)
        return self.predict_batch(batch)

    def predict_batch(self, batch: SceneBatch) -> Forecast:
        """The forecast of a one-scene ``SceneBatch`` built as the dataset builds them (its
        real vehicles; world frame = batch frame + ``batch.origin``)."""
        if len(batch) != 1:
            raise DataError(f"predict_batch: expected a batch of one scene, got {len(batch)}")
        with torch.inference_mode():  # the model's path without autograd (no graph kept)
            mixture = self.model(batch.to(self.device)).cpu().double()
        real = batch.agent_mask.cpu()
        tracked = track_batch(mixture, real, self.tracking)
        origin = batch.origin[0].cpu().double().numpy()
        mixtures = mixture.numpy()[real.numpy()]
        mixtures[..., :2] += origin
        traj = tracked.trajectories
        world = dataclasses.replace(traj, positions=traj.positions + origin)
        ego = int(batch.ego_index[0])
        return Forecast(
            vehicle_ids=batch.vehicle_id[0].cpu().numpy()[real[0].numpy()],
            mixtures=mixtures,
            trajectories=world,
            ego=int(np.count_nonzero(real[0].numpy()[:ego])),
            origin=origin,
            t0=int(batch.scene_id[0]),
            rate_hz=self.rate_hz,
            batch=batch,
        )

    def _histories(
        self, tracks: str | Path | pa.Table, t0: int | None, hz: float, units: str, name: str | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """Positions (V, H, 2), mask (V, H), ids (V,) and t0 of the vehicles at ``t0``."""
        if isinstance(tracks, pa.Table):
            table, where = checked_tracks_table(tracks, hz, name), "tracks table"
        else:
            table, where = read_tracks_file_recording(tracks, hz, units, name), str(tracks)
        return histories_at(table, t0, self.history, frame_step(hz, self.rate_hz, where), where)

    def _fit_history(self, points: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Crop to the last ``history`` points or pad in front with missing points."""
        h = self.history
        if points.shape[1] >= h:
            return points[:, -h:], valid[:, -h:]
        pad = h - points.shape[1]
        return (
            np.pad(points, ((0, 0), (pad, 0), (0, 0))),
            np.pad(valid, ((0, 0), (pad, 0)), constant_values=False),
        )

    def _ego_index(
        self, ids: np.ndarray, ego: int | None, valid: np.ndarray, min_history: int
    ) -> int:
        """The index of vehicle id ``ego`` (default: the first), checked for its history."""
        hits = np.flatnonzero(ids == ego) if ego is not None else np.zeros(1, dtype=np.int64)
        if not len(hits):
            raise DataError(f"tracks: ego {ego} is not among the vehicle ids {ids}")
        index = int(hits[0])
        known = int(valid[index].sum())
        if known < min_history:
            raise DataError(
                f"tracks: the ego, vehicle {int(ids[index])}, has {known} known history "
                f"point(s); expected at least {min_history} (one position gives no motion)"
            )
        return index

    def _lane_windows(
        self, lanes: Sequence[Centerline] | None, origin: np.ndarray
    ) -> tuple[torch.Tensor, torch.Tensor] | tuple[None, None]:
        """(1, L, P, 2) lane windows relative to ``origin`` and their (1, L, P) mask."""
        if lanes is None:
            return None, None
        if not self.lanes:
            warnings.warn(
                "Forecaster.predict: this run is the base model; lanes are ignored", stacklevel=3
            )
            return None, None
        lanes = tuple(lanes)
        if not lanes or not all(isinstance(c, Centerline) for c in lanes):
            raise DataError("lanes: expected a non-empty list of lanes.Centerline")
        if self._windows is None or self._windows[0] != lanes:
            self._windows = (lanes, LaneWindows(list(lanes)))
        pts, mask = lane_window_batch(
            [(self._windows[1], np.zeros(1, dtype=np.int64))], origin[None], self.config.lanes
        )
        return torch.from_numpy(pts), torch.from_numpy(mask)

    def _batch(
        self,
        points: np.ndarray,
        valid: np.ndarray,
        ids: np.ndarray,
        ego: int,
        lanes: Sequence[Centerline] | None,
        t0: int,
    ) -> SceneBatch:
        """The one-scene batch of the dataset's layout, relative to the ego at t0."""
        origin = points[ego, -1].copy()
        lane_pts, lane_mask = self._lane_windows(lanes, origin)
        return one_scene_batch(
            points, valid, ids, ego, t0, self.config.scenes.future, lane_pts, lane_mask
        )


def predict_file(
    run: str | Path,
    tracks: str | Path,
    out: str | Path,
    *,
    hz: float = 10.0,
    units: str = "m",
    t0: int | None = None,
    ego: int | None = None,
    recording: str | None = None,
    device: str = "cpu",
) -> Path:
    """``sammp-ext predict``: forecast the vehicles of a tracks file at ``t0`` with ``run``
    and write the trajectories (``Forecast.table()``) to ``out``; returns the path."""
    forecaster = Forecaster.from_checkpoint(run, device=device)
    forecast = forecaster.predict(tracks, t0=t0, ego=ego, hz=hz, units=units, recording=recording)
    return write_forecast(forecast, out)


__all__ = ["TRAJECTORY_SCHEMA", "Forecast", "Forecaster", "predict_file", "write_forecast"]
