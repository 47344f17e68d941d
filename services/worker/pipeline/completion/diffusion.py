"""The study's diffusion fill, reproduced as described (so that it can be beaten fairly).

Depth is sampled to a ``diffusion_rows``-row grid; unknown cells are filled with the nearest
observed depth, relaxed by ``diffusion_sweeps`` four-neighbour Jacobi sweeps with observed cells
held fixed, then smoothed by ``diffusion_blurs`` 3×3 box blurs (observed cells still fixed);
a fixed-seed multi-scale noise of ``diffusion_noise_fraction`` × the 5–95 % depth range (peak
amplitude) is added where unobserved; the grid is triangulated and back-projected and
triangles whose depth span exceeds ``max(diffusion_max_span_m, diffusion_max_span_fraction ×
range)`` are dropped.  Each sweep is one vectorised numpy step.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from services.worker.pipeline.completion.grid import (
    drop_unused_vertices,
    grid_faces,
    grid_points,
    sample_grid,
)
from services.worker.pipeline.params import CloudParams, CompletionParams
from services.worker.pipeline.types import Float32Array, FloatArray, IntArray
from shared.schemas import Calibration

#: Noise octaves, in grid cells per random node; amplitudes halve with each finer octave.
_NOISE_OCTAVES = (24, 12, 6, 3)


def multiscale_noise(shape: tuple[int, int], seed: int) -> FloatArray:
    """Fixed-seed smooth noise with peak amplitude 1.

    Parameters
    ----------
    shape : (R, C)
    seed : int

    Returns
    -------
    noise : (R, C) float64
        Sum of bilinearly upsampled uniform random grids at ``_NOISE_OCTAVES``, scaled to
        ``max |noise| = 1``.
    """
    rng = np.random.default_rng(seed)
    total = np.zeros(shape)
    for level, cells in enumerate(_NOISE_OCTAVES):
        coarse = rng.uniform(-1.0, 1.0, (shape[0] // cells + 2, shape[1] // cells + 2))
        fine = ndimage.zoom(coarse, (shape[0] / (coarse.shape[0] - 1), shape[1] / (coarse.shape[1] - 1)), order=1)
        total += 0.5**level * fine[: shape[0], : shape[1]]
    peak = float(np.abs(total).max())
    return total / peak if peak > 0 else total


def diffusion_mesh(
    depth: Float32Array, calib: Calibration, params: CompletionParams, cloud_params: CloudParams
) -> tuple[FloatArray, IntArray]:
    """Fill and triangulate a depth map the way the study's diffusion method did.

    Parameters
    ----------
    depth, calib, params, cloud_params
        As :func:`~.terrain.terrain_mesh` takes them (depth: (H, W) float32 metres, NaN or
        outside the cloud's depth range unknown).

    Returns
    -------
    vertices, faces : (n, 3) float64 metres (camera frame), (m, 3) int64
        As :func:`~.terrain.terrain_mesh`'s first two.
    """
    height, width = depth.shape
    rows = min(params.diffusion_rows, height)
    cols = max(2, round(width * rows / height))
    v = np.linspace(0.0, height - 1.0, rows)
    u = np.linspace(0.0, width - 1.0, cols)
    z, observed = sample_grid(depth, u, v, (cloud_params.depth_min_m, cloud_params.depth_max_m))
    fixed = z[observed]
    _, (ii, jj) = ndimage.distance_transform_edt(~observed, return_indices=True)
    filled = z[ii, jj]
    for _ in range(params.diffusion_sweeps):
        padded = np.pad(filled, 1, mode="edge")
        filled = 0.25 * (padded[:-2, 1:-1] + padded[2:, 1:-1] + padded[1:-1, :-2] + padded[1:-1, 2:])
        filled[observed] = fixed
    for _ in range(params.diffusion_blurs):
        filled = ndimage.uniform_filter(filled, size=3, mode="nearest")
        filled[observed] = fixed
    lo, hi = np.percentile(fixed, [5.0, 95.0])
    depth_range = float(hi - lo)
    noise = params.diffusion_noise_fraction * depth_range * multiscale_noise(filled.shape, params.seed)
    filled = np.where(observed, filled, filled + noise)
    points = grid_points(filled, u, v, calib)
    faces, _ = grid_faces(points, np.ones_like(observed))
    zf = filled.ravel()[faces]
    span = zf.max(axis=1) - zf.min(axis=1)
    faces = faces[span <= max(params.diffusion_max_span_m, params.diffusion_max_span_fraction * depth_range)]
    vertices, faces, _ = drop_unused_vertices(points.reshape(-1, 3), faces)
    return vertices, faces
