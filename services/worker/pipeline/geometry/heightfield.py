"""The height-grid solid's layout: index arithmetic shared by the solid route and its metrics.

Owns :func:`heightfield_layout` (faces and border loop of a grid closed by four walls and a
flat base), :func:`masked_layout` (the same for any set of grid cells: walls along a concave
outline, around holes too, and a base strip-triangulated between the outline's vertices), and
:func:`heightfield_grid` / :func:`masked_grid` (recognise either layout in a mesh, so the repair
deviation can use the grid's locality).  A leaf: numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.worker.pipeline.types import BoolArray, FloatArray, IntArray

__all__ = [
    "HeightGrid",
    "MaskedGrid",
    "MaskedLayout",
    "heightfield_grid",
    "heightfield_layout",
    "masked_grid",
    "masked_layout",
    "pinch_points",
]


def heightfield_layout(ny: int, nx: int) -> tuple[IntArray, IntArray]:
    """Faces and border loop of an (ny, nx) height grid closed into a solid.

    Vertex order: the ny · nx top nodes row-major, then one bottom vertex under each border
    node (in ``loop`` order), then the base centre.

    Returns
    -------
    faces : (2 (ny − 1)(nx − 1) + 3 · 2 (nx + ny − 2), 3) int64
        Top, walls, base; outward-facing (counter-clockwise seen from outside).
    loop : (2 (nx + ny − 2),) int64
        Border top nodes counter-clockwise seen from above, each corner once.
    """
    idx = np.arange(ny * nx).reshape(ny, nx)
    v00, v01 = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    v10, v11 = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    top_faces = np.concatenate([np.column_stack([v00, v01, v11]), np.column_stack([v00, v11, v10])])
    loop = np.concatenate([idx[0, :-1], idx[:-1, -1], idx[-1, :0:-1], idx[:0:-1, 0]])
    n_top, n_loop = ny * nx, loop.size
    a, b = loop, np.roll(loop, -1)
    a_low = n_top + np.arange(n_loop)
    b_low = np.roll(a_low, -1)
    walls = np.concatenate([np.column_stack([a, a_low, b]), np.column_stack([b, a_low, b_low])])
    base = np.column_stack([np.full(n_loop, n_top + n_loop), b_low, a_low])
    return np.concatenate([top_faces, walls, base]).astype(np.int64), loop


@dataclass(frozen=True)
class MaskedLayout:
    """Index layout of a height grid over a set of cells, closed by walls and a flat base.

    Vertex order: one top vertex per node a kept cell touches (``top_nodes``, flat row-major
    node indices, increasing), then one bottom vertex per outline node (``bottom_nodes``).
    """

    faces: IntArray  # (m, 3) top, walls, base; outward-facing (counter-clockwise seen from outside)
    top_nodes: IntArray  # (k,) flat node indices of the top vertices
    bottom_nodes: IntArray  # (b,) flat node indices of the bottom (outline) vertices
    n_top_faces: int  # the first n_top_faces faces are the terrain top


def pinch_points(cells: BoolArray) -> BoolArray:
    """Nodes where kept cells touch only diagonally (the solid would be pinched there).

    Parameters
    ----------
    cells : (ny - 1, nx - 1) bool

    Returns
    -------
    (ny - 2, nx - 2) bool
        True at interior node (i + 1, j + 1) when its four cells form a checkerboard.
    """
    a, b, c, d = cells[:-1, :-1], cells[:-1, 1:], cells[1:, :-1], cells[1:, 1:]
    return np.asarray((a & d & ~b & ~c) | (b & c & ~a & ~d), dtype=bool)


def masked_layout(cells: BoolArray) -> MaskedLayout:
    """Faces of the solid over the kept cells of an (ny, nx) node grid: top, walls, flat base.

    Each kept cell (i, j), between nodes (i, j) and (i + 1, j + 1), gives two top triangles.
    Every cell edge between a kept and a dropped cell (or the grid's border) gives a vertical
    wall quad down to z = 0, oriented with the kept cell on its inside, so the walls follow a
    concave outline and go round holes.  The base is triangulated row of cells by row: each run
    of kept cells is a strip between the outline nodes on its two row lines, zipped into
    triangles, so interior base nodes are never made and every base edge is shared with the
    neighbouring strip or a wall.  Manifold by construction when no node is a pinch point
    (:func:`pinch_points`): then every outline node has exactly two outline edges.

    Parameters
    ----------
    cells : (ny - 1, nx - 1) bool
        Cells of the print; at least one, none touching another only at a corner.

    Returns
    -------
    MaskedLayout

    Raises
    ------
    ValueError
        No cell is kept, or cells touch only diagonally (remove those pinches first).
    """
    cells = np.asarray(cells, dtype=bool)
    if cells.ndim != 2 or not cells.any():
        raise ValueError("a masked height grid needs a 2-D cell mask with at least one cell")
    if pinch_points(cells).any():
        raise ValueError("cells touch only at a corner: the solid would not be a manifold")
    ny, nx = cells.shape[0] + 1, cells.shape[1] + 1
    used = np.zeros((ny, nx), dtype=bool)
    for di in (0, 1):
        for dj in (0, 1):
            used[di : ny - 1 + di, dj : nx - 1 + dj] |= cells
    index = np.full((ny, nx), -1, dtype=np.int64)
    top_nodes = np.flatnonzero(used)
    index.ravel()[top_nodes] = np.arange(top_nodes.size)
    ci, cj = np.nonzero(cells)
    v00, v01, v10, v11 = index[ci, cj], index[ci, cj + 1], index[ci + 1, cj], index[ci + 1, cj + 1]
    top = np.concatenate([np.column_stack([v00, v01, v11]), np.column_stack([v00, v11, v10])])

    # Outline edges, directed with the kept cell on the left seen from above.
    pad = np.pad(cells, 1)  # pad[i + 1, j + 1] = cells[i, j]
    below, above = pad[:-1, 1:-1], pad[1:, 1:-1]  # (ny, nx - 1): cells on either side of row-line edges
    left, right = pad[1:-1, :-1], pad[1:-1, 1:]  # (ny - 1, nx): cells on either side of column-line edges
    node = np.arange(ny * nx).reshape(ny, nx)
    starts, ends = [], []
    for keep, a, b in (
        (above & ~below, node[:, :-1], node[:, 1:]),  # bottom edge of a kept cell: eastward
        (below & ~above, node[:, 1:], node[:, :-1]),  # top edge: westward
        (left & ~right, node[:-1, :], node[1:, :]),  # east edge: northward
        (right & ~left, node[1:, :], node[:-1, :]),  # west edge: southward
    ):
        starts.append(a[keep])
        ends.append(b[keep])
    e_from, e_to = np.concatenate(starts), np.concatenate(ends)
    bottom_nodes = np.unique(e_from)
    low = np.full(ny * nx, -1, dtype=np.int64)
    low[bottom_nodes] = top_nodes.size + np.arange(bottom_nodes.size)
    flat_index = index.ravel()
    a, b = flat_index[e_from], flat_index[e_to]
    a_low, b_low = low[e_from], low[e_to]
    walls = np.concatenate([np.column_stack([a, a_low, b]), np.column_stack([b, a_low, b_low])])
    base = _base_strips(cells, low.reshape(ny, nx))
    faces = np.concatenate([top, walls, base]).astype(np.int64)
    return MaskedLayout(faces, top_nodes.astype(np.int64), bottom_nodes.astype(np.int64), int(top.shape[0]))


def _base_strips(cells: BoolArray, low: IntArray) -> IntArray:
    """Downward-facing base triangles: each run of kept cells zipped between its outline nodes."""
    outline = low >= 0
    tris: list[IntArray] = []
    edges = np.diff(np.pad(cells.astype(np.int8), ((0, 0), (1, 1))), axis=1)  # +1 run start, -1 run end
    for i in range(cells.shape[0]):
        run_starts = np.flatnonzero(edges[i] == 1)
        run_ends = np.flatnonzero(edges[i] == -1)  # node column of the run's east side
        for a, e in zip(run_starts, run_ends, strict=True):
            bottom = a + np.flatnonzero(outline[i, a : e + 1])  # node columns on row line i
            top = a + np.flatnonzero(outline[i + 1, a : e + 1])  # and on row line i + 1
            tris.append(_zip_strip(low[i, bottom], bottom, low[i + 1, top], top))
    return np.concatenate(tris) if tris else np.zeros((0, 3), dtype=np.int64)


def _zip_strip(b_idx: IntArray, b_x: IntArray, t_idx: IntArray, t_x: IntArray) -> IntArray:
    """Triangulate the strip between two sorted rows of vertices (same first and last x), facing down.

    Walks both rows left to right, always advancing the row whose next vertex is nearer, so
    every triangle has two vertices on one row and one on the other (never degenerate).
    """
    # Advance events: the bottom row's vertices 1.., then the top row's, in x order (bottom first on ties).
    x = np.concatenate([b_x[1:], t_x[1:]])
    is_top = np.concatenate([np.zeros(b_x.size - 1, dtype=bool), np.ones(t_x.size - 1, dtype=bool)])
    order = np.lexsort((is_top, x))
    is_top = is_top[order]
    p = np.cumsum(~is_top) - (~is_top)  # bottom vertex before each event
    q = np.cumsum(is_top) - is_top  # top vertex before each event
    # Counter-clockwise from above: (B[p], B[p+1], T[q]) or (B[p], T[q+1], T[q]); reversed to face down.
    first = b_idx[p]
    second = np.where(is_top, t_idx[np.minimum(q + 1, t_idx.size - 1)], b_idx[np.minimum(p + 1, b_idx.size - 1)])
    third = t_idx[q]
    return np.column_stack([first, third, second])


@dataclass(frozen=True)
class HeightGrid:
    """A mesh recognised as a height-grid solid: node (i, j) at ``(j * cell, i * cell, heights[i, j])``."""

    heights: FloatArray  # (ny, nx), all > 0
    cell: float


def heightfield_grid(vertices: FloatArray, faces: IntArray) -> HeightGrid | None:
    """Recognise the exact :func:`heightfield_layout` solid in a mesh, else ``None``.

    Checks every face index and every vertex position (grid nodes, bottom loop at z = 0 under
    the border, base centre), so a ``HeightGrid`` describes the mesh's surface exactly.
    """
    n = vertices.shape[0]
    if n < 9 or vertices[0, 1] != 0.0:
        return None
    nx = int(np.argmax(vertices[:, 1] > vertices[0, 1]))
    if nx < 2:
        return None
    ny, rest = divmod(n - 1 - 2 * nx + 4, nx + 2)  # n = ny nx + 2 (nx + ny − 2) + 1
    if rest or ny < 2:
        return None
    expected, loop = heightfield_layout(ny, nx)
    if faces.shape != expected.shape or not np.array_equal(faces, expected):
        return None
    cell = float(vertices[1, 0] - vertices[0, 0])
    top = vertices[: ny * nx]
    jj, ii = np.meshgrid(np.arange(nx), np.arange(ny))
    scale = max(cell * max(nx, ny), 1e-300)
    tol = 1e-9 * scale
    heights = top[:, 2].reshape(ny, nx)
    bottom = vertices[ny * nx : ny * nx + loop.size]
    centre = vertices[-1]
    ok = (
        cell > 0
        and np.abs(top[:, 0] - jj.ravel() * cell).max() <= tol
        and np.abs(top[:, 1] - ii.ravel() * cell).max() <= tol
        and heights.min() > 0
        and np.abs(bottom[:, :2] - top[loop, :2]).max() <= tol
        and np.abs(bottom[:, 2]).max() == 0.0
        and centre[2] == 0.0
    )
    return HeightGrid(heights, cell) if ok else None


@dataclass(frozen=True)
class MaskedGrid:
    """A mesh recognised as a masked height-grid solid (:func:`masked_layout` vertex order)."""

    cells: BoolArray  # (ny - 1, nx - 1) kept cells
    heights: FloatArray  # (ny, nx) top heights, NaN at nodes no kept cell touches
    cell: float
    layout: MaskedLayout


def masked_grid(vertices: FloatArray, faces: IntArray) -> MaskedGrid | None:
    """Recognise the exact :func:`masked_layout` solid in a mesh, else ``None``.

    The top vertices are those above z = 0 (a print's base is at z = 0, its top above); their
    faces give the kept cells, and the mesh must then equal the layout of those cells face for
    face, with every vertex at its node (outline vertices at z = 0 under their top node).
    """
    n = vertices.shape[0]
    if n < 8 or faces.shape[0] < 12:
        return None
    top = vertices[:, 2] > 0
    k = int(np.argmin(top)) if not top.all() else n
    if k < 4 or top[k:].any() or np.any(vertices[k:, 2] != 0.0):
        return None
    xy = vertices[:k, :2]
    steps = np.diff(np.unique(xy[:, 0]))
    if steps.size == 0:
        return None
    cell = float(steps.min())
    if not cell > 0:
        return None
    ij = np.rint(xy / cell).astype(np.int64)  # (k, 2): column, row
    scale = cell * max(int(ij.max()), 1)
    if np.abs(xy - ij * cell).max() > 1e-9 * scale or ij.min() < 0:
        return None
    nx, ny = int(ij[:, 0].max()) + 1, int(ij[:, 1].max()) + 1
    if nx < 2 or ny < 2:
        return None
    is_top_face: BoolArray = np.asarray((faces < k).all(axis=1), dtype=bool)
    n_top_faces = int(np.argmin(is_top_face)) if not is_top_face.all() else faces.shape[0]
    if n_top_faces % 2 or n_top_faces == 0 or is_top_face[n_top_faces:].any():
        return None
    first = faces[: n_top_faces // 2, 0]  # each cell's first triangle starts at its (i, j) node
    cells = np.zeros((ny - 1, nx - 1), dtype=bool)
    ci, cj = ij[first, 1], ij[first, 0]
    if ci.max() > ny - 2 or cj.max() > nx - 2:
        return None
    cells[ci, cj] = True
    try:
        layout = masked_layout(cells)
    except ValueError:
        return None
    if (
        layout.top_nodes.size != k
        or layout.faces.shape != faces.shape
        or not np.array_equal(layout.faces, faces)
        or not np.array_equal(ij[:, 1] * nx + ij[:, 0], layout.top_nodes)
    ):
        return None
    bottom = vertices[k:, :2]
    bi, bj = np.divmod(layout.bottom_nodes, nx)
    if np.abs(bottom - np.column_stack([bj, bi]) * cell).max() > 1e-9 * scale:
        return None
    heights = np.full(ny * nx, np.nan)
    heights[layout.top_nodes] = vertices[:k, 2]
    return MaskedGrid(cells, heights.reshape(ny, nx), cell, layout)
