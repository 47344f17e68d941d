"""Stereo metrics: the study's appendix proxy metrics and Middlebury's ground-truth scores.

Disparity convention throughout: ``(H, W)`` float, pixels, NaN or ≤ 0 = invalid, and the
left pixel ``(u, v)`` matches the right pixel ``(u − d, v)``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from services.worker.pipeline.checks import check_same_shape, check_shape
from services.worker.pipeline.geometry.image import nearest_along_row, to_grey
from shared.errors import InputShapeError
from shared.schemas import Calibration

FloatArray = npt.NDArray[np.floating]
BoolArray = npt.NDArray[np.bool_]


def valid_disparity(disparity: FloatArray) -> BoolArray:
    """Return where a disparity counts as valid (finite and > 0, as the study).

    Parameters
    ----------
    disparity : (H, W) float, pixels

    Returns
    -------
    (H, W) bool
    """
    with np.errstate(invalid="ignore"):
        return np.isfinite(disparity) & (disparity > 0)


def stereo_proxy_metrics(
    left: npt.NDArray[np.generic],
    right: npt.NDArray[np.generic],
    disparity: FloatArray,
    calib: Calibration | None,
    depth_range_m: tuple[float, float] = (0.05, 10.0),
) -> dict[str, float]:
    """Ground-truth-free stereo metrics of the study's appendix.

    Parameters
    ----------
    left, right : (H, W) or (H, W, 3) uint8, uint16 or float in [0, 1]
        The rectified pair the disparity was computed from.
    disparity : (H, W) float, pixels
        Left-view disparity; NaN or ≤ 0 = invalid.
    calib : Calibration or None
        Needed for the depth metrics (rescaled to (W, H) when it refers to another size);
        without it ``valid_depth_fraction`` and ``median_depth_m`` are omitted.
    depth_range_m : (float, float)
        Depths (metres) counted as valid, exclusive bounds, as the study (0.05 < z < 10).

    Returns
    -------
    dict[str, float]
        ``valid_disparity_fraction``, ``reprojection_valid_fraction`` (d > 0 and
        u − d ∈ [0, W − 1]), ``photometric_error`` (mean |I_L(u, v) − I_R(u − d, v)| on [0, 1]
        grey levels over reprojection-valid pixels, I_R sampled linearly),
        ``edge_alignment`` (Pearson correlation of ‖∇I_L‖ and ‖∇d‖ where both are defined),
        ``median_disparity_px``, ``disparity_gradient`` (median of |∂x d| + |∂y d|), and with a
        calibration ``valid_depth_fraction`` and ``median_depth_m``.  Fractions are over H·W;
        a statistic with no pixel to average is NaN.
    """
    check_shape(disparity, ("H", "W"), "disparity")
    grey_l, grey_r = to_grey(left), to_grey(right)
    check_same_shape(disparity, grey_l, ("disparity", "left"))
    check_same_shape(disparity, grey_r, ("disparity", "right"))
    d = disparity.astype(np.float64)
    height, width = d.shape
    valid = valid_disparity(d)
    d = np.where(valid, d, np.nan)
    cols = np.arange(width, dtype=np.float64)[None, :]
    src = cols - d
    with np.errstate(invalid="ignore"):
        reproj = valid & (src >= 0.0) & (src <= width - 1)

    out: dict[str, float] = {
        "valid_disparity_fraction": float(valid.mean()),
        "reprojection_valid_fraction": float(reproj.mean()),
        "photometric_error": _photometric_error(grey_l, grey_r, src, reproj),
        "edge_alignment": _edge_alignment(grey_l, d),
        "median_disparity_px": _median(d[valid], finite=True),
        "disparity_gradient": _median(np.abs(d[:-1, 1:] - d[:-1, :-1]) + np.abs(d[1:, :-1] - d[:-1, :-1])),
    }
    if calib is not None:
        if (calib.width, calib.height) != (width, height):
            calib = calib.rescaled(width, height)
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = calib.fx * calib.baseline_m / (d + calib.doffs)
            depth_ok = valid & (depth > depth_range_m[0]) & (depth < depth_range_m[1])
        out["valid_depth_fraction"] = float(depth_ok.mean())
        out["median_depth_m"] = _median(depth[depth_ok], finite=True)
    return out


def _median(values: FloatArray, *, finite: bool = False) -> float:
    # finite: the caller's values are all finite already (no second filtering copy).
    kept = values if finite else values[np.isfinite(values)]
    return float(np.median(kept)) if kept.size else float("nan")


def _photometric_error(
    grey_l: npt.NDArray[np.float32], grey_r: npt.NDArray[np.float32], src: FloatArray, reproj: BoolArray
) -> float:
    if not reproj.any():
        return float("nan")
    # Flat indices: the right image's row of each pixel starts at flat − flat mod W, here
    # repeated per row's count (row-major order) rather than an int64 modulo per pixel.
    height, width = grey_r.shape
    flat = np.flatnonzero(reproj)
    x = src.ravel()[flat]
    x0 = np.floor(x).astype(np.int64)
    x1 = np.minimum(x0 + 1, width - 1)
    frac = x - x0
    row_start = np.repeat(np.arange(height, dtype=np.int64) * width, np.count_nonzero(reproj, axis=1))
    right = grey_r.ravel()
    sampled = (1.0 - frac) * right[row_start + x0] + frac * right[row_start + x1]
    return float(np.mean(np.abs(grey_l.ravel()[flat].astype(np.float64) - sampled)))


def _edge_alignment(grey_l: npt.NDArray[np.float32], d: FloatArray) -> float:
    # Central differences: NaN (invalid) neighbours leave the disparity gradient undefined there.
    gy_i, gx_i = (np.asarray(g) for g in np.gradient(grey_l.astype(np.float64)))
    gy_d, gx_d = (np.asarray(g) for g in np.gradient(d))
    # Magnitudes only where the disparity's gradient is defined (both of its components finite).
    ok = np.isfinite(gx_d) & np.isfinite(gy_d)
    if ok.sum() < 2:
        return float("nan")
    a, b = _magnitude(gx_i[ok], gy_i[ok]), _magnitude(gx_d[ok], gy_d[ok])
    if a.std() == 0.0 or b.std() == 0.0:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


def _magnitude(x: FloatArray, y: FloatArray) -> FloatArray:
    # sqrt(x² + y²) rather than np.hypot: ~6× faster, and within an ulp of it for gradients
    # (no overflow or underflow to guard against), so the correlation moves by ~1e-16.
    out: FloatArray = np.sqrt(x * x + y * y)
    return out


def middlebury_metrics(
    disparity: FloatArray,
    gt: FloatArray,
    *,
    mask: BoolArray | None = None,
    thresholds: Sequence[float] = (1.0, 2.0, 4.0),
) -> dict[str, float]:
    """Middlebury error statistics of a disparity map against ground truth.

    Parameters
    ----------
    disparity : (H, W) float, pixels
        Prediction; NaN or ≤ 0 = no prediction.
    gt : (H, W) float, pixels
        Ground truth; NaN, ±inf or ≤ 0 = no ground truth.
    mask : (H, W) bool, optional
        Restrict the evaluation further (e.g. Middlebury's non-occluded mask).
    thresholds : sequence of float
        Bad-τ thresholds, pixels.

    Returns
    -------
    dict[str, float]
        ``valid``: fraction of GT pixels with a prediction.  Over pixels where both are valid
        (the study's protocol): ``mae_both_valid``, ``rmse_both_valid`` and ``bad_<τ>``
        (fraction with |error| > τ).  Over every GT pixel: ``bad_<τ>_all_gt`` counts a
        missing prediction as an infinite error; ``mae_all_gt`` and ``rmse_all_gt`` fill a
        missing prediction with the nearest prediction on its row (the usual "fill by
        neighbour" of Middlebury's evaluation of sparse maps; an entirely empty row scores
        a prediction of 0).  ``n_gt`` is the number of GT pixels evaluated.  Statistics
        without pixels are NaN.
    """
    check_shape(disparity, ("H", "W"), "disparity")
    check_same_shape(gt, disparity, ("gt", "disparity"))
    if mask is not None:
        check_same_shape(mask, disparity, ("mask", "disparity"))
    d = disparity.astype(np.float64)
    g = gt.astype(np.float64)
    gt_ok = valid_disparity(g)
    if mask is not None:
        if mask.dtype != np.bool_:
            raise InputShapeError(
                f"mask must be bool, got {mask.dtype}", name="mask", actual_shape=mask.shape, expected_shape=("H", "W")
            )
        gt_ok &= mask
    pred_ok = valid_disparity(d)
    both = gt_ok & pred_ok
    n_gt = int(gt_ok.sum())
    err = np.abs(d - g)
    both_err = err[both]
    nan = float("nan")
    out: dict[str, float] = {
        "valid": float(both.sum() / n_gt) if n_gt else nan,
        "mae_both_valid": float(both_err.mean()) if both_err.size else nan,
        "rmse_both_valid": float(np.sqrt(np.mean(both_err**2))) if both_err.size else nan,
    }
    for tau in thresholds:
        out[f"bad_{tau:g}"] = float((both_err > tau).mean()) if both_err.size else nan
    filled = np.nan_to_num(nearest_along_row(d, pred_ok), nan=0.0)
    all_err = np.abs(filled - g)[gt_ok]
    out["mae_all_gt"] = float(all_err.mean()) if n_gt else nan
    out["rmse_all_gt"] = float(np.sqrt(np.mean(all_err**2))) if n_gt else nan
    strict_err = np.where(pred_ok, err, np.inf)[gt_ok]
    for tau in thresholds:
        out[f"bad_{tau:g}_all_gt"] = float((strict_err > tau).mean()) if n_gt else nan
    out["n_gt"] = float(n_gt)
    return out
