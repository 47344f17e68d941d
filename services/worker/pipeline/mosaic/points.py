"""One pair's measured points, each with its range uncertainty, in the frame it can share.

:func:`pair_points` runs the per-pair half of a multi-view job — rectification (camera models),
matching with per-pixel σ_d, back-projection with σ_z = z²·σ_d / (f·B), the depth cut from the
print tolerance — and carries the points into the rover frame of the pair's site/drive, or,
for an upload without models, into its camera's robust ground frame.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from services.worker.pipeline import completion, stereo
from services.worker.pipeline.geometry.dem import FramePoints
from services.worker.pipeline.mosaic.frames import CAMERA_FRAME, camera_to_rover_enu, rover_frame_name
from services.worker.pipeline.params import PipelineParams
from services.worker.pipeline.params_mosaic import MosaicParams
from services.worker.pipeline.types import BoolArray, FloatArray
from shared.errors import CancelledError, InputError, NoValidDepthError
from shared.schemas import STUDY_CALIBRATION

if TYPE_CHECKING:
    from services.worker.pipeline.run import RunContext, RunInput

__all__ = ["pair_points", "print_scale_mm_per_m", "tolerance_cut"]

#: Progress fraction of one pair's work reached when each step starts.
_STEPS = {"rectification": 0.0, "inputs": 0.1, "stereo": 0.15, "depth": 0.8}


def _begin(ctx: RunContext, step: str) -> None:
    if ctx.should_cancel():
        raise CancelledError(f"job cancelled before stage '{step}'", stage=step)
    ctx.progress(step, _STEPS[step])


def pair_points(job: RunInput, ctx: RunContext, *, pair_id: str) -> FramePoints:
    """Measure one stereo pair: its points, with range σ, in the rover frame or its camera frame.

    Parameters
    ----------
    job : RunInput
        Raw frames with ``camera_models`` (rover pairs; ``source`` keys ``site``, ``drive``,
        ``rover_xyz`` (3,) m and ``rover_attitude`` (4,) (w, x, y, z) from the raw-image
        records), or a rectified pair with or without a ``calibration`` (uploads).
    ctx : RunContext
        Options (matcher, print size, depth range of uploads), parameters (``params.mosaic``),
        the work-pixel limit and the progress/cancel callbacks; nothing is written.
    pair_id : str
        Name of the pair within its job.

    Returns
    -------
    FramePoints
        ``points`` (N, 3) float64 metres in (e, n, u) axes of ``rover(site=…,drive=…)`` (or
        ``"rover"`` when the records name no site) for pairs with camera models in the rover
        frame, else of ``"camera"`` (x right, y forward, z up about the robust ground plane);
        ``sigma`` (N,) metres; ``info`` with the pair's provenance and stereo figures.

    Raises
    ------
    PipelineError
        The pair is unusable (see the stages); ``NoValidDepthError`` when no point survives.
    """
    params, options = ctx.params, ctx.options
    rotation: FloatArray | None = None
    translation: FloatArray | None = None
    rect_info: dict[str, Any] = {}
    left, right, calib = job.left, job.right, job.calibration
    if job.camera_models is not None:
        if job.calibration is not None:
            raise InputError("give either a calibration or camera models, not both")
        from services.worker.pipeline import rectify

        _begin(ctx, "rectification")
        pair = rectify.rectify_pair(left, right, *job.camera_models, params=params.rectify)
        left, right, calib = pair.left, pair.right, pair.calib
        if pair.rotation_cam_to_rover is not None:
            rotation = np.asarray(pair.rotation_cam_to_rover, dtype=np.float64)
            translation = np.asarray(pair.info["translation_cam_to_rover_m"], dtype=np.float64)
        rect_info = {"residuals": pair.residuals, "approximate_camera_model": pair.info.get("approximate")}
        options = options.for_raw_frames()
    _begin(ctx, "inputs")
    h0, w0 = left.shape[:2]
    assumed = calib is None
    grey_l, grey_r, prepared = stereo.prepare_pair(
        left, right, calib or STUDY_CALIBRATION.rescaled(w0, h0), params.inputs, max_work_pixels=ctx.max_work_pixels
    )
    work = prepared or STUDY_CALIBRATION.rescaled(*grey_l.shape[::-1])
    depth_range = (options.depth_min_m, options.depth_max_m)
    _begin(ctx, "stereo")
    match = stereo.match_pair(
        grey_l, grey_r, options.stereo, params.stereo, calib=work, depth_range_m=depth_range,
        iters=options.raft_iters, learned=ctx.learned, learned_params=params.learned,
    )  # fmt: skip
    _begin(ctx, "depth")
    stride = params.cloud.stride
    vv, uu = np.mgrid[0 : grey_l.shape[0] : stride, 0 : grey_l.shape[1] : stride]
    disp = match.disparity[vv, uu].astype(np.float64) + work.doffs
    sigma_d = np.asarray(match.sigma_px, dtype=np.float64)[vv, uu] if match.sigma_px is not None else None
    valid = np.isfinite(disp) & (disp > 0)
    fb = work.fx * work.baseline_m
    z = np.where(valid, fb / np.where(valid, disp, 1.0), np.nan)
    rays = completion.pixel_rays(uu.astype(np.float64), vv.astype(np.float64), work)  # (h, w, 3), unit z
    ray_len = np.linalg.norm(rays, axis=-1)
    rng = z * ray_len  # distance from the camera centre, metres
    sig_d = sigma_d if sigma_d is not None else np.full(z.shape, params.stereo.sigma_floor_px)
    # sigma_z = z^2 sigma_d / (f B), along the ray: the range error scales by the ray length.
    sigma_r = z**2 * sig_d / fb * ray_len
    keep = valid & np.isfinite(sig_d) & (rng > params.mosaic.min_range_m)
    if job.camera_models is None:
        keep &= (z > depth_range[0]) & (z < depth_range[1])
    points_cam = rays * z[..., None]
    if not keep.any():
        raise NoValidDepthError(f"pair {pair_id}: no point with a valid depth", pair_id=pair_id)
    colours = _colours(left, grey_l.shape)[vv, uu]
    pts, sig, cols, grid_keep = points_cam[keep], sigma_r[keep], colours[keep], keep
    source = dict(job.source or {})
    info: dict[str, Any] = {
        "pair_id": pair_id,
        "source": source,
        "stereo_method": str(options.stereo),
        "calibration_assumed": assumed,
        "work_size": [int(grey_l.shape[1]), int(grey_l.shape[0])],
        "focal_px": float(work.fx),
        "baseline_m": float(work.baseline_m),
        "valid_disparity_fraction": float(np.isfinite(match.disparity).mean()),
        "median_sigma_px": _median(match.sigma_px),
        **rect_info,
    }
    if rotation is not None and translation is not None:
        enu = camera_to_rover_enu(pts, rotation, translation)
        centre = camera_to_rover_enu(np.zeros((1, 3)), rotation, translation)[0]
        frame = rover_frame_name(source["site"], source["drive"]) if "site" in source else "rover"
        for key in ("site", "drive", "rover_xyz", "rover_attitude"):
            info[key] = source.get(key)
    else:
        enu, centre = _camera_ground(pts, grid_keep, job.up, params)
        frame = CAMERA_FRAME
    # Camera models make depths metric and the print tolerance decides how far to trust them; an
    # upload keeps its depth range (JobOptions.depth_min_m/max_m), as a single-pair job does.
    if job.camera_models is not None:
        scale_keep, cut = tolerance_cut(enu, sig, options.print_size_mm, params.mosaic)
        enu, sig, cols = enu[scale_keep], sig[scale_keep], cols[scale_keep]
        info["tolerance_cut"] = cut
    if enu.shape[0] == 0:
        raise NoValidDepthError(f"pair {pair_id}: no point within the print tolerance", pair_id=pair_id)
    info["points"] = int(enu.shape[0])
    info["median_sigma_m"] = float(np.median(sig))
    return FramePoints(pair_id, enu, sig, cols, centre, frame, info)


def _median(values: np.ndarray | None) -> float | None:
    if values is None or not np.isfinite(values).any():
        return None
    return float(np.nanmedian(values))


def _colours(image: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """(h, w, 3) uint8 colours of ``image`` at the working size ``shape``."""
    import cv2

    img = np.asarray(image)
    if img.dtype == np.uint16:
        img = (img // 257).astype(np.uint8)
    elif img.dtype != np.uint8:
        img = np.clip(np.rint(np.asarray(img, dtype=np.float64) * 255.0), 0, 255).astype(np.uint8)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if img.shape[:2] != tuple(shape[:2]):
        img = np.asarray(cv2.resize(img, (int(shape[1]), int(shape[0])), interpolation=cv2.INTER_AREA))
    return np.ascontiguousarray(img[..., :3])


def _camera_ground(
    points_cam: FloatArray, grid_keep: BoolArray, up: np.ndarray | None, params: PipelineParams
) -> tuple[FloatArray, FloatArray]:
    """Points and camera centre in the camera's robust ground frame (the printable stage's own)."""
    from services.worker.pipeline.geometry.transform import apply_transform
    from services.worker.pipeline.printable.frame import ground_frame

    faces = _grid_faces(grid_keep)
    if faces.shape[0] == 0:
        raise NoValidDepthError("too few neighbouring valid pixels to find the ground plane")
    transform = ground_frame(points_cam, faces, params.printing, up=up)
    return apply_transform(transform, points_cam), apply_transform(transform, np.zeros((1, 3)))[0]


def _grid_faces(keep: BoolArray) -> np.ndarray:
    """(m, 3) int64 triangles over neighbouring kept grid cells, indexed as ``points[keep]``."""
    index = np.full(keep.shape, -1, dtype=np.int64)
    index[keep] = np.arange(int(keep.sum()))
    a, b, c, d = index[:-1, :-1], index[:-1, 1:], index[1:, :-1], index[1:, 1:]
    quad = (a >= 0) & (b >= 0) & (c >= 0) & (d >= 0)
    return np.concatenate([np.stack([a[quad], c[quad], b[quad]], 1), np.stack([b[quad], c[quad], d[quad]], 1)]).astype(
        np.int64
    )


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
