"""Rasterising triangles onto regular grids: the z-buffer and its chunked enumeration.

Owns :func:`rasterize_top` (shared by the printable solid route and the benchmarks),
:func:`top_faces` (the same at the covered nodes only: the preview's image),
:func:`rasterize_coverage` (the nodes it covers, without the z-buffer) and :func:`expand_counts`
(which they and the voxeliser use to bound memory).  A leaf: numpy only.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import NamedTuple

import numpy as np

from services.worker.pipeline.types import BoolArray, FloatArray, IntArray

__all__ = ["TopFaces", "expand_counts", "rasterize_coverage", "rasterize_top", "top_faces", "top_heights"]

#: Candidate (triangle, cell) pairs handled per vectorised chunk: bounds memory to ~0.5 GB.
_CHUNK = 4_000_000
#: Bounding boxes of up to this many node rows and columns are enumerated by broadcasting, one
#: box size at a time (a preview's triangles span 1-4 pixels; a printable grid's 0-2 nodes).
_SMALL_BOX = 4
#: Triangles a box size needs for its own broadcast pass (~15 array operations of fixed cost);
#: rarer sizes join the large boxes' expansion.
_MIN_CLASS = 64


class TopFaces(NamedTuple):
    """The covered nodes of a z-buffer and the topmost triangle over each (see :func:`top_faces`)."""

    node: IntArray  # (k,) flat node indices (row-major), each covered node once, in no set order
    face: IntArray  # (k,) index of the topmost triangle over each node
    l1: FloatArray  # (k,) the node's barycentric weight of that triangle's second corner
    l2: FloatArray  # (k,) and of its third (the first's is 1 − l1 − l2)


def rasterize_top(
    points: FloatArray, faces: IntArray, origin: FloatArray, cell: float, shape: tuple[int, int]
) -> tuple[FloatArray, IntArray, FloatArray]:
    """Find the topmost triangle over each node of a regular horizontal grid (a z-buffer).

    Parameters
    ----------
    points : (n, 3) float64
        Finite vertices in a z-up frame (any length unit); larger z wins.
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
    best, best_face, l1, l2 = _z_buffer(points, faces, origin, cell, shape)
    uncovered = best_face < 0
    # Before any arithmetic on them: the weights of uncovered nodes were never written.
    for values in (best, l1, l2):
        values[uncovered] = np.nan
    weights = np.empty((ny * nx, 3))
    weights[:, 1] = l1
    weights[:, 2] = l2
    weights[:, 0] = 1.0 - l1 - l2
    return best.reshape(ny, nx), best_face.reshape(ny, nx), weights.reshape(ny, nx, 3)


def top_faces(points: FloatArray, faces: IntArray, origin: FloatArray, cell: float, shape: tuple[int, int]) -> TopFaces:
    """:func:`rasterize_top` at the covered nodes only (a sparse z-buffer, e.g. of a mostly empty image).

    Parameters and grid as :func:`rasterize_top`; the same triangles and weights at the same
    nodes.  Heights are not returned (the preview never reads them); :func:`top_heights` gives
    them where wanted.

    Notes
    -----
    :func:`rasterize_top`'s winner at a node is the last covering pair, in its enumeration order,
    of the greatest height, and a pair's weights depend on its node and triangle only.  So the
    pairs are enumerated here in any order and heights compared only at nodes that several
    pairs share (most of a preview's are covered once), ties going to the triangle enumerated
    last: the same winners without a height per pair, dense face and weight buffers, or the
    gathers that would sort the nodes.
    """
    ny, nx = shape
    tri, rows, cols = _triangles(points, faces, origin, cell, shape)
    if int(np.dot(rows, cols)) > _CHUNK:  # more candidate nodes than one pass may hold: the chunked z-buffer
        _, best_face, w1, w2 = _z_buffer(points, faces, origin, cell, shape)
        node = np.flatnonzero(best_face >= 0)
        return TopFaces(node, best_face[node], w1[node], w2[node])
    classes, left, size = _box_classes(rows, cols)
    pieces = [_box_pairs(tri, members, r, c, nx, ordered=False) for r, c, members in classes]
    pieces += _expanded_pairs(tri, left, rows[left], cols[left], nx)
    if not pieces:
        return TopFaces(np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0))
    t, node, l1, l2 = (np.concatenate(column) for column in zip(*pieces, strict=True))
    # The pair written last at each node; int32 halves the grid-sized buffer (pairs < _CHUNK).
    slot = np.full(ny * nx, -1, dtype=np.int32)
    pair = np.arange(node.size, dtype=np.int32)
    slot[node] = pair
    keep = slot.take(node) == pair
    lost = np.flatnonzero(~keep)
    if lost.size:
        # Shared nodes: all their pairs (the last-written may repeat), the greatest height winning.
        cand = np.concatenate([lost, slot.take(node.take(lost)).astype(np.int64)])
        owner = t.take(cand)
        face = tri.face.take(owner)
        z = points[:, 2]
        z0 = z.take(faces[:, 0].take(face))
        dz1, dz2 = z.take(faces[:, 1].take(face)) - z0, z.take(faces[:, 2].take(face)) - z0
        # The z-buffer's arithmetic per pair, so the same heights; ties to the triangle enumerated
        # later: by its box size's place in the enumeration, then by index.
        height = z0 + l1.take(cand) * dz1 + l2.take(cand) * dz2
        place = np.full(_SMALL_BOX**2 + 1, len(classes))
        for k, (r, c, _) in enumerate(classes):
            place[(r - 1) * _SMALL_BOX + c] = k
        rank = place.take(size.take(owner) + 1) * rows.size + owner
        # Each shared node numbered by one of its pairs (the slot is not read again).
        at = node.take(cand)
        slot[at] = np.arange(cand.size, dtype=np.int32)
        keep[cand] = False
        keep[cand.take(_topmost(slot.take(at), height, rank, cand.size))] = True
    chosen = np.flatnonzero(keep)
    return TopFaces(node.take(chosen), tri.face.take(t.take(chosen)), l1.take(chosen), l2.take(chosen))


def top_heights(points: FloatArray, faces: IntArray, top: TopFaces) -> FloatArray:
    """Return the height of each of ``top``'s nodes, (k,) float64, with the z-buffer's arithmetic.

    The first corner's z plus the weighted rises to the other two, as :func:`rasterize_top`
    computes a pair's height, so the same bits as its height grid at those nodes.
    """
    z = points[:, 2]
    f = faces.take(top.face, axis=0)
    z0 = z.take(f[:, 0])
    out: FloatArray = z0 + top.l1 * (z.take(f[:, 1]) - z0) + top.l2 * (z.take(f[:, 2]) - z0)
    return out


def _topmost(node: np.ndarray, height: FloatArray, rank: IntArray, n_nodes: int) -> IntArray:
    """Return the positions of the pairs of greatest ``height`` at each node (< ``n_nodes``), ties to top ``rank``."""
    best = np.full(n_nodes, -np.inf)
    _scatter_max(best, node, height)
    tied = np.flatnonzero(height == best.take(node))
    at, place = node.take(tied), rank.take(tied)
    last = np.full(n_nodes, -1, dtype=np.int64)
    _scatter_max(last, at, place)
    won: IntArray = tied[place == last.take(at)]
    return won


def _z_buffer(
    points: FloatArray, faces: IntArray, origin: FloatArray, cell: float, shape: tuple[int, int]
) -> tuple[FloatArray, IntArray, FloatArray, FloatArray]:
    """Flat (ny · nx,) topmost height (−inf where none), face (−1), and barycentric l1, l2 (unset where none)."""
    ny, nx = shape
    # Per face: the first corner's z and the rises to the other two (contiguous columns; the
    # same differences as taken per pair from (m, 3) rows, so the same heights).
    z = points[:, 2]
    z0 = z[faces[:, 0]]
    dz1, dz2 = z[faces[:, 1]] - z0, z[faces[:, 2]] - z0
    best = np.full(ny * nx, -np.inf)
    best_face = np.full(ny * nx, -1, dtype=np.int64)
    # Weights are read at covered nodes only: no fill (a preview's image is mostly empty).
    w1, w2 = np.empty(ny * nx), np.empty(ny * nx)
    for owner, node, l1, l2 in _covering_pairs(points, faces, origin, cell, shape):
        h = z0.take(owner) + l1 * dz1.take(owner) + l2 * dz2.take(owner)
        _scatter_max(best, node, h)
        # A later chunk that raises a node's maximum rewrites its face here too.
        win = np.flatnonzero(h == best[node])
        at = node.take(win)
        best_face[at] = owner.take(win)
        w1[at] = l1.take(win)
        w2[at] = l2.take(win)
    return best, best_face, w1, w2


def _scatter_max(best: np.ndarray, index: np.ndarray, values: np.ndarray) -> None:
    """``np.maximum.at(best, index, values)`` for finite values (floats or integers), by rounds of plain assignment.

    Each round writes the candidates still above their node's maximum; one of the writes to a
    node lands, so its maximum rises and the candidates left are above it.  A node covered k
    times takes at most k rounds, typically 2–3 in all, ~5× faster than ``ufunc.at`` here.
    Ties keep the value already there, as ``np.maximum`` does.
    """
    cand = np.flatnonzero(values > best[index])
    while cand.size:
        at, v = index.take(cand), values.take(cand)
        best[at] = v
        cand = cand[v > best[at]]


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
    node's barycentric weights of the triangle's second and third corners.  The order depends on
    the triangles only, never on the chunk size: first the triangles of each common small
    bounding-box size (rows, columns), size by size, then the rest; within each group triangle
    by triangle (increasing index), each triangle's nodes row by row.
    """
    nx = shape[1]
    tri, rows, cols = _triangles(points, faces, origin, cell, shape)
    classes, left, _ = _box_classes(rows, cols)
    for r, c, members in classes:
        step = max(1, _CHUNK // (r * c))
        for first in range(0, members.size, step):
            t, node, l1, l2 = _box_pairs(tri, members[first : first + step], r, c, nx)
            yield tri.face.take(t), node, l1, l2
    for t, node, l1, l2 in _expanded_pairs(tri, left, rows[left], cols[left], nx):
        yield tri.face.take(t), node, l1, l2


def _triangles(
    points: FloatArray, faces: IntArray, origin: FloatArray, cell: float, shape: tuple[int, int]
) -> tuple[_Triangles, IntArray, IntArray]:
    """Return the terms of the triangles whose bounding box may hold a node, each box's rows and columns.

    Those of a box that holds none (kept where they are few) have 0 rows.
    """
    ny, nx = shape
    # Node units, one coordinate at a time (contiguous gathers; the same operations as on
    # (n, 2) rows, so the same bits).
    x = (points[:, 0] - origin[0]) / cell
    y = (points[:, 1] - origin[1]) / cell
    corners = np.ascontiguousarray(faces.T)
    x0, x1, x2 = x.take(corners[0]), x.take(corners[1]), x.take(corners[2])
    y0, y1, y2 = y.take(corners[0]), y.take(corners[1]), y.take(corners[2])
    lo_x = np.ceil(np.minimum(np.minimum(x0, x1), x2) - 1e-9).astype(np.int64)
    lo_y = np.ceil(np.minimum(np.minimum(y0, y1), y2) - 1e-9).astype(np.int64)
    hi_x = np.floor(np.maximum(np.maximum(x0, x1), x2) + 1e-9).astype(np.int64)
    hi_y = np.floor(np.maximum(np.maximum(y0, y1), y2) + 1e-9).astype(np.int64)
    np.clip(lo_x, 0, nx, out=lo_x)
    np.clip(lo_y, 0, ny, out=lo_y)
    np.clip(hi_x, -1, nx - 1, out=hi_x)
    np.clip(hi_y, -1, ny - 1, out=hi_y)
    cols = np.maximum(hi_x - lo_x + 1, 0)
    rows = np.maximum(hi_y - lo_y + 1, 0)
    # Most triangles of a fine mesh on a coarser grid cover no node: drop them before any
    # per-pair work.  Where nearly all hold one (a preview's), all are kept, without the ten
    # gathers, the empty boxes given no rows (so no size class, no nodes).
    holds = (cols > 0) & (rows > 0)
    if 8 * int(np.count_nonzero(holds)) >= 7 * holds.size:
        active = np.arange(holds.size)
        rows[~holds] = 0
    else:
        active = np.flatnonzero(holds)
        cols, rows, lo_x, lo_y = cols.take(active), rows.take(active), lo_x.take(active), lo_y.take(active)
        x0, x1, x2 = x0.take(active), x1.take(active), x2.take(active)
        y0, y1, y2 = y0.take(active), y1.take(active), y2.take(active)
    # Per-triangle constants of the barycentric solve; a zero determinant gives NaN weights,
    # which every inside test rejects.
    e1x, e1y = x1 - x0, y1 - y0
    e2x, e2y = x2 - x0, y2 - y0
    with np.errstate(divide="ignore", invalid="ignore"):
        det = e1x * e2y - e1y * e2x
        inv = np.where(np.abs(det) > 1e-12, 1.0 / det, np.nan)
    return _Triangles(active, lo_x, lo_y, x0, y0, e1x, e1y, e2x, e2y, inv), rows, cols


def _box_classes(rows: IntArray, cols: IntArray) -> tuple[list[tuple[int, int, IntArray]], IntArray, IntArray]:
    """Return the common small box sizes ``(rows, cols, members)`` in enumeration order, the rest, the size keys.

    A triangle's key: (r − 1) · 4 + c − 1 for an r × c box (both ≤ 4), −1 for a larger or empty
    box; the rest leaves out the empty boxes (no rows).
    """
    holds = rows > 0
    size = np.where(holds & (rows <= _SMALL_BOX) & (cols <= _SMALL_BOX), (rows - 1) * _SMALL_BOX + cols - 1, -1)
    by_size = np.bincount(size[size >= 0], minlength=_SMALL_BOX**2)
    rest = holds
    classes = []
    for key in np.flatnonzero(by_size >= _MIN_CLASS):
        members = np.flatnonzero(size == key)
        rest[members] = False
        r, c = divmod(int(key), _SMALL_BOX)
        classes.append((r + 1, c + 1, members))
    return classes, np.flatnonzero(rest), size


class _Triangles(NamedTuple):
    """Per-triangle terms of :func:`_covering_pairs` (node units), for the triangles covering a node's box."""

    face: IntArray  # the triangle's index in ``faces``
    lo_x: IntArray  # first column and row of the bounding box
    lo_y: IntArray
    ax: FloatArray  # first corner
    ay: FloatArray
    e1x: FloatArray  # edges to the second and third corners
    e1y: FloatArray
    e2x: FloatArray
    e2y: FloatArray
    inv: FloatArray  # 1 / determinant, NaN when degenerate


def _barycentric(tri: _Triangles, t: IntArray, px: FloatArray, py: FloatArray) -> tuple[FloatArray, FloatArray]:
    """l1, l2 of nodes at offsets ``px``, ``py`` from the first corners of triangles ``t`` (broadcast)."""
    k = tri.inv.take(t)
    l1 = (px * tri.e2y.take(t) - py * tri.e2x.take(t)) * k
    l2 = (tri.e1x.take(t) * py - tri.e1y.take(t) * px) * k
    return l1, l2


def _inside(l1: FloatArray, l2: FloatArray) -> BoolArray:
    inside: BoolArray = (l1 >= -1e-9) & (l2 >= -1e-9) & (l1 + l2 <= 1.0 + 1e-9)
    return inside


def _box_pairs(
    tri: _Triangles, t: IntArray, rows: int, cols: int, nx: int, *, ordered: bool = True
) -> tuple[IntArray, IntArray, FloatArray, FloatArray]:
    """Covering pairs ``(triangle, node, l1, l2)`` of ``t``, whose boxes all have ``rows`` × ``cols`` nodes.

    Triangles as indices into ``tri``.  Worked as (rows, cols, n) arrays (triangles innermost:
    long contiguous loops) instead of expanding each triangle's nodes with repeats; the same
    operations per pair, so the same bits.  ``ordered``: triangle by triangle, each one's nodes
    row by row; else in the arrays' own order (cheaper, for a caller that needs no order).
    """
    lo_x, lo_y = tri.lo_x.take(t), tri.lo_y.take(t)
    px = ((lo_x + np.arange(cols)[:, None]) - tri.ax.take(t))[None]  # (1, cols, n)
    py = ((lo_y + np.arange(rows)[:, None]) - tri.ay.take(t))[:, None]  # (rows, 1, n)
    l1, l2 = _barycentric(tri, t, px, py)
    inside = _inside(l1, l2)
    if ordered:
        # Triangle by triangle, each one's nodes row by row: a transposed view, no copy.
        which, i, j = np.nonzero(inside.transpose(2, 0, 1))
        box = i * cols + j
        flat = box * t.size + which
    else:
        flat = np.flatnonzero(inside)
        box, which = np.divmod(flat, t.size)
    # Node of each box position relative to the box's first node, then of each box's first node.
    offset = (np.arange(rows)[:, None] * nx + np.arange(cols)).ravel()
    node = (lo_y * nx + lo_x).take(which) + offset.take(box)
    return t.take(which), node, l1.reshape(-1).take(flat), l2.reshape(-1).take(flat)


def _expanded_pairs(
    tri: _Triangles, t: IntArray, rows: IntArray, cols: IntArray, nx: int
) -> Iterator[tuple[IntArray, IntArray, FloatArray, FloatArray]]:
    """Covering pairs of triangles ``t`` (indices into ``tri``), any box size: boxes expanded to rows, rows to nodes."""
    for first, stop in _chunks(cols * rows):
        # Two expansions instead of one with a division: triangles into their rows, rows into
        # their nodes (the same pairs in the same order).
        tri_rows = rows[first:stop]
        row_tri = np.repeat(t[first:stop], tri_rows)
        row_cols = np.repeat(cols[first:stop], tri_rows)
        ii_row = tri.lo_y[row_tri] + _ramp(tri_rows)
        owner = np.repeat(row_tri, row_cols)
        jj = np.repeat(tri.lo_x[row_tri], row_cols) + _ramp(row_cols)
        # Row terms once per (triangle, row), repeated along the row: the same products.
        py_row = ii_row - tri.ay[row_tri]
        py_e2x = np.repeat(py_row * tri.e2x[row_tri], row_cols)
        e1x_py = np.repeat(tri.e1x[row_tri] * py_row, row_cols)
        px = jj - tri.ax[owner]
        k = tri.inv[owner]
        l1 = (px * tri.e2y[owner] - py_e2x) * k
        l2 = (e1x_py - tri.e1y[owner] * px) * k
        inside = np.flatnonzero(_inside(l1, l2))
        ii = np.repeat(ii_row, row_cols).take(inside)
        yield owner.take(inside), ii * nx + jj.take(inside), l1.take(inside), l2.take(inside)


def _ramp(counts: IntArray) -> IntArray:
    """``0 .. counts[k] − 1`` for each k, concatenated."""
    starts = np.cumsum(counts) - counts
    ramp: IntArray = np.arange(int(counts.sum())) - np.repeat(starts, counts)
    return ramp


def _chunks(counts: IntArray) -> Iterator[tuple[int, int]]:
    """Owner ranges ``[first, stop)`` holding at most ``_CHUNK`` items each (at least one owner)."""
    ends = np.cumsum(counts)
    first = 0
    while first < counts.size:
        base = int(ends[first - 1]) if first else 0
        stop = max(int(np.searchsorted(ends, base + _CHUNK, side="right")), first + 1)
        yield first, stop
        first = stop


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
