"""Image-grid meshes: sample a depth map on a grid, triangulate it, back-project it.

Shared by the grid-based completions (``diffusion``, ``terrain``).  A grid vertex ``(r, c)``
sits at pixel ``(u[c], v[r])``; faces are wound counter-clockwise seen from the camera.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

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
    """Triangulate the valid vertices of a grid, two triangles per full cell.

    Cells with four valid corners are split along their shorter 3-D diagonal (a ridge or step
    running diagonally is then not sawn into teeth); cells with three valid corners get the
    one triangle those corners make, so boundaries are not left ragged.

    Parameters
    ----------
    points : (R, C, 3) float64
        Grid vertex positions.
    valid : (R, C) bool
        Vertices that exist.

    Returns
    -------
    vertices : (n, 3) float64
        The valid grid vertices, row-major.
    faces : (m, 3) int64
        Counter-clockwise seen from the camera (normals toward it).
    grid_index : (n,) int64
        Flat grid index ``r * C + c`` of each vertex.
    """
    rows, cols = valid.shape
    flat = np.arange(rows * cols).reshape(rows, cols)
    a, b = flat[:-1, :-1].ravel(), flat[:-1, 1:].ravel()  # top-left, top-right
    c, d = flat[1:, :-1].ravel(), flat[1:, 1:].ravel()  # bottom-left, bottom-right
    ok = valid.ravel()
    va, vb, vc, vd = ok[a], ok[b], ok[c], ok[d]
    p = points.reshape(-1, 3)
    full = va & vb & vc & vd
    # Diagonal lengths of the full cells only, one contiguous row per coordinate (the products
    # and sums of np.linalg.norm, so the same bits).
    x, y, z = (np.ascontiguousarray(p[:, k]) for k in range(3))
    fa, fb, fc, fd = a[full], b[full], c[full], d[full]
    ad = np.sqrt((x[fa] - x[fd]) ** 2 + (y[fa] - y[fd]) ** 2 + (z[fa] - z[fd]) ** 2)
    bc = np.sqrt((x[fb] - x[fc]) ** 2 + (y[fb] - y[fc]) ** 2 + (z[fb] - z[fc]) ** 2)
    split_ad = np.zeros_like(full)
    split_ad[full] = ad < bc
    split_bc = full & ~split_ad
    candidates = [
        (split_ad, (a, b, d)),
        (split_ad, (a, d, c)),
        (split_bc, (a, b, c)),
        (split_bc, (b, d, c)),
        (~va & vb & vc & vd, (b, d, c)),
        (va & ~vb & vc & vd, (a, d, c)),
        (va & vb & ~vc & vd, (a, b, d)),
        (va & vb & vc & ~vd, (a, b, c)),
    ]
    faces_flat = np.concatenate([np.stack([i[m], j[m], k[m]], axis=1) for m, (i, j, k) in candidates])
    grid_index = np.flatnonzero(ok)
    remap = np.full(rows * cols, -1, dtype=np.int64)
    remap[grid_index] = np.arange(grid_index.size)
    return p[grid_index], remap[faces_flat], grid_index.astype(np.int64)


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
    return vertices[used], remap[faces].astype(np.int64), [e[used] for e in extra]
