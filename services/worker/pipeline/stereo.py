"""Stages 1–2 — stereo: the matcher's input preparation, its search range and the default matcher.

Owns :func:`prepare_pair` (a decoded pair checked, turned grey, brought to the working size and
checked for texture), :func:`match_pair` and what the default method runs: the search range
(:func:`disparity_search_range`, :func:`estimate_search_range`) and ``sgbm-refined`` — ours,
on OpenCV's semi-global block matching: the calibrated search range, a small block with weaker
penalties, the left border padded so it is matched at all, a full left-right consistency check
against a right-view match, and background filling of short occlusion gaps (the filters are
the geometry leaf's, :mod:`~services.worker.pipeline.geometry.image`).  Every other method
(the study's ``sgbm`` and ``sgbm-wls``, the learned matchers) is dispatched to
:mod:`services.worker.pipeline.stereo_alternatives`, which the default job never enters.
Disparity convention: ``(H, W)`` float32 pixels, left ``(u, v)`` ↔ right ``(u − d, v)``,
NaN = invalid (as the study, d ≤ 0 is invalid).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, TypedDict, Unpack

import numpy as np
import numpy.typing as npt

from services.worker.pipeline.checks import check_same_shape, check_shape
from services.worker.pipeline.geometry.image import (
    fill_small_gaps,
    left_right_consistency,
    lr_disagreement,
    masked_median,
    to_grey,
)
from services.worker.pipeline.learned.runtime import LearnedConfig
from services.worker.pipeline.params import InputParams, LearnedParams, StereoParams
from shared.errors import CalibrationError, ImageSizeMismatchError, InputShapeError, NoTextureError
from shared.schemas import Calibration, StereoMethod

Float32Array = npt.NDArray[np.float32]

#: OpenCV's SGBM works in whole multiples of 16 disparities.
_DISPARITY_STEP = 16
#: SGBM returns fixed-point disparities with 4 fractional bits.
_FIXED_POINT = 16.0
CLASSICAL_METHODS = frozenset({StereoMethod.sgbm, StereoMethod.sgbm_wls, StereoMethod.sgbm_refined})


def prepare_pair(
    left: npt.NDArray[Any],
    right: npt.NDArray[Any],
    calib: Calibration | None,
    params: InputParams,
    *,
    max_work_pixels: int | None = None,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], Calibration | None]:
    """Check a decoded pair, convert it to grey and bring it to the working size.

    Parameters
    ----------
    left, right : (H, W) or (H, W, 3) uint8, uint16 or float
        The rectified pair as decoded (:func:`services.worker.prepare.load_image`).
    calib : Calibration or None
        Calibration of the pair; rescaled to the image size when it refers to another
        resolution of the same aspect ratio, and again when the pair is downsized.
    params : InputParams
        ``min_texture_std`` and the gradient-texture thresholds.
    max_work_pixels : int, optional
        Downscale above this many pixels before matching (the deployment's
        ``MARSPRINT_MAX_WORK_PIXELS``); None matches at the input size.

    Returns
    -------
    left, right : (h, w) float32
        Grey levels in [0, 1] at the working size (h·w ≤ ``max_work_pixels``).
    calib : Calibration or None
        The calibration at (w, h).

    Raises
    ------
    ImageSizeMismatchError
        Left and right differ in size.
    CalibrationError
        The calibration's aspect ratio differs from the images'.
    NoTextureError
        An image is nearly uniform or has almost no gradient to match.
    """
    for img, label in ((left, "left"), (right, "right")):
        if not isinstance(img, np.ndarray) or img.ndim not in (2, 3):
            check_shape(img, ("H", "W"), label)
    if left.shape[:2] != right.shape[:2]:
        (hl, wl), (hr, wr) = left.shape[:2], right.shape[:2]
        raise ImageSizeMismatchError(
            f"left image is {wl}x{hl} but right image is {wr}x{hr}; a rectified pair has equal sizes",
            left=(wl, hl),
            right=(wr, hr),
        )
    grey_l, grey_r = to_grey(left), to_grey(right)
    height, width = grey_l.shape
    if calib is not None and (calib.width, calib.height) != (width, height):
        calib = _calibration_for_size(calib, width, height)
    if max_work_pixels is not None and width * height > max_work_pixels:
        import cv2

        scale = math.sqrt(max_work_pixels / (width * height))
        size = (max(1, int(width * scale)), max(1, int(height * scale)))
        grey_l = np.asarray(cv2.resize(grey_l, size, interpolation=cv2.INTER_AREA), dtype=np.float32)
        grey_r = np.asarray(cv2.resize(grey_r, size, interpolation=cv2.INTER_AREA), dtype=np.float32)
        if calib is not None:
            calib = calib.rescaled(*size)
    for grey, label in ((grey_l, "left"), (grey_r, "right")):
        _check_texture(grey, label, params)
    return grey_l, grey_r, calib


def _calibration_for_size(calib: Calibration, width: int, height: int) -> Calibration:
    sx, sy = width / calib.width, height / calib.height
    if abs(sx / sy - 1.0) > 0.01:
        raise CalibrationError(
            f"calibration is for {calib.width}x{calib.height} but the images are {width}x{height}: "
            "the aspect ratios differ, so it belongs to another camera or crop",
            calibration_size=(calib.width, calib.height),
            image_size=(width, height),
        )
    return calib.rescaled(width, height)


def _check_texture(grey: npt.NDArray[np.float32], label: str, params: InputParams) -> None:
    std = float(grey.std())
    if std < params.min_texture_std:
        raise NoTextureError(
            f"{label} image is nearly uniform (grey std {std * 255:.2f} of 255 levels); nothing to match",
            image=label,
            grey_std=std,
        )
    # Largest of the horizontal and vertical neighbour differences, per pixel.
    grad = np.zeros_like(grey)
    np.maximum(grad[:, 1:], np.abs(np.diff(grey, axis=1)), out=grad[:, 1:])
    np.maximum(grad[1:, :], np.abs(np.diff(grey, axis=0)), out=grad[1:, :])
    textured = float((grad > params.gradient_threshold).mean())
    if textured < params.min_gradient_fraction:
        raise NoTextureError(
            f"{label} image has almost no texture: {textured:.2%} of pixels have a visible gradient "
            f"(need {params.min_gradient_fraction:.0%})",
            image=label,
            textured_fraction=textured,
        )


def disparity_search_range(
    width: int,
    params: StereoParams,
    *,
    calib: Calibration | None = None,
    max_disparity: int | None = None,
    depth_range_m: tuple[float, float] | None = None,
) -> int:
    """Choose the number of disparities to search.

    Parameters
    ----------
    width : int
        Image width, pixels.
    params : StereoParams
        ``num_disparities`` (fallback) and ``disparity_margin``.
    calib : Calibration, optional
        Its ``ndisp`` bounds the search; otherwise with ``depth_range_m`` the nearest depth
        gives d_max = fx·B / z_min − doffs, widened by ``disparity_margin``.
    max_disparity : int, optional
        Explicit bound, pixels; wins over everything else.
    depth_range_m : (float, float), optional
        (z_min, z_max) in metres.

    Returns
    -------
    int
        A multiple of 16 covering disparities ``[0, n)``, at most the largest multiple of 16
        below ``width``.

    Raises
    ------
    InputShapeError
        The image is too narrow for even 16 disparities.
    """
    cap = (width - 1) // _DISPARITY_STEP * _DISPARITY_STEP
    if cap < _DISPARITY_STEP:
        raise InputShapeError(
            f"image width {width} px is too narrow for stereo matching (need > {_DISPARITY_STEP})",
            name="left",
            actual_shape=(width,),
            expected_shape=("W > 16",),
        )
    wanted: float
    if max_disparity is not None:
        wanted = float(max_disparity)
    elif calib is not None and calib.ndisp is not None:
        wanted = float(calib.ndisp)
    elif calib is not None and depth_range_m is not None:
        d_max = calib.fx * calib.baseline_m / depth_range_m[0] - calib.doffs
        wanted = d_max * params.disparity_margin
    else:
        wanted = float(params.num_disparities)
    n = math.ceil(max(wanted, 1.0) / _DISPARITY_STEP) * _DISPARITY_STEP
    return int(min(n, cap))


@dataclass(frozen=True)
class StereoMatch:
    """A matched pair's disparity, its per-pixel uncertainty and a learned matcher's run info.

    Attributes
    ----------
    disparity : (H, W) float32, pixels
        NaN invalid.
    learned_info : dict or None
        What the learned matcher did (None for classical matchers).
    sigma_px : (H, W) float32, pixels, or None
        One-sigma disparity error (:func:`~services.worker.pipeline.stereo_sigma.disparity_sigma`),
        NaN where the disparity is; None only when the caller asked for no uncertainty.
    """

    disparity: Float32Array
    learned_info: dict[str, Any] | None = None
    sigma_px: Float32Array | None = None


class MatchOptions(TypedDict, total=False):
    """Keyword arguments of :func:`match_pair` besides the pair, method and parameters."""

    calib: Calibration | None
    max_disparity: int | None
    depth_range_m: tuple[float, float] | None
    iters: int | None
    learned: LearnedConfig | None
    learned_params: LearnedParams | None


def compute_disparity(
    left: Float32Array, right: Float32Array, method: StereoMethod, params: StereoParams, **options: Unpack[MatchOptions]
) -> Float32Array:
    """Return :func:`match_pair`'s disparity, (H, W) float32 pixels, NaN invalid."""
    return match_pair(left, right, method, params, with_sigma=False, **options).disparity


def match_pair(
    left: Float32Array,
    right: Float32Array,
    method: StereoMethod,
    params: StereoParams,
    *,
    calib: Calibration | None = None,
    max_disparity: int | None = None,
    depth_range_m: tuple[float, float] | None = None,
    iters: int | None = None,
    learned: LearnedConfig | None = None,
    learned_params: LearnedParams | None = None,
    with_sigma: bool = True,
) -> StereoMatch:
    """Match a rectified pair: the left-view disparity and the learned matcher's run information.

    Parameters
    ----------
    left, right : (H, W) float32
        Rectified grey images in [0, 1] (as :func:`prepare_pair`
        returns them).
    method : StereoMethod
        Matcher.
    params : StereoParams
        Matcher settings.
    calib, max_disparity, depth_range_m
        Bound the search range, see :func:`disparity_search_range`.
    iters : int, optional
        Refinement iterations of iterative learned matchers (RAFT-Stereo); None = the
        checkpoint's default.
    learned : LearnedConfig, optional
        Weights and device of the learned matchers (None: nothing configured).
    learned_params : LearnedParams, optional
        Tiling and post-processing knobs of the learned matchers (default ``DEFAULT_PARAMS``).
    with_sigma : bool
        Estimate the per-pixel uncertainty ``sigma_px`` (default; False skips its ~0.1 s/MP).

    Returns
    -------
    StereoMatch
        ``disparity`` (H, W) float32 in pixels, NaN = invalid; ``sigma_px`` (H, W) float32
        pixels; ``learned_info`` for learned matchers.
    """
    check_shape(left, ("H", "W"), "left")
    check_same_shape(left, right, ("left", "right"))
    method = StereoMethod(method)
    bounded = max_disparity is not None or (
        calib is not None and (calib.ndisp is not None or depth_range_m is not None)
    )
    n_disp = disparity_search_range(
        left.shape[1], params, calib=calib, max_disparity=max_disparity, depth_range_m=depth_range_m
    )
    if max_disparity is None and calib is not None and calib.ndisp is None and depth_range_m is not None:
        # A depth range bounds the search only loosely (z_min = 5 cm is thousands of pixels):
        # measure the scene's own range on a coarse probe and search just beyond it.
        n_disp = estimate_search_range(left, right, params, n_disp)
    if method is not StereoMethod.sgbm_refined:
        from services.worker.pipeline import stereo_alternatives

        disp, info = stereo_alternatives.match_alternative(
            left, right, method, params, n_disp, max_disparity=n_disp if bounded else None,
            iters=iters, learned=learned, learned_params=learned_params,
        )  # fmt: skip
        return StereoMatch(disp, info, _sigma(left, right, disp, params, None, with_sigma))
    disp, lr = _sgbm_refined(_to_uint8(left), _to_uint8(right), params, n_disp, with_lr=with_sigma)
    return StereoMatch(disp, None, _sigma(left, right, disp, params, lr, with_sigma))


def _sigma(
    left: Float32Array, right: Float32Array, disp: Float32Array, params: StereoParams,
    lr: Float32Array | None, wanted: bool,
) -> Float32Array | None:  # fmt: skip
    if not wanted:
        return None
    from services.worker.pipeline.stereo_sigma import disparity_sigma

    return disparity_sigma(left, right, disp, params, lr_disagreement=lr)


def estimate_search_range(left: Float32Array, right: Float32Array, params: StereoParams, cap: int) -> int:
    """Measure how many disparities a pair needs with a coarse, wide probe match.

    Parameters
    ----------
    left, right : (H, W) float32
        Rectified grey images in [0, 1].
    params : StereoParams
        ``range_probe_width`` (probe resolution), ``range_percentile`` and
        ``disparity_margin``.
    cap : int
        Upper bound (a multiple of 16, from the calibration and depth range).

    Returns
    -------
    int
        A multiple of 16 in [32, cap]: the probe's high-percentile disparity, rescaled to full
        resolution and widened by the margin plus one probe pixel.  ``cap`` when the probe
        finds too few consistent matches to judge.
    """
    import cv2

    height, width = left.shape
    scale = max(1.0, width / params.range_probe_width)
    if scale <= 1.0:
        return cap
    size = (max(32, round(width / scale)), max(16, round(height / scale)))
    small_l = _to_uint8(np.asarray(cv2.resize(left, size, interpolation=cv2.INTER_AREA), dtype=np.float32))
    small_r = _to_uint8(np.asarray(cv2.resize(right, size, interpolation=cv2.INTER_AREA), dtype=np.float32))
    probe_cap = (size[0] - 1) // _DISPARITY_STEP * _DISPARITY_STEP
    n_small = min(probe_cap, math.ceil(cap / scale / _DISPARITY_STEP) * _DISPARITY_STEP)
    if n_small < _DISPARITY_STEP:
        return cap
    matcher = _refined_matcher(params, n_small)
    disp_l = _match_padded(matcher, small_l, small_r, n_small)
    mirrored = _match_padded(
        matcher, np.ascontiguousarray(small_r[:, ::-1]), np.ascontiguousarray(small_l[:, ::-1]), n_small
    )
    consistent = left_right_consistency(disp_l, np.ascontiguousarray(mirrored[:, ::-1]), 1.0)
    values = disp_l[consistent]
    if values.size < params.range_min_fraction * disp_l.size:
        return cap
    d_high = float(np.percentile(values, params.range_percentile)) * scale
    wanted = d_high * params.disparity_margin + scale
    n = math.ceil(wanted / _DISPARITY_STEP) * _DISPARITY_STEP
    return int(min(cap, max(2 * _DISPARITY_STEP, n)))


def _to_uint8(grey: Float32Array) -> npt.NDArray[np.uint8]:
    if not np.issubdtype(grey.dtype, np.floating):
        raise InputShapeError(
            f"stereo input must be float grey in [0, 1], got {grey.dtype}",
            name="left",
            actual_shape=tuple(int(s) for s in grey.shape),
            expected_shape=("H", "W"),
            dtype=str(grey.dtype),
        )
    out: npt.NDArray[np.uint8] = np.clip(np.rint(grey * 255.0), 0, 255).astype(np.uint8)
    return out


def _fixed_to_float(raw: npt.NDArray[Any]) -> Float32Array:
    out: Float32Array = raw.astype(np.float32)  # a C-ordered copy, also of a column slice
    out /= np.float32(_FIXED_POINT)
    return out


def _invalid_to_nan(disp: Float32Array) -> Float32Array:
    with np.errstate(invalid="ignore"):
        disp[~(disp > 0)] = np.nan
    return disp


def _refined_matcher(params: StereoParams, n_disp: int) -> Any:
    import cv2

    b = params.refined_block_size
    # 3WAY rather than HH/HH4: equal accuracy here, and ~100 MB instead of ~1.4 GB at 1.4 MP × 256.
    # disp12MaxDiff is off: the explicit left-right check below replaces it.
    return cv2.StereoSGBM.create(
        minDisparity=0,
        numDisparities=n_disp,
        blockSize=b,
        P1=params.refined_p1_factor * b * b,
        P2=params.refined_p2_factor * b * b,
        disp12MaxDiff=-1,
        uniquenessRatio=params.refined_uniqueness_ratio,
        speckleWindowSize=params.speckle_window,
        speckleRange=params.speckle_range,
        preFilterCap=params.prefilter_cap,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )


def _match_padded(matcher: Any, a: npt.NDArray[np.uint8], b: npt.NDArray[np.uint8], pad: int) -> Float32Array:
    """Left-view disparity of (a, b) with both padded by ``pad`` reflected columns on the left."""
    import cv2

    if pad:
        a = np.asarray(cv2.copyMakeBorder(a, 0, 0, pad, 0, cv2.BORDER_REFLECT_101), dtype=np.uint8)
        b = np.asarray(cv2.copyMakeBorder(b, 0, 0, pad, 0, cv2.BORDER_REFLECT_101), dtype=np.uint8)
    # Only the unpadded columns are converted: the conversion writes them contiguously.
    return _invalid_to_nan(_fixed_to_float(np.asarray(matcher.compute(a, b))[:, pad:]))


def _sgbm_refined(
    l8: npt.NDArray[np.uint8], r8: npt.NDArray[np.uint8], params: StereoParams, n_disp: int, *, with_lr: bool
) -> tuple[Float32Array, Float32Array | None]:
    """Refined left-view disparity and |d_L − d_R| at each consistent left pixel (NaN elsewhere).

    The disagreement feeds only the uncertainty estimate: without ``with_lr`` it is None.
    """
    matcher = _refined_matcher(params, n_disp)
    pad = n_disp if params.refined_pad_left else 0
    disp_left = _match_padded(matcher, l8, r8, pad)
    # The right view's disparity is the left-view disparity of the mirrored, swapped pair.
    mirrored = _match_padded(matcher, np.ascontiguousarray(r8[:, ::-1]), np.ascontiguousarray(l8[:, ::-1]), pad)
    disp_right = np.ascontiguousarray(mirrored[:, ::-1])
    consistent = left_right_consistency(disp_left, disp_right, params.refined_lr_tolerance)
    lr = lr_disagreement(disp_left, disp_right) if with_lr else None
    disp_left[~consistent] = np.nan
    if params.refined_fill_max_gap > 0:
        disp_left = fill_small_gaps(disp_left, params.refined_fill_max_gap)
    if params.refined_median_size > 1:
        disp_left = masked_median(disp_left, params.refined_median_size)
    return disp_left, lr
