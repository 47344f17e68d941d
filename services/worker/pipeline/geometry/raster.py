"""Rasterising triangles onto regular grids: the z-buffer and its chunked enumeration.

Owns :func:`rasterize_top` (shared by the printable solid route, the preview and the
completion benchmark), :func:`rasterize_coverage` (the nodes it covers, without the z-buffer)
and :func:`expand_counts` (which they and the voxeliser use to bound memory).  A leaf: numpy
only.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from services.worker.pipeline.types import BoolArray, FloatArray, IntArray

__all__ = ["expand_counts", "rasterize_coverage", "rasterize_top"]

#: Candidate (triangle, cell) pairs handled per vectorised chunk: bounds memory to ~0.5 GB.
_CHUNK = 4_000_000


def rasterize_top(
    points: FloatArray, faces: IntArray, origin: FloatArray, cell: float, shape: tuple[int, int]
) -> tuple[FloatArray, IntArray, FloatArray]:
    """Find the topmost triangle over each node of a regular horizontal grid (a z-buffer).

    Parameters
    ----------
    points : (n, 3) float64
        Vertices in a z-up frame (any length unit); larger z wins.
    faces : (m, 3) int64
    origin : (2,) float64
        (x, y) of node (0, 0).
    cell : float
        Node spacing, same unit as ``points``.
    shape : (ny, nx)
        Grid size; node (i, j) sits at ``origin + (j, i) * cell``.

    Returns
    -------
    heights : (ny, nx) float64
        Barycentric height of the topmost triangle over each node; NaN where none covers it.
        Vertical (zero projected area) triangles contribute nothing: their neighbours cover
        their edge.
    face_index : (ny, nx) int64
        That triangle's index, −1 where none.
    weights : (ny, nx, 3) float64
        Barycentric weights of the node in that triangle (NaN where none).
    """
    ny, nx = shape
    z = points[faces, 2]  # (m, 3)
    best = np.full(ny * nx, -np.inf)
    best_face = np.full(ny * nx, -1, dtype=np.int64)
    best_w = np.full((ny * nx, 2), np.nan)
    for owner, node, l1, l2 in _covering_pairs(points, faces, origin, cell, shape):
        zt = z[owner]
        h = zt[:, 0] + l1 * (zt[:, 1] - zt[:, 0]) + l2 * (zt[:, 2] - zt[:, 0])
        np.maximum.at(best, node, h)
        # A later chunk that raises a node's maximum rewrites its face here too.
        win = h == best[node]
        best_face[node[win]] = owner[win]
        best_w[node[win], 0] = l1[win]
        best_w[node[win], 1] = l2[win]
    best[best_face < 0] = np.nan
    weights = np.empty((ny * nx, 3))
    weights[:, 1:] = best_w
    weights[:, 0] = 1.0 - best_w[:, 0] - best_w[:, 1]
    return best.reshape(ny, nx), best_face.reshape(ny, nx), weights.reshape(ny, nx, 3)


def rasterize_coverage(
    points: FloatArray, faces: IntArray, origin: FloatArray, cell: float, shape: tuple[int, int]
) -> BoolArray:
    """Which grid nodes some triangle covers: ``np.isfinite(rasterize_top(...)[0])`` without the z-buffer.

    Parameters and grid as :func:`rasterize_top`; returns a (ny, nx) bool array.
    """
    ny, nx = shape
    covered = np.zeros(ny * nx, dtype=bool)
    for _, node, _, _ in _covering_pairs(points, faces, origin, cell, shape):
        covered[node] = True
    return covered.reshape(ny, nx)


def _covering_pairs(
    points: FloatArray, faces: IntArray, origin: FloatArray, cell: float, shape: tuple[int, int]
) -> Iterator[tuple[IntArray, IntArray, FloatArray, FloatArray]]:
    """Yield, in chunks, every (triangle, node) pair with the node inside the triangle's projection.

    Each chunk is ``(owner, node, l1, l2)``: triangle index, flat node index (row-major) and the
    node's barycentric weights of the triangle's second and third corners.
    """
    ny, nx = shape
    xy = (points[:, :2] - origin) / cell  # (n, 2) in node units
    txy = xy[faces]  # (m, 3, 2)
    lo = np.ceil(txy.min(axis=1) - 1e-9).astype(np.int64)  # (m, 2)
    hi = np.floor(txy.max(axis=1) + 1e-9).astype(np.int64)
    np.clip(lo, 0, [nx, ny], out=lo)
    np.clip(hi, -1, [nx - 1, ny - 1], out=hi)
    cols = np.maximum(hi[:, 0] - lo[:, 0] + 1, 0)
    counts = cols * np.maximum(hi[:, 1] - lo[:, 1] + 1, 0)
    # Per-triangle constants of the barycentric solve; a zero determinant gives NaN weights,
    # which every inside test rejects.
    ax, ay = txy[:, 0, 0], txy[:, 0, 1]
    e1x, e1y = txy[:, 1, 0] - ax, txy[:, 1, 1] - ay
    e2x, e2y = txy[:, 2, 0] - ax, txy[:, 2, 1] - ay
    with np.errstate(divide="ignore", invalid="ignore"):
        det = e1x * e2y - e1y * e2x
        inv = np.where(np.abs(det) > 1e-12, 1.0 / det, np.nan)
    for owner, local in expand_counts(counts):
        c = cols[owner]
        jj = lo[owner, 0] + local % c
        ii = lo[owner, 1] + local // c
        px, py = jj - ax[owner], ii - ay[owner]
        k = inv[owner]
        l1 = (px * e2y[owner] - py * e2x[owner]) * k
        l2 = (e1x[owner] * py - e1y[owner] * px) * k
        inside = (l1 >= -1e-9) & (l2 >= -1e-9) & (l1 + l2 <= 1.0 + 1e-9)
        yield owner[inside], ii[inside] * nx + jj[inside], l1[inside], l2[inside]


def expand_counts(counts: IntArray) -> Iterator[tuple[IntArray, IntArray]]:
    """Yield (owner, local) index pairs enumerating ``counts[k]`` items per owner, in chunks."""
    ends = np.cumsum(counts)
    total = int(ends[-1]) if ends.size else 0
    start_owner = 0
    while total and start_owner < counts.size:
        # Owners whose items end within the next _CHUNK items (at least one owner per chunk).
        base = int(ends[start_owner - 1]) if start_owner else 0
        stop_owner = max(int(np.searchsorted(ends, base + _CHUNK, side="right")), start_owner + 1)
        sub = counts[start_owner:stop_owner]
        owner = np.repeat(np.arange(start_owner, stop_owner), sub)
        starts = np.cumsum(sub) - sub
        local = np.arange(owner.size) - np.repeat(starts, sub)
        if owner.size:
            yield owner, local
        start_owner = stop_owner
