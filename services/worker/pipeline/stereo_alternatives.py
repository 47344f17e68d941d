"""The matchers besides the default: the study's ``sgbm`` and ``sgbm-wls``, and the learned ones' dispatch.

Owns what :func:`services.worker.pipeline.stereo.match_pair` runs for every method but the
default ``sgbm-refined`` (``JobOptions.stereo``), so the default job never enters this module:

* ``sgbm`` — the study's exact configuration (block 7, P1 = 8·3·b², P2 = 32·3·b² on
  single-channel grey, uniqueness 10, speckle 150/2, disp12MaxDiff 1, preFilterCap 63,
  ``MODE_SGBM_3WAY``).
* ``sgbm-wls`` — the study's SGBM followed by ximgproc's WLS filter (right matcher,
  λ = 8000, σ_color = 1.5).
* learned matchers — dispatched to :mod:`services.worker.pipeline.learned`.

Disparity convention as in :mod:`~services.worker.pipeline.stereo`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from services.worker.pipeline.checks import check_shape
from services.worker.pipeline.learned.runtime import LearnedConfig
from services.worker.pipeline.params import LearnedParams, StereoParams
from services.worker.pipeline.stereo import (
    CLASSICAL_METHODS,
    Float32Array,
    _fixed_to_float,
    _invalid_to_nan,
    _to_uint8,
)
from shared.errors import StageError
from shared.schemas import StereoMethod


def match_alternative(
    left: Float32Array,
    right: Float32Array,
    method: StereoMethod,
    params: StereoParams,
    n_disp: int,
    *,
    max_disparity: int | None,
    iters: int | None,
    learned: LearnedConfig | None,
    learned_params: LearnedParams | None,
) -> tuple[Float32Array, dict[str, Any] | None]:
    """Match a rectified pair with a method other than ``sgbm-refined``.

    Parameters
    ----------
    left, right : (H, W) float32
        Rectified grey images in [0, 1].
    method : StereoMethod
        ``sgbm``, ``sgbm-wls`` or a learned matcher.
    params : StereoParams
        Matcher settings.
    n_disp : int
        Disparities searched by the classical matchers, a multiple of 16.
    max_disparity : int or None
        Bound handed to a learned matcher (None: the search range is unbounded).
    iters, learned, learned_params
        As :func:`~services.worker.pipeline.stereo.match_pair` takes them.

    Returns
    -------
    disparity : (H, W) float32, pixels
        NaN = invalid.
    learned_info : dict or None
        What the learned matcher did (None for the classical ones).
    """
    if method not in CLASSICAL_METHODS:
        from services.worker.pipeline.learned import infer_learned
        from services.worker.pipeline.params import DEFAULT_PARAMS

        run = infer_learned(
            left,
            right,
            method,
            learned or LearnedConfig(),
            max_disparity=max_disparity,
            iters=iters,
            params=learned_params or DEFAULT_PARAMS.learned,
        )
        disp = np.asarray(run.disparity)
        check_shape(disp, left.shape, "disparity")
        return _invalid_to_nan(disp.astype(np.float32)), dict(run.info)
    l8, r8 = _to_uint8(left), _to_uint8(right)
    if method is StereoMethod.sgbm:
        return _invalid_to_nan(_fixed_to_float(_study_matcher(params, n_disp).compute(l8, r8))), None
    return _sgbm_wls(l8, r8, params, n_disp), None


def _study_matcher(params: StereoParams, n_disp: int) -> Any:
    import cv2

    b = params.block_size
    # The study used OpenCV's three-channel formula (8·3·b²) although it matched single-channel
    # grey; kept as is so "sgbm" reproduces its figures.
    return cv2.StereoSGBM.create(
        minDisparity=params.min_disparity,
        numDisparities=n_disp,
        blockSize=b,
        P1=params.p1_factor * 3 * b * b,
        P2=params.p2_factor * 3 * b * b,
        disp12MaxDiff=params.disp12_max_diff,
        uniquenessRatio=params.uniqueness_ratio,
        speckleWindowSize=params.speckle_window,
        speckleRange=params.speckle_range,
        preFilterCap=params.prefilter_cap,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )


def _sgbm_wls(l8: npt.NDArray[np.uint8], r8: npt.NDArray[np.uint8], params: StereoParams, n_disp: int) -> Float32Array:
    import cv2

    if not hasattr(cv2, "ximgproc"):
        raise StageError("sgbm-wls needs OpenCV's ximgproc module (opencv-contrib-python-headless)", stage="stereo")
    left_matcher = _study_matcher(params, n_disp)
    right_matcher = cv2.ximgproc.createRightMatcher(left_matcher)
    raw_left = left_matcher.compute(l8, r8)
    raw_right = right_matcher.compute(r8, l8)
    wls = cv2.ximgproc.createDisparityWLSFilter(left_matcher)
    wls.setLambda(params.wls_lambda)
    wls.setSigmaColor(params.wls_sigma_color)
    filtered = wls.filter(raw_left, l8, disparity_map_right=raw_right)
    disp = _fixed_to_float(filtered)
    if params.wls_min_confidence > 0:
        # The confidence map is 0..255; the threshold is given on 0..1.
        confidence = wls.getConfidenceMap() / 255.0
        disp[confidence < params.wls_min_confidence] = np.nan
    return _invalid_to_nan(disp)
