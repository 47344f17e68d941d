"""Completion's first step: depth from disparity, back-projection and point-cloud clean-up.

Re-exported by :mod:`services.worker.pipeline.completion` (the job's depth step calls
``completion.depth_from_disparity``; ``complete_surface`` builds its cloud with
:func:`visible_cloud`).

The study's conventions throughout: camera frame x right, y up, z forward (metres);
``x = (u - cx) z / fx``, ``y = -(v - cy) z / fy``.  Everything is vectorised numpy/scipy,
and every step is deterministic (voxels are visited in sorted key order, the point cap uses a
fixed seed).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from services.worker.pipeline.checks import check_shape
from services.worker.pipeline.params import CloudParams
from services.worker.pipeline.types import Float32Array, FloatArray, IntArray
from shared.errors import DegenerateGeometryError, NoValidDepthError
from shared.schemas import Calibration

__all__ = [
    "backproject",
    "clean_cloud",
    "depth_from_disparity",
    "pixel_rays",
    "visible_cloud",
    "voxel_downsample",
]


def depth_from_disparity(disparity: Float32Array, calib: Calibration) -> Float32Array:
    """Convert a disparity map to metric depth, ``z = fx * B / (d + doffs)``.

    Parameters
    ----------
    disparity : (H, W) float32, pixels
        NaN marks invalid pixels.
    calib : Calibration
        Rectified pinhole calibration; ``doffs`` (Middlebury) is added to ``d``.

    Returns
    -------
    depth : (H, W) float32, metres
        NaN where the disparity is invalid or ``d + doffs <= 0`` (at or beyond infinity).
    """
    check_shape(disparity, ("H", "W"), "disparity")
    d = disparity.astype(np.float64) + calib.doffs
    with np.errstate(invalid="ignore", divide="ignore"):
        depth = np.where(d > 0, calib.fx * calib.baseline_m / d, np.nan)
    return depth.astype(np.float32)


def pixel_rays(u: FloatArray, v: FloatArray, calib: Calibration) -> FloatArray:
    """Return camera-frame rays with unit z for pixel coordinates.

    Parameters
    ----------
    u, v : (...) float64, pixels
        Column and row coordinates (any matching shape).
    calib : Calibration

    Returns
    -------
    rays : (..., 3) float64
        ``((u - cx) / fx, -(v - cy) / fy, 1)``; a point at depth ``z`` is ``z * ray``.
    """
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    return np.stack([(u - calib.cx) / calib.fx, -(v - calib.cy) / calib.fy, np.ones_like(u)], axis=-1)


def backproject(
    depth: Float32Array,
    calib: Calibration,
    *,
    stride: int,
    depth_range_m: tuple[float, float],
) -> tuple[FloatArray, IntArray]:
    """Back-project every ``stride``-th pixel with a depth inside the range.

    Parameters
    ----------
    depth : (H, W) float32, metres
        NaN marks unknown depth.
    calib : Calibration
    stride : int
        Pixel step along both axes (the study: 2), starting at pixel (0, 0).
    depth_range_m : (float, float)
        ``(zmin, zmax)``; points with ``zmin < z < zmax`` are kept.

    Returns
    -------
    points : (N, 3) float64, metres
        Camera-frame points, row-major pixel order.
    pixels : (N, 2) int64
        ``[u, v]`` pixel of each point.
    """
    check_shape(depth, ("H", "W"), "depth")
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    zmin, zmax = depth_range_m
    z = depth[::stride, ::stride].astype(np.float64)
    with np.errstate(invalid="ignore"):
        keep = np.isfinite(z) & (z > zmin) & (z < zmax)
    rows, cols = np.nonzero(keep)  # row-major, as the pixels are listed
    u, v, z = cols * stride, rows * stride, z[keep]
    points = pixel_rays(u.astype(np.float64), v.astype(np.float64), calib) * z[:, None]
    pixels = np.stack([u, v], axis=1).astype(np.int64)
    return points, pixels


def voxel_downsample(points: FloatArray, voxel: float) -> FloatArray:
    """Replace the points of each occupied voxel by their centroid.

    Parameters
    ----------
    points : (N, 3) float64
    voxel : float
        Voxel edge, same unit as ``points``; the grid is anchored at the bbox minimum.

    Returns
    -------
    centroids : (M, 3) float64
        One point per occupied voxel, in sorted voxel-key order (deterministic).
    """
    check_shape(points, ("N", 3), "points")
    keys = np.floor((points - points.min(axis=0)) / voxel).astype(np.int64)
    # One row-major integer per voxel: sorts like the (x, y, z) key rows, but a 1-D unique and
    # bincount sums are ~9x faster than a row-wise unique and np.add.at (300k points: 0.03 s).
    span = keys.max(axis=0) + 1
    if float(np.prod(span.astype(np.float64))) < 2.0**62:
        flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
        _, inverse, counts = np.unique(flat, return_inverse=True, return_counts=True)
    else:  # a voxel so fine that the grid would overflow int64: the same grouping, row-wise
        _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    sums = np.stack([np.bincount(inverse, weights=points[:, k], minlength=counts.size) for k in range(3)], axis=1)
    return np.asarray(sums / counts[:, None], dtype=np.float64)


def clean_cloud(points: FloatArray, params: CloudParams) -> FloatArray:
    """Voxel down-sample, drop statistical outliers and cap the point count (the study's clean-up).

    Parameters
    ----------
    points : (N, 3) float64, metres
    params : CloudParams
        ``voxel_fraction`` × bbox diagonal is the voxel edge; outliers are points whose mean
        distance to their ``outlier_neighbors`` nearest neighbours exceeds the cloud's mean by
        ``outlier_std_ratio`` σ; at most ``max_points`` survive, chosen with ``seed``.

    Returns
    -------
    cleaned : (M, 3) float64, metres
        ``M <= min(N, max_points)``; the same input always gives the same output.

    Raises
    ------
    DegenerateGeometryError
        Fewer than ``params.min_points`` points, before or after the clean-up, or a cloud
        with zero extent.
    """
    check_shape(points, ("N", 3), "points")
    _require_points(points, params.min_points, "point cloud")
    diagonal = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))
    if not diagonal > 0:
        raise DegenerateGeometryError("point cloud has zero extent", n_points=int(points.shape[0]))
    cloud = voxel_downsample(points, params.voxel_fraction * diagonal)
    k = min(params.outlier_neighbors, cloud.shape[0] - 1)
    if k >= 1:
        # All cores: the neighbour query dominates the clean-up, and its result is order-independent.
        dist, _ = cKDTree(cloud).query(cloud, k=k + 1, workers=-1)
        mean_dist = dist[:, 1:].mean(axis=1)  # column 0 is the point itself
        limit = mean_dist.mean() + params.outlier_std_ratio * mean_dist.std()
        cloud = cloud[mean_dist <= limit]
    if cloud.shape[0] > params.max_points:
        rng = np.random.default_rng(params.seed)
        cloud = cloud[np.sort(rng.choice(cloud.shape[0], params.max_points, replace=False))]
    _require_points(cloud, params.min_points, "cleaned point cloud")
    return cloud


def visible_cloud(depth: Float32Array, calib: Calibration, params: CloudParams) -> FloatArray:
    """Back-project a depth map and clean the cloud in one call.

    Parameters
    ----------
    depth, calib
        As :func:`backproject` takes them.
    params : CloudParams
        Stride and depth range of :func:`backproject`, then :func:`clean_cloud`'s clean-up.

    Returns
    -------
    points : (M, 3) float64, metres
        The cleaned visible cloud in the camera frame.

    Raises
    ------
    NoValidDepthError
        No pixel has a finite depth inside ``(depth_min_m, depth_max_m)``.
    DegenerateGeometryError
        Too few points survive the clean-up.
    """
    check_shape(depth, ("H", "W"), "depth")
    if not np.isfinite(depth).any():
        raise NoValidDepthError("depth map has no valid pixels", shape=tuple(depth.shape))
    points, _ = backproject(depth, calib, stride=params.stride, depth_range_m=(params.depth_min_m, params.depth_max_m))
    if points.shape[0] == 0:
        raise NoValidDepthError(
            f"no depth inside the range {params.depth_min_m}..{params.depth_max_m} m",
            depth_range_m=(params.depth_min_m, params.depth_max_m),
        )
    return clean_cloud(points, params)


def _require_points(points: FloatArray, minimum: int, what: str) -> None:
    if points.shape[0] < minimum:
        raise DegenerateGeometryError(
            f"{what} has {points.shape[0]} points, fewer than the {minimum} a surface needs",
            n_points=int(points.shape[0]),
            minimum=minimum,
        )
