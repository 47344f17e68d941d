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
    """Downward-facing base triangles: each run of kept cells zipped between its outline nodes.

    A run of kept cells in cell row i spans node columns a..e; its strip lies between the outline
    nodes of row line i (bottom) and row line i + 1 (top) in that span, both rows starting at a
    and ending at e.  Each strip is walked left to right, always advancing the row whose next
    vertex is nearer (bottom first on ties), so every triangle has two vertices on one row and
    one on the other (never degenerate).  All runs are zipped at once: strips in row-major run
    order, each strip's triangles in walking order.
    """
    n_rows, n_cells = cells.shape
    outline = low >= 0
    west = np.zeros_like(cells)
    west[:, 1:] = cells[:, :-1]
    run_of_cell = np.cumsum(cells & ~west).reshape(cells.shape) - 1  # row-major run id of each kept cell
    node_run = np.full((n_rows, n_cells + 1), -1, dtype=np.int64)  # run whose span holds the node, on row line i
    node_run[:, :-1][cells] = run_of_cell[cells]
    east_end = cells.copy()
    east_end[:, :-1] &= ~cells[:, 1:]  # the run's last cell: node column + 1 is its east end
    node_run[:, 1:][east_end] = run_of_cell[east_end]
    n_runs = int(run_of_cell.max()) + 1 if cells.any() else 0
    if n_runs == 0:
        return np.zeros((0, 3), dtype=np.int64)
    in_run = node_run >= 0
    bottom, top = in_run & outline[:-1], in_run & outline[1:]  # strip vertices on row lines i and i + 1
    # Row-major order groups each row's vertices by run, in x order.
    run_b, x_b, idx_b = node_run[bottom], np.nonzero(bottom)[1], low[:-1][bottom]
    run_t, x_t, idx_t = node_run[top], np.nonzero(top)[1], low[1:][top]
    n_b, n_t = np.bincount(run_b, minlength=n_runs), np.bincount(run_t, minlength=n_runs)
    start_b, start_t = np.cumsum(n_b) - n_b, np.cumsum(n_t) - n_t
    # Advance events: each row's vertices after its first, in (run, x) order, bottom first on ties.
    ev_b = np.flatnonzero(np.arange(run_b.size) != start_b[run_b])
    ev_t = np.flatnonzero(np.arange(run_t.size) != start_t[run_t])
    run = np.concatenate([run_b[ev_b], run_t[ev_t]])
    is_top = np.concatenate([np.zeros(ev_b.size, dtype=bool), np.ones(ev_t.size, dtype=bool)])
    order = np.lexsort((is_top, np.concatenate([x_b[ev_b], x_t[ev_t]]), run))
    run, is_top = run[order], is_top[order]
    # Global indices of the bottom / top vertex before each event: events of earlier runs and
    # earlier events of this run counted, each run's first vertex added back.
    p = start_b[run] + np.cumsum(~is_top) - (~is_top) - (np.cumsum(n_b - 1) - (n_b - 1))[run]
    q = start_t[run] + np.cumsum(is_top) - is_top - (np.cumsum(n_t - 1) - (n_t - 1))[run]
    # Counter-clockwise from above: (B[p], B[p+1], T[q]) or (B[p], T[q+1], T[q]); reversed to face down.
    first = idx_b[p]
    second = np.where(is_top, idx_t[np.minimum(q + 1, idx_t.size - 1)], idx_b[np.minimum(p + 1, idx_b.size - 1)])
    third = idx_t[q]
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
