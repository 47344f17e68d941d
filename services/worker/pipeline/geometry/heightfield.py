"""The height-grid solid's layout: index arithmetic shared by the solid route and its metrics.

Owns :func:`heightfield_layout` (faces and border loop of a grid closed by four walls and a
flat base) and :func:`heightfield_grid` (recognise that layout in a mesh, so the repair
deviation can use the grid's locality).  A leaf: numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.worker.pipeline.types import FloatArray, IntArray

__all__ = ["HeightGrid", "heightfield_grid", "heightfield_layout"]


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
