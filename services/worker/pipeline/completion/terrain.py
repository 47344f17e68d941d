"""Our completion, ``terrain``: observed depth kept, holes filled by a sparse smooth solve.

Design (why each step):

* The depth map is meshed on an image grid at ``terrain_stride`` (the study's back-projection
  stride), so observed geometry keeps that full resolution instead of the study's 96-row grid.
* Holes are filled in **inverse depth**: a plane in the scene is exactly linear in ``(u, v)``
  there, so a robust plane fit in inverse depth (any tilted ground, seen from any camera pose)
  is the prior, and only the residual relief is interpolated.
* The residual is interpolated by a tension-spline energy ``|Δr|² + |∇r|² / ℓ²`` with every
  observed cell held fixed, solved exactly with one ``scipy.sparse`` factorisation: slopes are
  continued smoothly across a hole (the bending term) but far from the rim the fill relaxes
  to the plane (the membrane term, length ``ℓ = terrain_tension_cells``), so extrapolation
  does not run away.
* The fill is bounded to the observed footprint: every hole enclosed by observations is
  filled; unknown regions open to the image border only within ``terrain_max_extrapolation``
  (fraction of the image diagonal) of an observed pixel; filled depth outside the depth range
  (sky above a horizon) is dropped.
* The grid is triangulated as one surface; only triangles that span a depth jump larger than
  ``terrain_max_depth_ratio`` (real occlusion boundaries, where a grid mesh would hang a
  curtain from a rock to the ground far behind it) are cut, and the largest connected piece
  is returned.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse import linalg as sparse_linalg

from services.worker.pipeline.completion.grid import (
    drop_unused_vertices,
    grid_points,
    sample_grid,
    triangulate_grid,
)
from services.worker.pipeline.geometry.mesh import face_components
from services.worker.pipeline.params import CloudParams, CompletionParams
from services.worker.pipeline.types import BoolArray, Float32Array, FloatArray, IntArray
from shared.schemas import Calibration


def grid_axis(length: int, stride: int) -> FloatArray:
    """Return the pixel coordinates ``0, stride, 2·stride, …`` plus the last pixel.

    Parameters
    ----------
    length : int
        Image size along the axis, pixels.
    stride : int

    Returns
    -------
    coords : (k,) float64, pixels
        Including ``length - 1`` so the mesh reaches the image border.
    """
    coords = np.arange(0, length, stride, dtype=np.float64)
    return coords if coords[-1] == length - 1 else np.append(coords, length - 1.0)


def fit_inverse_depth_plane(
    u: FloatArray, v: FloatArray, w: FloatArray, *, iterations: int = 3
) -> FloatArray:
    """Robustly fit ``w = a·u + b·v + c`` (a scene plane, in inverse depth).

    Parameters
    ----------
    u, v : (n,) float64, pixels
    w : (n,) float64, 1/metres
        Inverse depth of observed pixels.
    iterations : int
        Refits after discarding residuals beyond 3 robust σ (rocks, steps).

    Returns
    -------
    coeffs : (3,) float64
        ``(a, b, c)``.
    """
    design = np.stack([u, v, np.ones_like(u)], axis=1)
    keep = np.ones(u.size, dtype=bool)
    coeffs: FloatArray = np.zeros(3)
    for _ in range(iterations + 1):
        coeffs = np.asarray(np.linalg.lstsq(design[keep], w[keep], rcond=None)[0], dtype=np.float64)
        residual = w - design @ coeffs
        sigma = 1.4826 * np.median(np.abs(residual[keep] - np.median(residual[keep])))
        if not sigma > 0:
            break
        inliers = np.abs(residual) <= 3.0 * sigma
        if inliers.sum() < 3:
            # Too few inliers left to define a plane: the last fit stands.
            break
        keep = inliers
    return coeffs


def grid_laplacian(active: BoolArray) -> sparse.csr_matrix:
    """Graph Laplacian of the 4-neighbour grid restricted to ``active`` cells.

    Parameters
    ----------
    active : (R, C) bool

    Returns
    -------
    laplacian : (R·C, R·C) sparse float64
        ``degree − adjacency`` (natural, Neumann-like boundaries at inactive cells and the
        image border); rows of inactive cells are empty.
    """
    rows, cols = active.shape
    flat = np.arange(rows * cols).reshape(rows, cols)
    pairs = []
    for a, b, ok in (
        (flat[:, :-1], flat[:, 1:], active[:, :-1] & active[:, 1:]),
        (flat[:-1, :], flat[1:, :], active[:-1, :] & active[1:, :]),
    ):
        pairs.append(np.stack([a[ok], b[ok]], axis=1))
    edges = np.concatenate(pairs)
    n = rows * cols
    adjacency = sparse.coo_matrix(
        (np.ones(2 * len(edges)), (np.r_[edges[:, 0], edges[:, 1]], np.r_[edges[:, 1], edges[:, 0]])),
        shape=(n, n),
    ).tocsr()
    degree = np.asarray(adjacency.sum(axis=1)).ravel()
    return (sparse.diags(degree) - adjacency).tocsr()


def fill_region(observed: BoolArray, max_distance_cells: float) -> BoolArray:
    """Unknown cells the fill may reach.

    Parameters
    ----------
    observed : (R, C) bool
    max_distance_cells : float
        How far (grid cells) an unknown region that is open to the image border may be
        extrapolated from the nearest observed cell.

    Returns
    -------
    region : (R, C) bool
        Holes fully enclosed by observations, plus border-open unknown cells within reach.
    """
    labels, _ = ndimage.label(~observed)
    border = np.unique(np.r_[labels[0], labels[-1], labels[:, 0], labels[:, -1]])
    enclosed = ~observed & ~np.isin(labels, border[border > 0])
    near = ndimage.distance_transform_edt(~observed) <= max_distance_cells
    return np.asarray(enclosed | (~observed & near), dtype=bool)


def inpaint_residual(
    residual: FloatArray, observed: BoolArray, region: BoolArray, tension_cells: float
) -> FloatArray:
    """Solve ``(L² + L/ℓ²) r = 0`` on ``region`` with observed cells as boundary values.

    Parameters
    ----------
    residual : (R, C) float64
        Values on observed cells (others ignored).
    observed : (R, C) bool
    region : (R, C) bool
        Unknown cells to solve for.
    tension_cells : float
        ℓ, grid cells: below it the fill bends like a thin plate, beyond it it relaxes flat.

    Returns
    -------
    filled : (R, C) float64
        ``residual`` on observed cells, the solution on ``region``, NaN elsewhere.
    """
    active = observed | region
    lap = grid_laplacian(active)
    system = (lap @ lap + lap / tension_cells**2).tocsr()
    unknown = np.flatnonzero(region.ravel())
    known = np.flatnonzero(observed.ravel())
    out = np.full(residual.size, np.nan)
    out[known] = residual.ravel()[known]
    if unknown.size:
        rhs = -(system[unknown][:, known] @ out[known])
        out[unknown] = sparse_linalg.spsolve(system[unknown][:, unknown].tocsc(), rhs)
    return out.reshape(residual.shape)


def terrain_mesh(
    depth: Float32Array, calib: Calibration, params: CompletionParams, cloud_params: CloudParams
) -> tuple[FloatArray, IntArray, dict[str, Any]]:
    """Complete a depth map into one terrain surface.

    Parameters
    ----------
    depth : (H, W) float32, metres
        NaN marks unknown depth; values outside the cloud's depth range count as unknown.
    calib : Calibration
    params : CompletionParams
    cloud_params : CloudParams
        Supplies the depth range.

    Returns
    -------
    vertices : (n, 3) float64, metres
        Camera frame.
    faces : (m, 3) int64
    info : dict
        ``filled_cells``, ``observed_cells``, ``cut_faces`` and ``dropped_faces`` (pieces other
        than the largest).
    """
    height, width = depth.shape
    stride = params.terrain_stride
    u, v = grid_axis(width, stride), grid_axis(height, stride)
    z, observed = sample_grid(depth, u, v, (cloud_params.depth_min_m, cloud_params.depth_max_m))
    uu, vv = np.meshgrid(u, v)
    w = np.where(observed, 1.0 / np.where(observed, z, 1.0), np.nan)
    coeffs = fit_inverse_depth_plane(uu[observed], vv[observed], w[observed])
    plane = coeffs[0] * uu + coeffs[1] * vv + coeffs[2]
    diagonal_cells = float(np.hypot(*observed.shape))
    region = fill_region(observed, params.terrain_max_extrapolation * diagonal_cells)
    residual = inpaint_residual(w - plane, observed, region, params.terrain_tension_cells)
    w_full = np.where(observed, w, plane + residual)
    with np.errstate(invalid="ignore", divide="ignore"):
        z_full = np.where(w_full > 0, 1.0 / w_full, np.nan)
        valid = (observed | region) & (z_full > cloud_params.depth_min_m) & (z_full < cloud_params.depth_max_m)
    vertices, faces, index = triangulate_grid(grid_points(z_full, u, v, calib), valid)
    zf = z_full.ravel()[index][faces]
    jump = zf.max(axis=1) / zf.min(axis=1)
    keep = jump <= params.terrain_max_depth_ratio
    cut = int((~keep).sum())
    faces = faces[keep]
    labels = face_components(faces, vertices.shape[0])
    dropped = 0
    if labels.size:
        largest = np.bincount(labels).argmax()
        dropped = int((labels != largest).sum())
        faces = faces[labels == largest]
    vertices, faces, _ = drop_unused_vertices(vertices, faces)
    info = {
        "observed_cells": int(observed.sum()),
        "filled_cells": int((valid & ~observed).sum()),
        "cut_faces": cut,
        "dropped_faces": dropped,
    }
    return vertices, faces, info
