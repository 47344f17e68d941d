"""Feature matches on a rectified pair: the right eye's residual alignment, and the rows' misalignment.

Owns SIFT matching with the ratio test and epipolar RANSAC (:func:`match_features`), the
robust fit of the right eye's residual pitch, roll and focal scale (:func:`refine_alignment`)
and the vertical-residual statistics reported for every pair (:func:`vertical_residuals`).
OpenCV and scipy are imported on first use.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from services.worker.pipeline.checks import check_shape
from services.worker.pipeline.params import DEFAULT_PARAMS, RectifyParams
from services.worker.pipeline.rectify.geometry import RectifiedGeometry

FloatArray = npt.NDArray[np.float64]

__all__ = ["match_features", "refine_alignment", "vertical_residuals"]


def _rotation(rx: float, ry: float, rz: float) -> FloatArray:
    import cv2

    rot, _ = cv2.Rodrigues(np.array([rx, ry, rz], dtype=np.float64))
    return np.asarray(rot, dtype=np.float64)


def refine_alignment(
    points_left: FloatArray,
    points_right: FloatArray,
    geometry: RectifiedGeometry,
    params: RectifyParams = DEFAULT_PARAMS.rectify,
) -> tuple[tuple[FloatArray, float] | None, dict[str, Any]]:
    """Residual pitch, roll and focal scale of the right eye from matches on a rectified pair.

    Camera models of real eyes are good to a fraction of a milliradian, nominal ones to several
    milliradians and about 1 % in focal length; what is left shows as a row offset (pitch), a
    row tilt (roll) and a row stretch (scale) between the rectified images.  This fits the
    small rotation M and scale s of the right rectified camera that bring matched rows together
    (robust soft-L1 least squares, 0.5 px scale).  Yaw is not fitted: it moves matches along
    rows only, i.e. it would change disparities and so depths, which stay the models'.

    Parameters
    ----------
    points_left, points_right : (n, 2) float64
        Matched pixels in the current rectified left and right images.
    geometry : RectifiedGeometry
        The geometry those images were rectified with.
    params : RectifyParams

    Returns
    -------
    correction : ((3, 3) float64, float) or None
        ``right_correction`` and ``right_scale`` for a geometry without them; None when not applied.
    info : dict
        ``applied``, the angles in mrad, the scale, the match count and the model-only
        residuals, or the ``reason`` it was not applied.
    """
    from scipy.optimize import least_squares

    check_shape(points_left, ("N", 2), "points_left")
    check_shape(points_right, ("N", 2), "points_right")
    if geometry.right_scale != 1.0 or not np.array_equal(geometry.right_correction, np.eye(3)):
        raise ValueError("refine_alignment expects an unrefined geometry")
    n = int(points_left.shape[0])
    if n < params.min_matches:
        return None, {"applied": False, "n_matches": n, "reason": f"only {n} feature matches to fit"}
    f, cx, cy = geometry.focal_px, geometry.cx, geometry.cy
    rays = np.column_stack([(points_right - (cx, cy)) / f, np.ones(n)])  # (n, 3) right-camera rays

    def row_error(w: FloatArray) -> FloatArray:
        q = rays @ _rotation(w[0], 0.0, w[1]).T
        return math.exp(w[2]) * f * q[:, 1] / q[:, 2] + cy - points_left[:, 1]

    fit = least_squares(row_error, np.zeros(3), loss="soft_l1", f_scale=0.5)
    pitch, roll, log_scale = (float(v) for v in fit.x)
    info: dict[str, Any] = {
        "n_matches": n,
        "pitch_mrad": pitch * 1e3,
        "roll_mrad": roll * 1e3,
        "focal_scale": math.exp(log_scale),
        "model_only": _residual_stats(points_left, points_right),
    }
    largest = max(abs(pitch), abs(roll)) * 1e3
    why = None
    if not fit.success:
        why = str(fit.message)
    elif largest > params.max_refinement_mrad:
        why = f"{largest:.1f} mrad exceeds {params.max_refinement_mrad} mrad"
    elif abs(math.expm1(log_scale)) > params.max_scale_refinement:
        why = f"focal scale {math.exp(log_scale):.4f} is off by more than {params.max_scale_refinement:.0%}"
    if why is not None:
        return None, {**info, "applied": False, "reason": f"refinement rejected: {why}"}
    # The fit maps current right rays q to corrected pixels p' = K_sf·M·q, so a corrected pixel
    # is cast with focal s·f and turned by Mᵀ: exactly ``right_scale = s``, ``right_correction = M``.
    return (_rotation(pitch, 0.0, roll), math.exp(log_scale)), {**info, "applied": True}


def _to_uint8_grey(img: np.ndarray, valid: np.ndarray | None) -> npt.NDArray[np.uint8]:
    """Grey 8-bit version stretched between the 0.5 and 99.5 % levels of the valid pixels."""
    grey = img.astype(np.float32)
    if grey.ndim == 3:
        grey = grey[..., :3] @ np.array([0.299, 0.587, 0.114], np.float32) if grey.shape[2] >= 3 else grey[..., 0]
    sample = grey[valid] if valid is not None and valid.any() else grey.ravel()
    lo, hi = np.percentile(sample, [0.5, 99.5]) if sample.size else (0.0, 1.0)
    scale = 255.0 / max(float(hi - lo), 1e-6)
    return np.clip((grey - lo) * scale, 0, 255).astype(np.uint8)


def match_features(
    left: np.ndarray,
    right: np.ndarray,
    params: RectifyParams = DEFAULT_PARAMS.rectify,
    *,
    valid_left: np.ndarray | None = None,
    valid_right: np.ndarray | None = None,
) -> tuple[FloatArray, FloatArray]:
    """SIFT matches between two images, ratio-tested and filtered by epipolar RANSAC.

    Parameters
    ----------
    left, right : (H, W) or (H, W, C) array
        Images (any dtype; stretched to 8-bit grey for detection).
    params : RectifyParams
    valid_left, valid_right : (H, W) bool, optional
        Where each image has data; keypoints near the no-data border are ignored.

    Returns
    -------
    points_left, points_right : (n, 2) float64
        Matched (x, y) pixel positions.
    """
    import cv2

    k = 2 * params.border_margin_px + 1
    masks: list[np.ndarray | None] = [
        None if valid is None else cv2.erode(valid.astype(np.uint8), np.ones((k, k), np.uint8), borderValue=0)
        for valid in (valid_left, valid_right)
    ]
    sift = cv2.SIFT_create(nfeatures=params.sift_features)  # type: ignore[attr-defined]
    kl, dl = sift.detectAndCompute(_to_uint8_grey(left, valid_left), masks[0])
    kr, dr = sift.detectAndCompute(_to_uint8_grey(right, valid_right), masks[1])
    empty = np.empty((0, 2))
    if dl is None or dr is None or len(kl) < 2 or len(kr) < 2:
        return empty, empty
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(dl, dr, k=2)
    good = [m[0] for m in knn if len(m) == 2 and m[0].distance < params.ratio_test * m[1].distance]
    if len(good) < 8:
        return empty, empty
    pl = np.array([kl[m.queryIdx].pt for m in good], dtype=np.float64)
    pr = np.array([kr[m.trainIdx].pt for m in good], dtype=np.float64)
    cv2.setRNGSeed(params.seed)
    _, inliers = cv2.findFundamentalMat(pl, pr, cv2.FM_RANSAC, params.ransac_threshold_px, 0.999, 5000)
    if inliers is None:
        return empty, empty
    keep = inliers.ravel().astype(bool)
    return pl[keep], pr[keep]


def vertical_residuals(
    left: np.ndarray,
    right: np.ndarray,
    params: RectifyParams = DEFAULT_PARAMS.rectify,
    *,
    valid_left: np.ndarray | None = None,
    valid_right: np.ndarray | None = None,
) -> dict[str, Any]:
    """Vertical misalignment of a stereo pair measured on feature matches.

    Parameters
    ----------
    left, right : (H, W) or (H, W, C) array
        A rectified (or raw, for comparison) pair.
    params : RectifyParams
    valid_left, valid_right : (H, W) bool, optional
        Where each image has data.

    Returns
    -------
    dict
        ``measured``, ``n_matches`` and, when measured, ``median_abs_dy_px``, ``mean_abs_dy_px``,
        ``p90_abs_dy_px``, ``median_dy_px`` (y_R − y_L), ``median_disparity_px`` (x_L − x_R) and
        ``negative_disparity_fraction``.
    """
    pl, pr = match_features(left, right, params, valid_left=valid_left, valid_right=valid_right)
    n = int(pl.shape[0])
    if n < params.min_matches:
        return {
            "measured": False,
            "n_matches": n,
            "reason": f"only {n} consistent feature matches (need {params.min_matches})",
        }
    return _residual_stats(pl, pr)


def _residual_stats(pl: FloatArray, pr: FloatArray) -> dict[str, Any]:
    if pl.shape[0] == 0:
        return {"measured": False, "n_matches": 0, "reason": "no feature matches"}
    dy = pr[:, 1] - pl[:, 1]
    disparity = pl[:, 0] - pr[:, 0]
    return {
        "measured": True,
        "n_matches": int(pl.shape[0]),
        "median_abs_dy_px": float(np.median(np.abs(dy))),
        "mean_abs_dy_px": float(np.mean(np.abs(dy))),
        "p90_abs_dy_px": float(np.percentile(np.abs(dy), 90)),
        "median_dy_px": float(np.median(dy)),
        "median_disparity_px": float(np.median(disparity)),
        "negative_disparity_fraction": float(np.mean(disparity < 0)),
    }
