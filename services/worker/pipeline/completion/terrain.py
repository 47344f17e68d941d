"""Our completion, ``terrain``: observed depth kept, holes filled by a sparse smooth solve.

Design (why each step):

* The depth map is meshed on an image grid at ``terrain_stride`` (the study's back-projection
  stride), so observed geometry keeps that full resolution instead of the study's 96-row grid.
* Holes are filled in **inverse depth**: a plane in the scene is exactly linear in ``(u, v)``
  there, so a robust plane fit in inverse depth (any tilted ground, seen from any camera pose)
  is the prior, and only the residual relief is interpolated.
* The residual is filled by the **trend**: the tension-spline energy ``|Δr|² + |∇r|² / ℓ²``
  on top of the plane, every observed cell held fixed — slopes continue smoothly across the
  rim for about ``ℓ``, then the fill relaxes.  A slope is only worth continuing as far as the
  observed slopes stay correlated, so ``ℓ = λ``, the correlation length of the observed
  relief's gradient, measured per depth map (see :func:`.fills.gradient_correlation_length`; capped
  at ``terrain_tension_cells``).  Where data hold the fill on both sides (a hole, a shadow
  strip) the trend is an interpolation and is kept; where the unknown region runs out of the
  image (an edge band) it is an extrapolation, and there the trend is blended, by
  ``ρ(d) = exp(−d² / 2λ²)`` of the distance ``d`` to the nearest observed cell, into a
  **conservative** fill that carries no slope at all (the nearest observed value, smoothed,
  see :func:`.fills.conservative_fill`; the study's diffusion fill done exactly).  So a wide edge
  band over a ridge or a step does not overshoot.  Where the plane is tilted past
  ``terrain_ground_tilt_deg`` it is the ground seen obliquely, and that fill is kept within the
  relief the data show about it (:func:`.fills.within_relief`): beyond a rover view's far edge a
  fill holding the last range would stand up as a wall.
* A hole enclosed by observations takes the trend or the **strike-following** fill (diffusion
  along the strike of the rim's relief, :mod:`.anisotropic`), whichever predicts a held-out
  rim of observed cells ``λ`` wide better (see :func:`.fills.strike_share`): a thin plate bends a
  scarp crossing a large hole into an overshooting ramp, the strike fill continues it straight.
* Each vertex carries an uncertainty ``σ`` of the same kriging form: ``σ² = s²(1 − ρ(d)²)``,
  ``s`` the observed residual's standard deviation (the relief the data show), converted to
  depth along the ray — 0 on observed cells, growing to the relief's spread far from data.
* The fill is bounded to the observed footprint: every hole enclosed by observations is
  filled; unknown regions open to the image border only within ``terrain_max_extrapolation``
  (fraction of the image diagonal) of an observed pixel; filled depth outside the depth range
  (sky above a horizon) is dropped.
* The grid is triangulated as one surface; only triangles that span a depth jump larger than
  ``terrain_max_depth_ratio`` (real occlusion boundaries, where a grid mesh would hang a
  curtain from a rock to the ground far behind it) are cut, and the largest connected piece
  (faces joined through shared edges, as the topology metric counts them) is returned.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy import ndimage

from services.worker.pipeline.completion.fills import blend_fills, distance_to_observed
from services.worker.pipeline.completion.grid import (
    drop_unused_vertices,
    grid_face_components,
    grid_faces,
    grid_points,
    sample_grid,
)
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


def fit_inverse_depth_plane(u: FloatArray, v: FloatArray, w: FloatArray, *, iterations: int = 3) -> FloatArray:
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
        kept = residual[keep]
        sigma = 1.4826 * np.median(np.abs(kept - np.median(kept)))
        if not sigma > 0:
            break
        inliers = np.abs(residual) <= 3.0 * sigma
        if inliers.sum() < 3 or np.array_equal(inliers, keep):
            # Too few inliers left to define a plane, or the same ones again (every further
            # refit would repeat this one): the last fit stands.
            break
        keep = inliers
    return coeffs


def plane_tilt_deg(coeffs: FloatArray, calib: Calibration) -> float:
    """Angle between a fitted inverse-depth plane's normal and the optical axis, degrees.

    ``w = a·u + b·v + c`` is the scene plane ``n·X = 1`` with ``n = (a·fx, b·fy, c + a·cx + b·cy)``
    in the camera frame (pinhole back-projection), so the tilt is ``atan(|(n_x, n_y)| / |n_z|)``.

    Parameters
    ----------
    coeffs : (3,) float64
        ``(a, b, c)`` of :func:`fit_inverse_depth_plane`, 1/(metres·pixel) and 1/metres.
    calib : Calibration

    Returns
    -------
    tilt : float, degrees in [0, 90]
        0 for a plane facing the camera, towards 90 for ground seen at grazing angles.
    """
    a, b, c = (float(x) for x in coeffs)
    normal = np.array([a * calib.fx, b * calib.fy, c + a * calib.cx + b * calib.cy])
    return float(np.degrees(np.arctan2(np.hypot(normal[0], normal[1]), abs(normal[2]))))


def fill_region(observed: BoolArray, max_distance_cells: float, *, distance: FloatArray | None = None) -> BoolArray:
    """Unknown cells the fill may reach.

    Parameters
    ----------
    observed : (R, C) bool
    max_distance_cells : float
        How far (grid cells) an unknown region that is open to the image border may be
        extrapolated from the nearest observed cell.
    distance : (R, C) float64, optional
        Each cell's distance (cells) to the nearest observed cell, when the caller has it.

    Returns
    -------
    region : (R, C) bool
        Holes fully enclosed by observations, plus border-open unknown cells within reach.
    """
    labels, _ = ndimage.label(~observed)
    border = np.unique(np.r_[labels[0], labels[-1], labels[:, 0], labels[:, -1]])
    enclosed = ~observed & ~np.isin(labels, border[border > 0])
    if distance is None:
        distance = ndimage.distance_transform_edt(~observed)
    near = distance <= max_distance_cells
    return np.asarray(enclosed | (~observed & near), dtype=bool)


def terrain_mesh(
    depth: Float32Array, calib: Calibration, params: CompletionParams, cloud_params: CloudParams
) -> tuple[FloatArray, IntArray, FloatArray, dict[str, Any]]:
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
    sigma : (n,) float64, metres
        Per-vertex 1-σ uncertainty of the depth along the vertex's ray: 0 on observed cells,
        ``z² · s · sqrt(1 − ρ²)`` on filled ones (``s``: observed residual spread, inverse depth).
    info : dict
        ``filled_cells``, ``observed_cells``, ``cut_faces``, ``dropped_faces`` (pieces other
        than the largest), ``correlation_cells`` (λ) and ``relief_sigma_inv_m`` (``s``).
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
    transform = distance_to_observed(observed)
    region = fill_region(observed, params.terrain_max_extrapolation * diagonal_cells, distance=transform[0])
    ground = plane_tilt_deg(coeffs, calib) > params.terrain_ground_tilt_deg
    w_fill, rho, length = blend_fills(
        w, plane, observed, region, params.terrain_tension_cells, plane_is_ground=ground, transform=transform
    )
    spread = float(np.std((w - plane)[observed]))
    w_full = np.where(observed, w, w_fill)
    with np.errstate(invalid="ignore", divide="ignore"):
        z_full = np.where(w_full > 0, 1.0 / w_full, np.nan)
        valid = (observed | region) & (z_full > cloud_params.depth_min_m) & (z_full < cloud_params.depth_max_m)
    sigma_grid = np.where(observed, 0.0, z_full**2 * spread * np.sqrt(np.clip(1.0 - rho**2, 0.0, 1.0)))
    points = grid_points(z_full, u, v, calib)
    faces, face_cell = grid_faces(points, valid)
    z_flat = z_full.ravel()
    za, zb, zc = z_flat[faces[:, 0]], z_flat[faces[:, 1]], z_flat[faces[:, 2]]
    jump = np.maximum(np.maximum(za, zb), zc) / np.minimum(np.minimum(za, zb), zc)
    kept = np.flatnonzero(jump <= params.terrain_max_depth_ratio)
    cut = int(faces.shape[0] - kept.size)
    labels = grid_face_components(face_cell[kept], valid.shape)
    dropped = 0
    if labels.size:
        largest = np.bincount(labels).argmax()
        dropped = int((labels != largest).sum())
        kept = kept[labels == largest]
    vertices, faces, (sigma,) = drop_unused_vertices(points.reshape(-1, 3), faces[kept], sigma_grid.ravel())
    info = {
        "observed_cells": int(observed.sum()),
        "filled_cells": int((valid & ~observed).sum()),
        "cut_faces": cut,
        "dropped_faces": dropped,
        "correlation_cells": length,
        "relief_sigma_inv_m": spread,
    }
    return vertices, faces, np.asarray(sigma, dtype=np.float64), info
