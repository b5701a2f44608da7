"""Exact nearest-segment queries on several polylines at once, vectorised for millions of points.

The polylines' segments are stacked (polyline-major) and indexed by a uniform grid: a cell
lists the segments that can be nearest (overall, or per polyline) to one of its points
within the query radius (see ``_Grid``). Queries expand (point, candidate) pairs with numpy,
in cache-sized blocks, and reduce them. Measured on 8 NGSIM-like lanes: shapely's
STRtree.query_nearest 7 us per point, line_locate_point 33 us; this 0.5 us.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import cast

import numpy as np
import shapely

# Vertices within 1 um of the line through their neighbours are dropped: NGSIM CAD lanes are
# straight runs sampled every 5 ft (626 vertices -> 48 on I-80 lane 3).
SIMPLIFY_M = 1e-6
_BLOCK = 1 << 12  # points per query block
_BRUTE_CHUNK = 1 << 16  # (points x segments) elements per brute-force block
# grid cell sizes per unit of query radius (measured: smaller cells list fewer candidates)
_CELL_NEAREST = 0.5
_CELL_PER_OWNER = 0.25


def _group_starts(*keys: np.ndarray) -> np.ndarray:
    """Start positions of runs of equal consecutive ``keys`` (arrays of one length K > 0)."""
    change = np.zeros(len(keys[0]), dtype=bool)
    change[0] = True
    for k in keys:
        change[1:] |= k[1:] != k[:-1]
    return np.flatnonzero(change)


def group_argmin(starts: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Position of the first minimum of ``values`` in each run beginning at ``starts``."""
    sizes = np.diff(np.append(starts, len(values)))
    at_min = np.flatnonzero(values == np.repeat(np.minimum.reduceat(values, starts), sizes))
    group = np.repeat(np.arange(len(starts)), sizes)[at_min]
    first = np.ones(len(at_min), dtype=bool)
    first[1:] = group[1:] != group[:-1]
    return at_min[first]


def rank_in_runs(keys: np.ndarray) -> np.ndarray:
    """0, 1, 2 ... within each run of equal consecutive ``keys`` (K,) -> (K,) int64."""
    if len(keys) == 0:
        return np.zeros(0, dtype=np.int64)
    starts = _group_starts(keys)
    sizes = np.diff(np.append(starts, len(keys)))
    return cast(np.ndarray, np.arange(len(keys)) - np.repeat(starts, sizes))


class SegmentSet:
    """The segments of ``polylines`` (each (P_i, 2), P_i >= 2, in metres), stacked.

    Per segment m: start (ax, ay), direction (vx, vy) = end - start, length, arc length ``s0``
    of its start along its polyline, and ``owner`` (the polyline's index).
    """

    def __init__(self, polylines: Sequence[np.ndarray], simplify_m: float = SIMPLIFY_M) -> None:
        if len(polylines) == 0:
            raise ValueError("SegmentSet: expected at least one polyline")
        starts, ends, owner, s0, t_lo, t_hi = [], [], [], [], [], []
        for i, pts in enumerate(polylines):
            p = np.asarray(pts, dtype=np.float64)
            if p.ndim != 2 or p.shape[1] != 2 or len(p) < 2 or not np.isfinite(p).all():
                raise ValueError(f"polyline {i}: expected finite (P>=2, 2) points, got {p.shape}")
            p = shapely.get_coordinates(shapely.simplify(shapely.linestrings(p), simplify_m))
            seg_len = np.hypot(*np.diff(p, axis=0).T)
            keep = seg_len > 0
            if not keep.any():
                raise ValueError(f"polyline {i} has zero length")
            cum = np.concatenate([[0.0], np.cumsum(seg_len)])
            starts.append(p[:-1][keep])
            ends.append(p[1:][keep])
            s0.append(cum[:-1][keep])
            owner.append(np.full(keep.sum(), i, dtype=np.int64))
            # Frenet coordinates extend the first and last segments beyond the polyline's ends.
            lo, hi = np.zeros(keep.sum()), np.ones(keep.sum())
            lo[0], hi[-1] = -np.inf, np.inf
            t_lo.append(lo)
            t_hi.append(hi)
        a, b = np.concatenate(starts), np.concatenate(ends)
        self.n_lines = len(polylines)
        self.ax, self.ay = np.ascontiguousarray(a[:, 0]), np.ascontiguousarray(a[:, 1])
        self.vx, self.vy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
        self.length = np.hypot(self.vx, self.vy)
        self.inv_len2 = 1.0 / self.length**2
        self.s0 = np.concatenate(s0)
        self.owner = np.concatenate(owner)
        self.t_lo, self.t_hi = np.concatenate(t_lo), np.concatenate(t_hi)
        # diagonal of the bounding box: past it, grids stop paying
        self.extent = float(np.hypot(*(np.ptp(np.concatenate([a, b]), axis=0))))
        self._grids: dict[tuple[float, bool], _Grid] = {}

    def __len__(self) -> int:
        return len(self.ax)

    def distance(self, px: np.ndarray, py: np.ndarray, seg: np.ndarray) -> np.ndarray:
        """Distance of points (px, py) (K,) to segments ``seg`` (K,) -> (K,)."""
        wx, wy = px - self.ax[seg], py - self.ay[seg]
        vx, vy = self.vx[seg], self.vy[seg]
        t = np.clip((wx * vx + wy * vy) * self.inv_len2[seg], 0.0, 1.0)
        return cast(np.ndarray, np.hypot(wx - t * vx, wy - t * vy))

    def _distance_to_all(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """Distance of points (B,) to every segment -> (B, M), by broadcasting."""
        wx, wy = px[:, None] - self.ax, py[:, None] - self.ay
        t = np.clip((wx * self.vx + wy * self.vy) * self.inv_len2, 0.0, 1.0)
        return cast(np.ndarray, np.hypot(wx - t * self.vx, wy - t * self.vy))

    def frenet(
        self, px: np.ndarray, py: np.ndarray, seg: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Arc length ``s`` and signed lateral offset ``d`` (> 0 left of the direction of
        travel) of points (K,) on their nearest segments ``seg`` (K,).

        Beyond the polyline's ends the end segments are extended: s < 0 or s > length and
        ``d`` is the offset from the extended line.
        """
        wx, wy = px - self.ax[seg], py - self.ay[seg]
        vx, vy = self.vx[seg], self.vy[seg]
        t = np.clip((wx * vx + wy * vy) * self.inv_len2[seg], self.t_lo[seg], self.t_hi[seg])
        d = np.copysign(np.hypot(wx - t * vx, wy - t * vy), vx * wy - vy * wx)
        return self.s0[seg] + t * self.length[seg], d

    def grid(self, radius: float, per_owner: bool) -> _Grid:
        """The grid index for queries within ``radius`` [m] (built once per radius)."""
        if not (radius > 0 and math.isfinite(radius)):
            raise ValueError(f"search distance must be finite and > 0 m, got {radius}")
        key = (radius, per_owner)
        if key not in self._grids:
            ratio = _CELL_PER_OWNER if per_owner else _CELL_NEAREST
            self._grids[key] = _Grid(self, radius, per_owner, max(radius * ratio, 0.1))
        return self._grids[key]

    def nearest(self, points: np.ndarray, search_m: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
        """Nearest segment of every point (N, 2): (seg (N,) int64, distance (N,) float64).

        Exact. Grids of radius ``search_m``, 4 ``search_m``, 16 ``search_m`` ... answer the
        points within their radius of a segment; points farther than the segments' extent
        are done by brute force. Non-finite points get seg -1 and distance NaN.
        """
        px, py = _columns(points)
        seg = np.full(len(px), -1, dtype=np.int64)
        dist = np.full(len(px), np.nan)
        todo = np.flatnonzero(np.isfinite(px) & np.isfinite(py))
        radius = search_m
        while len(todo) and radius <= self.extent:
            grid, left = self.grid(radius, per_owner=False), []
            for block in _blocks(todo):
                qx, qy = px[block], py[block]
                pi, si = grid.pairs(qx, qy)
                found = np.zeros(len(block), dtype=bool)
                if len(pi):
                    dd = self.distance(qx[pi], qy[pi], si)
                    best = group_argmin(_group_starts(pi), dd)
                    best = best[dd[best] <= radius]
                    seg[block[pi[best]]], dist[block[pi[best]]] = si[best], dd[best]
                    found[pi[best]] = True
                left.append(block[~found])
            todo = np.concatenate(left)
            radius *= 4
        for block in _blocks(todo, max(1, _BRUTE_CHUNK // len(self))):
            dd = self._distance_to_all(px[block], py[block])
            j = np.argmin(dd, axis=1)
            seg[block], dist[block] = j, dd[np.arange(len(block)), j]
        return seg, dist

    def near(
        self, points: np.ndarray, max_distance_m: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every (point, polyline) pair closer than ``max_distance_m``, with the polyline's
        nearest segment: (point (K,), seg (K,), distance (K,)), sorted by point, then distance.
        """
        px, py = _columns(points)
        grid = self.grid(max_distance_m, per_owner=True)
        none = np.zeros(0, dtype=np.int64)
        out_p, out_s, out_d = [none], [none], [np.zeros(0)]
        for block in _blocks(np.arange(len(px))):
            pi, si = grid.pairs(px[block], py[block])
            if len(pi) == 0:
                continue
            dd = self.distance(px[block][pi], py[block][pi], si)
            # pairs come sorted by point, then segment, hence by (point, polyline)
            best = group_argmin(_group_starts(pi, self.owner[si]), dd)
            best = best[dd[best] <= max_distance_m]
            # sort by (point, distance) in one float key: dd / reach is in [0, 1)
            best = best[np.argsort(pi[best] + dd[best] * (0.5 / max_distance_m), kind="stable")]
            out_p.append(block[pi[best]])
            out_s.append(si[best])
            out_d.append(dd[best])
        return np.concatenate(out_p), np.concatenate(out_s), np.concatenate(out_d)


def _columns(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"expected points of shape (N, 2), got {pts.shape}")
    return np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1])


def _blocks(index: np.ndarray, size: int = _BLOCK) -> list[np.ndarray]:
    """``index`` cut into blocks: numpy temporaries that fit in cache run ~3x faster."""
    return [index[k : k + size] for k in range(0, len(index), size)]


class _Grid:
    """Uniform grid: cell -> the segments that can be nearest (overall, or per polyline when
    ``per_owner``) to a point of the cell that has one within ``radius``.

    With h the cell's half-diagonal and m the centre's distance to the nearest segment (of
    that polyline), a point of the cell is within m + h of it, and a segment at distance D
    from the centre is at least D - h from the point: only segments with D <= m + 2 h and
    D <= radius + h can be nearest, so only those are listed.
    """

    def __init__(self, segments: SegmentSet, radius: float, per_owner: bool, cell: float) -> None:
        self.cell = cell
        half = cell * math.sqrt(0.5)
        reach = radius + half
        # register pieces no longer than a cell, so that bounding boxes stay tight
        n_piece = np.maximum(1, np.ceil(segments.length / cell)).astype(np.int64)
        seg = np.repeat(np.arange(len(segments)), n_piece)
        k = np.arange(len(seg)) - np.repeat(np.cumsum(n_piece) - n_piece, n_piece)
        t0, t1 = k / n_piece[seg], (k + 1) / n_piece[seg]
        ax, ay, vx, vy = segments.ax[seg], segments.ay[seg], segments.vx[seg], segments.vy[seg]
        x0, y0, x1, y1 = ax + t0 * vx, ay + t0 * vy, ax + t1 * vx, ay + t1 * vy
        lo = np.stack([np.minimum(x0, x1), np.minimum(y0, y1)], axis=1) - reach
        hi = np.stack([np.maximum(x0, x1), np.maximum(y0, y1)], axis=1) + reach
        self.origin = lo.min(axis=0)
        i0 = np.floor((lo - self.origin) / cell).astype(np.int64)
        i1 = np.floor((hi - self.origin) / cell).astype(np.int64)
        self.nx, self.ny = int(i1[:, 0].max()) + 1, int(i1[:, 1].max()) + 1
        found: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        for block in _blocks(np.arange(len(seg)), 1 << 10):
            span = i1[block] - i0[block] + 1
            count = span[:, 0] * span[:, 1]
            local = np.repeat(np.arange(len(block)), count)
            j = np.arange(len(local)) - np.repeat(np.cumsum(count) - count, count)
            piece = block[local]
            ix = i0[piece, 0] + j % span[local, 0]
            iy = i0[piece, 1] + j // span[local, 0]
            # distance of each cell centre to the piece
            wx = self.origin[0] + (ix + 0.5) * cell - x0[piece]
            wy = self.origin[1] + (iy + 0.5) * cell - y0[piece]
            px_, py_ = x1[piece] - x0[piece], y1[piece] - y0[piece]
            t = np.clip((wx * px_ + wy * py_) / (px_**2 + py_**2), 0.0, 1.0)
            dist = np.hypot(wx - t * px_, wy - t * py_)
            close = dist <= reach
            found.append((iy[close] * self.nx + ix[close], seg[piece[close]], dist[close]))
        key, cand, dist = (np.concatenate(f) for f in zip(*found, strict=True))
        # one entry per (cell, segment), at its nearest piece; sorted by cell, then segment
        order = np.lexsort((dist, cand, key))
        key, cand, dist = key[order], cand[order], dist[order]
        first = _group_starts(key, cand)
        key, cand, dist = key[first], cand[first], dist[first]
        group = segments.owner[cand] if per_owner else np.zeros(len(cand), dtype=np.int64)
        starts = _group_starts(key, group)
        best = np.minimum.reduceat(dist, starts)
        keep = dist <= np.repeat(best, np.diff(np.append(starts, len(dist)))) + 2 * half
        key, self.seg = key[keep], cand[keep]
        starts = _group_starts(key)
        self.keys = key[starts]
        self.starts = np.append(starts, len(key))

    def pairs(self, px: np.ndarray, py: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(point (K,), segment (K,)) candidates for points (N,), sorted by point then segment."""
        fx = np.floor((px - self.origin[0]) / self.cell)
        fy = np.floor((py - self.origin[1]) / self.cell)
        inside = (fx >= 0) & (fx < self.nx) & (fy >= 0) & (fy < self.ny)
        key = np.where(inside, fy * self.nx + fx, -1).astype(np.int64)
        pos = np.minimum(np.searchsorted(self.keys, key), len(self.keys) - 1)
        hit = inside & (self.keys[pos] == key)
        first = self.starts[pos]
        count = np.where(hit, self.starts[pos + 1] - first, 0)
        point = np.repeat(np.arange(len(px)), count)
        within = np.arange(len(point)) - np.repeat(np.cumsum(count) - count, count)
        return point, self.seg[np.repeat(first, count) + within]
