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
from services.worker.pipeline.depth_cut import camera_ground, print_scale_mm_per_m, range_sigma, tolerance_cut
from services.worker.pipeline.geometry.dem import FramePoints
from services.worker.pipeline.mosaic.frames import CAMERA_FRAME, camera_to_rover_enu, rover_frame_name
from services.worker.pipeline.types import FloatArray
from shared.errors import CancelledError, InputError, NoValidDepthError
from shared.schemas import STUDY_CALIBRATION

if TYPE_CHECKING:
    from services.worker.pipeline.run import RunContext, RunInput

# The depth cut's functions are re-exported for the mosaic modules that import them from here.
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
    rng = z * np.linalg.norm(rays, axis=-1)  # distance from the camera centre, metres
    sig_d = sigma_d if sigma_d is not None else np.full(z.shape, params.stereo.sigma_floor_px)
    sigma_r = range_sigma(z, sig_d, rays, work)
    keep = valid & np.isfinite(sig_d) & (rng > params.mosaic.min_range_m) & (z > depth_range[0])
    # Camera models make depths metric: the print tolerance sets the far cut unless the user set
    # depth_max_m; an upload keeps its depth range (JobOptions.depth_min_m/max_m), as a single-pair job does.
    depth_max = options.depth_max_m if job.camera_models is None else options.stated_depth_max_m()
    if depth_max is not None:
        keep &= z < depth_max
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
        enu, centre = camera_ground(pts, grid_keep, job.up, params)
        frame = CAMERA_FRAME
    if job.camera_models is not None and depth_max is None:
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
