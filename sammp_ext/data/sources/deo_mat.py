"""Deo & Trivedi's preprocessed NGSIM files (``TrainSet.mat``, ``ValSet.mat``, ``TestSet.mat``).

Each holds ``traj`` (N x 47: dataset id 1-6, vehicle id, frame, local x, local y, lane id,
two maneuver classes, 39 grid neighbour ids) and the cell array ``tracks{dataset, vehicle}``
of 3 x T ``[frame; x; y]`` full tracks; feet, 10 Hz. MATLAB v5 files are read with scipy,
v7.3 (HDF5) files with h5py: there arrays come back transposed and cells are object
references. All files given are united into one recording per dataset id, named as the
NGSIM recordings (``DEO_NAMES``). Rows are ``traj``'s; the tracks add the frames traj lacks
(a track's first 3 s, its last frame ...), with no lane id. See docs/data_sources.md.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import scipy.io
from scipy.io.matlab import MatReadError

from sammp_ext.data.schema import FEET_TO_METRES, Recording, make_tracks_table
from sammp_ext.data.sources._parse import check_numbers
from sammp_ext.data.sources.ngsim import DEO_NAMES, NGSIM_HZ
from sammp_ext.errors import DataError
from sammp_ext.progress import progress_bar

TRAJ_COLUMNS = ("dataset id", "vehicle id", "frame", "local x", "local y", "lane id")
_KEY_BITS = 28  # vehicle ids and frames below 2**28 pack into one int64 key with the dataset


@dataclass
class _Cells:
    """The rows of a file's ``tracks`` cells, concatenated: each field (M,)."""

    dataset: np.ndarray
    vehicle: np.ndarray
    frame: np.ndarray
    x: np.ndarray
    y: np.ndarray
    file: np.ndarray  # index of the file the row came from

    def take(self, index: np.ndarray) -> _Cells:
        return _Cells(*(getattr(self, n)[index] for n in _CELL_FIELDS))

    @staticmethod
    def concat(parts: list[_Cells]) -> _Cells:
        return _Cells(*(np.concatenate([getattr(p, n) for p in parts]) for n in _CELL_FIELDS))


_CELL_FIELDS = ("dataset", "vehicle", "frame", "x", "y", "file")


@dataclass
class _Traj:
    """A file's ``traj`` rows: ``values`` (N, 6) float64, ``rows`` (N,) 1-based row numbers."""

    values: np.ndarray
    rows: np.ndarray
    file: int


def read_deo_mat(path: str | Path, *, progress: bool = True) -> Iterator[Recording]:
    """One ``.mat`` file or every ``.mat`` file of a folder, one recording per dataset id, in
    the order of the ids. The path is checked at the call; the files are read (all of them:
    every file may hold rows of every recording) when the first recording is asked for,
    and each recording's table is made when it is asked for."""
    return _recordings(path, _files(Path(path)), progress)


def _recordings(path: str | Path, files: list[Path], progress: bool) -> Iterator[Recording]:
    trajs: list[_Traj] = []
    cells: list[_Cells] = []
    for i, file in enumerate(progress_bar(files, desc="mat files", disable=not progress)):
        file_traj, file_cells = _load(file, i)
        trajs.append(file_traj)
        cells.append(file_cells)
    traj = np.concatenate([t.values for t in trajs])
    traj_rows = np.concatenate([t.rows for t in trajs])
    traj_file = np.concatenate([np.full(len(t.rows), t.file) for t in trajs])
    extra = _missing_from_traj(files, traj, _Cells.concat(cells))
    del trajs, cells
    present = [
        ds
        for ds in range(1, len(DEO_NAMES) + 1)
        if (traj[:, 0] == ds).any() or (extra.dataset == ds).any()
    ]
    if not present:
        raise DataError(f"{path}: no rows in traj or tracks; expected Deo & Trivedi's data")
    for ds in present:
        in_traj = traj[:, 0] == ds
        in_extra = extra.dataset == ds
        t = traj[in_traj]
        sources = tuple(files[i] for i in sorted({*traj_file[in_traj], *extra.file[in_extra]}))
        traj_sources = [files[i] for i in sorted(set(traj_file[in_traj]))]
        tracks = make_tracks_table(
            source=" + ".join(f"{f} (traj)" for f in traj_sources) or str(sources[0]),
            recording=DEO_NAMES[ds - 1],
            vehicle_id=np.concatenate([t[:, 1], extra.vehicle[in_extra]]).astype(np.int64),
            frame=np.concatenate([t[:, 2], extra.frame[in_extra]]).astype(np.int64),
            hz=NGSIM_HZ,
            x=np.concatenate([t[:, 3], extra.x[in_extra]]) * FEET_TO_METRES,
            y=np.concatenate([t[:, 4], extra.y[in_extra]]) * FEET_TO_METRES,
            lane_id=_lanes(t[:, 5], int(in_extra.sum())),
            # rows from tracks are unique and checked, so never named in a message: 0
            row_numbers=np.concatenate([traj_rows[in_traj], np.zeros(in_extra.sum(), int)]),
        )
        del t
        yield Recording(DEO_NAMES[ds - 1], NGSIM_HZ, tracks, sources=sources)
        del tracks


def _lanes(traj_lanes: np.ndarray, extra: int) -> np.ndarray:
    """Lane ids of the traj rows, then ``extra`` unknown (-1) ones for the tracks' rows."""
    lanes = np.where(traj_lanes > 0, traj_lanes, -1).astype(np.int64)
    return np.concatenate([lanes, np.full(extra, -1, dtype=np.int64)])


def _files(path: Path) -> list[Path]:
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() == ".mat")
        if not files:
            raise DataError(f"{path}: the folder holds no .mat file; expected TrainSet.mat ...")
        return files
    if not path.is_file():
        raise DataError(f"{path}: no such file or folder; expected a Deo & Trivedi .mat file")
    return [path]


def _load(path: Path, index: int) -> tuple[_Traj, _Cells]:
    """``traj`` (checked) and the rows of ``tracks`` (checked) of one file."""
    if h5py.is_hdf5(path):
        traj, cells = _load_v73(path)
    else:
        traj, cells = _load_v5(path)
    traj = np.asarray(traj, dtype=np.float64)
    if traj.size == 0:
        traj = np.empty((0, len(TRAJ_COLUMNS)))
    if traj.ndim != 2 or traj.shape[1] < len(TRAJ_COLUMNS):
        raise DataError(
            f"{path}: traj has shape {traj.shape}, expected N x 47 "
            f"(at least the {len(TRAJ_COLUMNS)} columns {', '.join(TRAJ_COLUMNS)})"
        )
    traj = traj[:, : len(TRAJ_COLUMNS)]
    rows = np.arange(1, len(traj) + 1)
    label = f"{path} (traj)"
    for j, name in enumerate(TRAJ_COLUMNS):
        check_numbers(label, name, traj[:, j], rows, integer=name not in ("local x", "local y"))
    bad = np.flatnonzero((traj[:, 0] < 1) | (traj[:, 0] > len(DEO_NAMES)))
    if len(bad):
        raise DataError(
            f"{label}: row {bad[0] + 1}, column 'dataset id': {traj[bad[0], 0]:g}, "
            f"expected 1-{len(DEO_NAMES)}"
        )
    _check_key_range(label, traj[:, 1], traj[:, 2], rows)
    return _Traj(traj, rows, index), _cell_rows(path, cells, index)


def _load_v5(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    with open(path, "rb") as f:
        if not f.read(6) == b"MATLAB":
            raise DataError(
                f"{path}: not a MATLAB .mat file (no 'MATLAB 5.0 MAT-file' header, not HDF5); "
                "expected Deo & Trivedi's TrainSet.mat / ValSet.mat / TestSet.mat"
            )
    try:
        names = {name for name, _, _ in scipy.io.whosmat(path)}
        data = scipy.io.loadmat(path, variable_names=("traj", "tracks"))
    except (MatReadError, ValueError, TypeError, OSError, NotImplementedError) as error:
        raise DataError(f"{path}: not a MATLAB .mat file ({error})") from None
    if "traj" not in data:
        raise DataError(
            f"{path}: no variable 'traj' (the file has {sorted(names) or 'none'}); "
            "expected Deo & Trivedi's traj (N x 47) and tracks"
        )
    tracks = data.get("tracks")
    if tracks is not None and tracks.dtype != object:
        raise DataError(f"{path}: tracks is a {tracks.dtype} array, expected a cell array")
    return data["traj"], tracks


def _load_v73(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """MATLAB v7.3: HDF5 with column-major arrays (so transposed) and cells as references."""
    try:
        with h5py.File(path, "r") as f:
            if "traj" not in f:
                names = sorted(k for k in f.keys() if not k.startswith("#"))
                raise DataError(
                    f"{path}: no variable 'traj' (the file has {names or 'none'}); "
                    "expected Deo & Trivedi's traj (N x 47) and tracks"
                )
            traj = _h5_array(f["traj"])
            if "tracks" not in f:
                return traj, None
            refs = f["tracks"][()]
            if refs.dtype != object:
                raise DataError(f"{path}: tracks is a {refs.dtype} array, expected a cell array")
            cells = np.empty(refs.T.shape, dtype=object)
            for index, ref in np.ndenumerate(refs.T):
                cells[index] = _h5_array(f[ref])
            return traj, cells
    except OSError as error:
        raise DataError(f"{path}: not a readable MATLAB v7.3 file ({error})") from None


def _h5_array(dataset: h5py.Dataset) -> np.ndarray:
    """A MATLAB array stored in HDF5, in MATLAB's orientation; ``[]`` as an empty (0, 0)."""
    if dataset.attrs.get("MATLAB_empty", 0):
        return np.empty((0, 0))
    return np.asarray(dataset[()], dtype=np.float64).T


def _cell_rows(path: Path, cells: np.ndarray | None, index: int) -> _Cells:
    """All rows of the non-empty cells ``tracks{d, v}`` (d, v 1-based), checked."""
    parts = []
    if cells is not None:
        if cells.ndim != 2:
            raise DataError(f"{path}: tracks has shape {cells.shape}, expected datasets x vehicles")
        for (d, v), cell in np.ndenumerate(cells):
            a = np.asarray(cell, dtype=np.float64)
            if a.size == 0:
                continue
            where = f"{path}: tracks{{{d + 1},{v + 1}}}"
            if a.ndim != 2 or a.shape[0] < 3:
                raise DataError(f"{where} has shape {a.shape}, expected 3 x T [frame; x; y]")
            if d >= len(DEO_NAMES):
                raise DataError(f"{where}: dataset id {d + 1}, expected 1-{len(DEO_NAMES)}")
            _check_cell(where, a[:3])
            parts.append((np.full(a.shape[1], d + 1), np.full(a.shape[1], v + 1), a[:3]))
    if not parts:
        empty = np.empty(0)
        return _Cells(empty, empty, empty, empty, empty, np.empty(0, dtype=int))
    return _Cells(
        dataset=np.concatenate([p[0] for p in parts]),
        vehicle=np.concatenate([p[1] for p in parts]),
        frame=np.concatenate([p[2][0] for p in parts]),
        x=np.concatenate([p[2][1] for p in parts]),
        y=np.concatenate([p[2][2] for p in parts]),
        file=np.full(sum(len(p[0]) for p in parts), index),
    )


def _check_cell(where: str, a: np.ndarray) -> None:
    """A (3, T) ``[frame; x; y]`` cell: finite, integer frames in key range, each frame once."""
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(a)
        bad[0] |= (np.floor(a[0]) != a[0]) | (a[0] < 0) | (a[0] >= 2**_KEY_BITS)
    if bad.any():
        r, c = (int(i[0]) for i in np.nonzero(bad))
        expected = "an integer frame >= 0" if r == 0 else "a finite number"
        raise DataError(
            f"{where}: matrix row {r + 1} ({('frame', 'x', 'y')[r]}), column {c + 1}: "
            f"{a[r, c]!r}, expected {expected}"
        )
    if len(np.unique(a[0])) != a.shape[1]:
        raise DataError(f"{where}: a frame appears twice; expected one column per frame")


def _check_key_range(label: str, vehicle: np.ndarray, frame: np.ndarray, rows: np.ndarray) -> None:
    for name, values in (("vehicle id", vehicle), ("frame", frame)):
        bad = np.flatnonzero((values < 0) | (values >= 2**_KEY_BITS))
        if len(bad):
            raise DataError(
                f"{label}: row {int(rows[bad[0]])}, {name} {values[bad[0]]:g}: expected "
                f"0 <= {name} < {2**_KEY_BITS}"
            )


def _key(dataset: np.ndarray, vehicle: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """One int64 per (dataset, vehicle, frame); ranges checked at load."""
    d, v, f = (np.asarray(a, dtype=np.int64) for a in (dataset, vehicle, frame))
    return (d << (2 * _KEY_BITS)) | (v << _KEY_BITS) | f


def _missing_from_traj(files: list[Path], traj: np.ndarray, cells: _Cells) -> _Cells:
    """The cell rows whose (dataset, vehicle, frame) has no traj row, each key once.

    Two files' tracks may both hold a vehicle; their rows must then agree.
    """
    key = _key(cells.dataset, cells.vehicle, cells.frame)
    new = ~np.isin(key, _key(traj[:, 0], traj[:, 1], traj[:, 2]))
    order = np.flatnonzero(new)[np.argsort(key[new], kind="stable")]
    key, rows = key[order], cells.take(order)
    same = np.flatnonzero(key[1:] == key[:-1])
    differs = same[(rows.x[same] != rows.x[same + 1]) | (rows.y[same] != rows.y[same + 1])]
    if len(differs):
        i = differs[0]
        raise DataError(
            f"tracks{{{int(rows.dataset[i])},{int(rows.vehicle[i])}}} at frame "
            f"{int(rows.frame[i])} is ({rows.x[i]:g}, {rows.y[i]:g}) in {files[rows.file[i]]} "
            f"but ({rows.x[i + 1]:g}, {rows.y[i + 1]:g}) in {files[rows.file[i + 1]]}; "
            "expected the same track in every file"
        )
    keep = np.ones(len(key), dtype=bool)
    keep[same + 1] = False
    return rows.take(keep)


READER = read_deo_mat  # the reader of this source kind (sammp_ext.data.sources.SOURCES)
