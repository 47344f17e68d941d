"""The depth cut of metric stereo: range σ per point and what a print of a given size can show.

Where camera models make depths metric, each point's range error follows from the stereo
geometry, σ_z = z²·σ_d / (f·B) (σ_d the matcher's per-pixel disparity σ), and the depth cut
is derived from the print tolerance (``MosaicParams.print_tolerance_mm``): a point stays while
its σ at print scale is within it.  The multi-view path (``mosaic.points``) cuts its points
with :func:`tolerance_cut`; the single-pair job (``run.reconstruct``) cuts its depth map with
:func:`metric_depth_cut`, which calls it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from services.worker.pipeline.completion import pixel_rays
from services.worker.pipeline.params import PipelineParams
from services.worker.pipeline.params_mosaic import MosaicParams
from services.worker.pipeline.types import BoolArray, FloatArray
from shared.errors import NoValidDepthError
from shared.schemas import Calibration

__all__ = ["camera_ground", "grid_faces", "metric_depth_cut", "print_scale_mm_per_m", "range_sigma", "tolerance_cut"]


def range_sigma(z: FloatArray, sigma_d: FloatArray, rays: FloatArray, calib: Calibration) -> FloatArray:
    """1-σ range error of stereo points along their rays: σ_z = z²·σ_d / (f·B), times the ray length.

    Parameters
    ----------
    z : (...) float64, metres
        Depth along the optical axis (NaN where invalid).
    sigma_d : (...) float64, pixels
        1-σ disparity error of each pixel.
    rays : (..., 3) float64
        Camera rays with unit z (:func:`~services.worker.pipeline.completion.pixel_rays`).
    calib : Calibration
        ``fx`` (pixels) and ``baseline_m`` of the rectified pair.

    Returns
    -------
    (...) float64, metres
    """
    return np.asarray(z**2 * sigma_d / (calib.fx * calib.baseline_m) * np.linalg.norm(rays, axis=-1))


def print_scale_mm_per_m(points: FloatArray, print_size_mm: float, params: MosaicParams) -> float:
    """Print millimetres per metre of ground: the print's longest side over the points' (e, n) extent.

    Parameters
    ----------
    points : (N, 3) float64, metres, (e, n, u)
    print_size_mm : float
    params : MosaicParams
        ``extent_percentile`` trims stray points from the extent.

    Returns
    -------
    float
        mm per m (inf when the extent is zero).
    """
    p = params.extent_percentile
    lo, hi = np.percentile(points[:, :2], [p, 100.0 - p], axis=0)
    extent = float(np.max(hi - lo))
    return print_size_mm / extent if extent > 0 else float("inf")


def tolerance_cut(
    points: FloatArray, sigma: FloatArray, print_size_mm: float, params: MosaicParams
) -> tuple[BoolArray, dict[str, Any]]:
    """Keep the points whose range σ at print scale is within ``params.print_tolerance_mm``.

    The print scale follows the extent of what is kept, and the extent shrinks as far (large
    σ) points go, so the cut is repeated ``tolerance_rounds`` times.

    Parameters
    ----------
    points : (N, 3) float64, metres, (e, n, u)
    sigma : (N,) float64, metres
        1-σ range error of each point.
    print_size_mm : float
        The print's longest side.
    params : MosaicParams

    Returns
    -------
    keep : (N,) bool
    info : dict
        ``print_tolerance_mm``, ``scale_mm_per_m``, ``max_sigma_m`` (the σ kept at most) and
        ``kept_fraction``.
    """
    keep = np.isfinite(sigma)
    scale = float("inf")
    for _ in range(params.tolerance_rounds):
        if keep.sum() < 3:
            break
        scale = print_scale_mm_per_m(points[keep], print_size_mm, params)
        keep = np.isfinite(sigma) & (sigma * scale <= params.print_tolerance_mm)
    info = {
        "print_tolerance_mm": params.print_tolerance_mm,
        "scale_mm_per_m": scale,
        "max_sigma_m": params.print_tolerance_mm / scale if np.isfinite(scale) and scale > 0 else None,
        "kept_fraction": float(keep.mean()) if keep.size else 0.0,
    }
    return keep, info


def camera_ground(
    points_cam: FloatArray, grid_keep: BoolArray, up: np.ndarray | None, params: PipelineParams
) -> tuple[FloatArray, FloatArray]:
    """Points and camera centre in the camera's robust ground frame (the printable stage's own).

    Parameters
    ----------
    points_cam : (N, 3) float64, metres
        Camera frame (x right, y up, z forward): the grid's kept points, ``grid[grid_keep]``.
    grid_keep : (h, w) bool
        Which cells of the pixel grid the points are (their neighbours make the plane fit's faces).
    up : (3,) float64 or None
        Ground up in the camera frame; None: the robust plane's normal.
    params : PipelineParams
        ``printing`` sets the plane fit.

    Returns
    -------
    points : (N, 3) float64, metres
        x right, y forward (away from the camera), z up about the ground plane.
    centre : (3,) float64
        The camera centre in that frame.
    """
    from services.worker.pipeline.geometry.transform import apply_transform
    from services.worker.pipeline.printable.frame import ground_frame

    faces = grid_faces(grid_keep)
    if faces.shape[0] == 0:
        raise NoValidDepthError("too few neighbouring valid pixels to find the ground plane")
    transform = ground_frame(points_cam, faces, params.printing, up=up)
    return apply_transform(transform, points_cam), apply_transform(transform, np.zeros((1, 3)))[0]


def grid_faces(keep: BoolArray) -> np.ndarray:
    """(m, 3) int64 triangles over neighbouring kept grid cells, indexed as ``points[keep]``."""
    index = np.full(keep.shape, -1, dtype=np.int64)
    index[keep] = np.arange(int(keep.sum()))
    a, b, c, d = index[:-1, :-1], index[:-1, 1:], index[1:, :-1], index[1:, 1:]
    quad = (a >= 0) & (b >= 0) & (c >= 0) & (d >= 0)
    return np.concatenate([np.stack([a[quad], c[quad], b[quad]], 1), np.stack([b[quad], c[quad], d[quad]], 1)]).astype(
        np.int64
    )


def metric_depth_cut(
    depth: np.ndarray,
    sigma_px: np.ndarray | None,
    calib: Calibration,
    up: np.ndarray | None,
    print_size_mm: float,
    params: PipelineParams,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Cut a metric depth map to what the print can show: each kept pixel's range σ within tolerance.

    The print scale is estimated on every ``params.cloud.stride``-th pixel in the camera's
    ground frame (the frame the printable stage prints in); the σ it allows then cuts every
    pixel.

    Parameters
    ----------
    depth : (H, W) float32, metres
        NaN where invalid (the depth range already applied).
    sigma_px : (H, W) float32, pixels, or None
        The matcher's per-pixel disparity σ (non-finite pixels are dropped); None: the matcher's
        floor ``params.stereo.sigma_floor_px`` everywhere.
    calib : Calibration
        Rectified calibration at (W, H).
    up : (3,) float64 or None
        Ground up in the camera frame (the rover's, from the camera models); None: estimated.
    print_size_mm : float
        The print's longest side.
    params : PipelineParams
        ``mosaic`` (the tolerance), ``cloud.stride``, ``printing`` (the ground plane fit).

    Returns
    -------
    depth : (H, W) float32, metres
        NaN where the pixel's range σ at print scale exceeds the tolerance.
    info : dict
        :func:`tolerance_cut`'s (``print_tolerance_mm``, ``scale_mm_per_m``, ``max_sigma_m``;
        ``kept_fraction`` of the valid pixels) and ``depth_max_m``, the farthest depth kept.

    Raises
    ------
    NoValidDepthError
        No pixel is within the tolerance.
    """
    h, w = depth.shape
    vv, uu = np.mgrid[0:h, 0:w]
    z = depth.astype(np.float64)
    rays = pixel_rays(uu.astype(np.float64), vv.astype(np.float64), calib)  # (H, W, 3), unit z
    sigma_d = np.full(z.shape, params.stereo.sigma_floor_px) if sigma_px is None else sigma_px.astype(np.float64)
    sigma = range_sigma(z, sigma_d, rays, calib)
    valid = np.isfinite(z) & np.isfinite(sigma)
    s = params.cloud.stride
    grid = valid[::s, ::s]
    if not grid.any():
        raise NoValidDepthError("no pixel with a valid depth and disparity sigma")
    ground, _ = camera_ground((rays * z[..., None])[::s, ::s][grid], grid, up, params)
    _, info = tolerance_cut(ground, sigma[::s, ::s][grid], print_size_mm, params.mosaic)
    keep = valid & (sigma <= (info["max_sigma_m"] or 0.0))
    if not keep.any():
        raise NoValidDepthError(
            f"no depth is within the print tolerance ({params.mosaic.print_tolerance_mm} mm at print scale): "
            "a smaller print_size_mm shows more, or set depth_max_m to print the depths regardless"
        )
    info["kept_fraction"] = float(keep.sum() / valid.sum())
    info["depth_max_m"] = float(z[keep].max())
    return np.where(keep, depth, np.nan).astype(np.float32), info
