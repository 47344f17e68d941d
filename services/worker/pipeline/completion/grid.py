"""Image-grid meshes: sample a depth map on a grid, triangulate it, back-project it.

Shared by the grid-based completions (``diffusion``, ``terrain``).  A grid vertex ``(r, c)``
sits at pixel ``(u[c], v[r])``; faces are wound counter-clockwise seen from the camera.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from services.worker.pipeline.completion.cloud import pixel_rays
from services.worker.pipeline.types import BoolArray, Float32Array, FloatArray, IntArray
from shared.schemas import Calibration


def sample_grid(
    depth: Float32Array, u: FloatArray, v: FloatArray, depth_range_m: tuple[float, float]
) -> tuple[FloatArray, BoolArray]:
    """Read a depth map at grid pixels and mark the usable samples.

    Parameters
    ----------
    depth : (H, W) float32, metres
        NaN marks unknown depth.
    u : (C,) float64, pixels
        Grid columns (rounded to the nearest pixel).
    v : (R,) float64, pixels
        Grid rows.
    depth_range_m : (float, float)
        ``(zmin, zmax)``; samples outside count as unknown.

    Returns
    -------
    z : (R, C) float64, metres
    observed : (R, C) bool
        Finite and strictly inside the range.
    """
    z = depth[np.rint(v).astype(int)[:, None], np.rint(u).astype(int)[None, :]].astype(np.float64)
    with np.errstate(invalid="ignore"):
        observed = np.isfinite(z) & (z > depth_range_m[0]) & (z < depth_range_m[1])
    return z, observed


def grid_points(depth_grid: FloatArray, u: FloatArray, v: FloatArray, calib: Calibration) -> FloatArray:
    """Back-project a depth grid.

    Parameters
    ----------
    depth_grid : (R, C) float64, metres
    u : (C,) float64, pixels
        Column pixel coordinate of each grid column.
    v : (R,) float64, pixels
        Row pixel coordinate of each grid row.
    calib : Calibration

    Returns
    -------
    points : (R, C, 3) float64, metres
        Camera-frame position of every grid vertex (NaN where the depth is NaN).
    """
    uu, vv = np.meshgrid(u, v)
    return pixel_rays(uu, vv, calib) * depth_grid[..., None]


def triangulate_grid(points: FloatArray, valid: BoolArray) -> tuple[FloatArray, IntArray, IntArray]:
    """Triangulate the valid vertices of a grid (:func:`grid_faces`), faces on the valid vertices.

    Parameters
    ----------
    points, valid : (R, C, 3) float64, (R, C) bool
        As :func:`grid_faces` takes them.

    Returns
    -------
    vertices : (n, 3) float64
        The valid grid vertices, row-major.
    faces : (m, 3) int64
        Counter-clockwise seen from the camera (normals toward it).
    grid_index : (n,) int64
        Flat grid index ``r * C + c`` of each vertex.
    """
    faces, _ = grid_faces(points, valid)
    grid_index = np.flatnonzero(valid.ravel())
    remap = np.full(valid.size, -1, dtype=np.int64)
    remap[grid_index] = np.arange(grid_index.size)
    return points.reshape(-1, 3)[grid_index], remap[faces], grid_index.astype(np.int64)


def grid_faces(points: FloatArray, valid: BoolArray) -> tuple[IntArray, IntArray]:
    """Triangles over the valid vertices of a grid, two per full cell, by flat grid index.

    Cells with four valid corners are split along their shorter 3-D diagonal (a ridge or step
    running diagonally is then not sawn into teeth); cells with three valid corners get the
    one triangle those corners make, so boundaries are not left ragged.  The grid-based
    completions filter these faces and then keep the vertices they use
    (:func:`drop_unused_vertices` of ``points.reshape(-1, 3)``): one renumbering, not two.

    Parameters
    ----------
    points : (R, C, 3) float64
        Grid vertex positions.
    valid : (R, C) bool
        Vertices that exist.

    Returns
    -------
    faces : (m, 3) int64
        Flat grid indices ``r * C + c`` of the corners, counter-clockwise seen from the camera
        (normals toward it).
    face_cell : (m,) int64
        Where each face lies, ``4 · (r · (C − 1) + c) + k``: its cell ``(r, c)`` (top-left
        vertex) and the cell corner it leaves out, ``k`` = 0 top-left, 1 top-right,
        2 bottom-left, 3 bottom-right (what :func:`grid_face_components` reads).
    """
    rows, cols = valid.shape
    # Cell corners as (R − 1, C − 1) slices of the grid: a top-left, b top-right, c bottom-left,
    # d bottom-right.
    corner = {"a": np.s_[:-1, :-1], "b": np.s_[:-1, 1:], "c": np.s_[1:, :-1], "d": np.s_[1:, 1:]}
    va, vb, vc, vd = (valid[corner[k]].ravel() for k in "abcd")
    full = va & vb & vc & vd
    # Diagonal lengths (the products and sums of np.linalg.norm, so the same bits), of every
    # cell at once on the slices: only the full cells' are read.
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    with np.errstate(invalid="ignore"):
        ad = np.sqrt(sum((q[corner["a"]] - q[corner["d"]]) ** 2 for q in (x, y, z)))
        bc = np.sqrt(sum((q[corner["b"]] - q[corner["c"]]) ** 2 for q in (x, y, z)))
    split_ad = full & (ad < bc).ravel()
    split_bc = full & ~split_ad
    # Per kind of face: its cells, then its corners as offsets from the cell's top-left vertex
    # (a 0, b 1, c C, d C + 1) and the corner it leaves out (0 a, 1 b, 2 c, 3 d).
    kinds = [split_ad, split_ad, split_bc, split_bc, ~va & vb & vc & vd, va & ~vb & vc & vd]
    kinds += [va & vb & ~vc & vd, va & vb & vc & ~vd]
    abd, adc, abc, bdc = (0, 1, cols + 1), (0, cols + 1, cols), (0, 1, cols), (1, cols + 1, cols)
    corners = np.array([abd, adc, abc, bdc, bdc, adc, abd, abc])
    left_out = np.array([2, 1, 3, 0, 0, 1, 2, 3])
    cells = [np.flatnonzero(kind) for kind in kinds]
    count = [cell.size for cell in cells]
    cell = np.concatenate(cells)
    # Built at once from the cells, in the order the kinds list them (no per-kind gathers).
    faces = (cell + cell // (cols - 1))[:, None] + np.repeat(corners, count, axis=0)
    face_cell = 4 * cell + np.repeat(left_out, count)
    return faces.astype(np.int64, copy=False), face_cell.astype(np.int64, copy=False)


#: Pixels of a face in its cell's 3 × 3 block of :func:`grid_face_components`' image, by the cell
#: corner it leaves out (rows: top-left, top-right, bottom-left, bottom-right left out).  A face
#: holds the middle pixel of each cell side it contains and the block corner between them; the
#: block centre joins a cell's two faces (they share its diagonal).
_BLOCK_PIXELS = np.array(
    [
        [(1, 2), (2, 2), (2, 1)],  # (b, d, c): right and bottom sides
        [(1, 0), (2, 0), (2, 1)],  # (a, d, c): left and bottom
        [(0, 1), (0, 2), (1, 2)],  # (a, b, d): top and right
        [(0, 1), (0, 0), (1, 0)],  # (a, b, c): top and left
    ]
)


def grid_face_components(face_cell: IntArray, shape: tuple[int, int]) -> IntArray:
    """Label the edge-connected pieces of (a subset of) :func:`grid_faces`' faces.

    :func:`~services.worker.pipeline.geometry.mesh.face_components` with ``shared="edge"``,
    same labels, without sorting edges: a grid face's edges are its cell's sides and one
    diagonal, so each cell becomes a 3 × 3 block of pixels (:data:`_BLOCK_PIXELS`) and
    4-connected pixels are faces sharing an edge.  A block's side column or row holds only
    faces containing that side, so pixels touch across blocks exactly where both cells' faces
    hold their shared side; within a block, only the centre joins the two faces.

    Parameters
    ----------
    face_cell : (m,) int64
        :func:`grid_faces`' ``face_cell`` of each face kept (any subset, any order).
    shape : (R, C)
        The grid's vertex shape.

    Returns
    -------
    labels : (m,) int64
        Component of each face, 0..k−1 numbered in the order of each component's first face
        (as ``csgraph.connected_components`` numbers the faces' graph).
    """
    if face_cell.size == 0:
        return np.zeros(0, dtype=np.int64)
    cell_rows, cell_cols = shape[0] - 1, shape[1] - 1
    width = 3 * cell_cols
    cell, left_out = face_cell >> 2, face_cell & 3
    # Flat image index of block pixel (i, j) of cell (r, c): 3·cell + 6·C'·r + (width·i + j).
    corner = 3 * cell + 2 * width * (cell // cell_cols)
    offset = _BLOCK_PIXELS[..., 0] * width + _BLOCK_PIXELS[..., 1]  # (4, 3)
    pixels = corner[:, None] + offset[left_out]
    image = np.zeros(3 * cell_rows * width, dtype=bool)
    image[pixels] = True
    # A cell holds two faces only when they are its two halves: its centre joins them.
    two = np.flatnonzero(np.bincount(cell, minlength=cell_rows * cell_cols) == 2)
    image[3 * two + 2 * width * (two // cell_cols) + width + 1] = True
    labelled, _ = ndimage.label(image.reshape(3 * cell_rows, width))
    found = labelled.ravel()[pixels[:, 0]]
    # Renumber by first face: ndimage numbers pieces in raster order.
    first = np.full(int(found.max()) + 1, found.size, dtype=np.int64)
    np.minimum.at(first, found, np.arange(found.size))
    rank = np.empty_like(first)
    rank[np.argsort(first, kind="stable")] = np.arange(first.size)
    return np.asarray(rank[found], dtype=np.int64)


def drop_unused_vertices(
    vertices: FloatArray, faces: IntArray, *extra: npt.NDArray[np.generic]
) -> tuple[FloatArray, IntArray, list[npt.NDArray[np.generic]]]:
    """Remove vertices no face uses, renumbering faces (and per-vertex ``extra`` arrays).

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64
    *extra : (n, ...) arrays
        Per-vertex attributes filtered the same way.

    Returns
    -------
    vertices : (k, 3) float64
    faces : (m, 3) int64
    extra : list of (k, ...) arrays
    """
    used = np.zeros(vertices.shape[0], dtype=bool)
    used[faces.ravel()] = True
    remap = np.cumsum(used) - 1
    return vertices[used], remap[faces].astype(np.int64, copy=False), [e[used] for e in extra]
