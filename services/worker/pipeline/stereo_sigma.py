"""Per-pixel disparity uncertainty σ_d: how far each matched disparity may be from the truth.

OpenCV's SGBM does not expose its matching costs, so the uncertainty is measured afterwards on
the matched pair itself, for any matcher (classical or learned):

* **cost curvature** — a windowed sum of squared grey differences at d − 1, d and d + 1 (the
  right image linearly interpolated at each pixel's own sub-pixel match, so a slanted surface
  is followed).  Near its minimum SSD(d + δ) ≈ SSD(d) + ½·a·δ², and the Cramér–Rao bound of a
  shift estimate in white noise gives σ² = 2·c₀ / (N·a) with c₀ the mean residual per pixel and
  N the window's pixel count: weak texture (small curvature) or a poor fit (large residual)
  means a large σ.  A chosen disparity that is no minimum of this cost gets ``sigma_max_px``.
* **local dispersion** — the RMS residual of a least-squares plane fitted to the disparities
  of a small window: zero on smooth (even slanted) surfaces, large at depth edges, streaks and
  isolated mismatches.
* **left-right disagreement** — |d_L(u) − d_R(u − d_L)| when the matcher computed a right view.
* **floor** — sub-pixel interpolation (parabola fits lock towards whole pixels) leaves about
  0.1 px of error however strong the texture.

They add in quadrature.  Vectorised numpy + OpenCV box filters: ~0.1 s per megapixel.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from services.worker.pipeline.checks import check_same_shape, check_shape
from services.worker.pipeline.params import StereoParams

Float32Array = npt.NDArray[np.float32]

__all__ = ["cost_curvature_sigma", "disparity_sigma", "plane_residual"]


def disparity_sigma(
    left: Float32Array,
    right: Float32Array,
    disparity: Float32Array,
    params: StereoParams,
    *,
    lr_disagreement: Float32Array | None = None,
) -> Float32Array:
    """Estimate the one-sigma error of every valid disparity.

    Parameters
    ----------
    left, right : (H, W) float32
        The rectified grey pair the disparity was matched on, grey in [0, 1].
    disparity : (H, W) float32, pixels
        Left-view disparity (left ``(u, v)`` ↔ right ``(u − d, v)``), NaN invalid.
    params : StereoParams
        ``sigma_window``, ``sigma_floor_px``, ``sigma_curvature_scale``, ``sigma_max_px``.
    lr_disagreement : (H, W) float32, pixels, optional
        |d_L − d_R| at each left pixel (NaN where unknown); added in quadrature when given.

    Returns
    -------
    (H, W) float32, pixels
        σ_d in [``sigma_floor_px``, ``sigma_max_px``] where the disparity is valid, NaN elsewhere.
    """
    check_shape(left, ("H", "W"), "left")
    check_same_shape(left, right, ("left", "right"))
    check_same_shape(left, disparity, ("left", "disparity"))
    valid = np.isfinite(disparity)
    curvature = cost_curvature_sigma(left, right, disparity, params.sigma_window, params.sigma_max_px)
    dispersion = np.nan_to_num(plane_residual(disparity, params.sigma_window), nan=params.sigma_max_px)
    var = params.sigma_floor_px**2 + (params.sigma_curvature_scale * curvature) ** 2 + dispersion**2
    if lr_disagreement is not None:
        check_same_shape(left, lr_disagreement, ("left", "lr_disagreement"))
        var = var + np.nan_to_num(lr_disagreement, nan=0.0) ** 2
    sigma = np.clip(np.sqrt(var), params.sigma_floor_px, params.sigma_max_px)
    out: Float32Array = np.where(valid, sigma, np.nan).astype(np.float32)
    return out


def _sample_rows(img: Float32Array, x: npt.NDArray[np.float32]) -> Float32Array:
    """Linearly interpolate each row of ``img`` (H, W) at columns ``x`` (H, W), clamped inside."""
    h, w = img.shape
    xc = np.clip(x, 0.0, w - 1.0)
    x0 = np.minimum(np.floor(xc).astype(np.int64), w - 2 if w > 1 else 0)
    frac = (xc - x0).astype(np.float32)
    rows = np.arange(h)[:, None]
    out: Float32Array = img[rows, x0] * (1.0 - frac) + img[rows, np.minimum(x0 + 1, w - 1)] * frac
    return out


def cost_curvature_sigma(
    left: Float32Array, right: Float32Array, disparity: Float32Array, window: int, sigma_max: float
) -> Float32Array:
    """Disparity σ from the curvature of a windowed SSD cost at the chosen disparity.

    Parameters
    ----------
    left, right : (H, W) float32
        Rectified grey pair in [0, 1].
    disparity : (H, W) float32, pixels
        NaN invalid (treated as 0 here; the caller masks the result).
    window : int
        Odd window side, pixels.
    sigma_max : float
        σ given where the cost has no minimum at the chosen disparity (curvature ≤ 0), pixels.

    Returns
    -------
    (H, W) float32, pixels
        sqrt(2·c₀ / (N·a)), N = window², c₀ the mean squared difference at d and
        a = c(d − 1) + c(d + 1) − 2·c(d); at most ``sigma_max``.
    """
    import cv2

    cols = np.arange(left.shape[1], dtype=np.float32)[None, :]
    d = np.nan_to_num(disparity, nan=0.0).astype(np.float32)
    costs = []
    for shift in (-1.0, 0.0, 1.0):
        diff = left - _sample_rows(right, cols - d - np.float32(shift))
        costs.append(np.asarray(cv2.blur(diff * diff, (window, window)), dtype=np.float32))
    c_minus, c0, c_plus = costs
    curvature = c_minus + c_plus - 2.0 * c0
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma = np.sqrt(2.0 * np.maximum(c0, 0.0) / (window * window * curvature))
    out: Float32Array = np.where(curvature > 0, np.minimum(sigma, sigma_max), sigma_max).astype(np.float32)
    return out


def plane_residual(disparity: Float32Array, window: int) -> Float32Array:
    """RMS residual of a least-squares plane fitted to the valid disparities of each window.

    Parameters
    ----------
    disparity : (H, W) float32, pixels
        NaN invalid (left out of every fit).
    window : int
        Odd window side, pixels.

    Returns
    -------
    (H, W) float32, pixels
        sqrt(RSS / (n − 3)) over the n valid pixels of the window centred on each pixel; NaN
        where fewer than 6 are valid (a plane through 3 points says nothing).
    """
    import cv2

    check_shape(disparity, ("H", "W"), "disparity")
    valid = np.isfinite(disparity)
    w = valid.astype(np.float32)
    d = np.where(valid, disparity, 0.0).astype(np.float64)
    r = window // 2
    one = np.ones(window)
    off = np.arange(-r, r + 1, dtype=np.float64)  # window offsets of the taps

    def corr(
        img: npt.NDArray[np.floating], along_x: npt.NDArray[np.float64], along_y: npt.NDArray[np.float64]
    ) -> npt.NDArray[np.float64]:
        # Sum over the window of along_x(dx)·along_y(dy)·img(pixel + offset), zero outside the image:
        # every moment kernel here is separable, so two 1-D passes do it.
        depth = cv2.CV_32F if img.dtype == np.float32 else cv2.CV_64F
        out = cv2.sepFilter2D(img, depth, along_x.astype(img.dtype), along_y.astype(img.dtype),
                              borderType=cv2.BORDER_CONSTANT)  # fmt: skip
        return np.asarray(out, dtype=np.float64)

    # Moments in window-local coordinates: the mask's are small integers (exact in float32), the
    # disparity's are summed in float64 (a 0.01 px residual under d² ~ 10⁴ needs it).
    s, lx, ly = corr(w, one, one), corr(w, off, one), corr(w, one, off)
    lxx, lyy, lxy = corr(w, off**2, one), corr(w, one, off**2), corr(w, off, off)
    sd, lxd, lyd = corr(d, one, one), corr(d, off, one), corr(d, one, off)
    sdd = corr(d * d, one, one)
    # Normal equations of d ≈ c0 + c1·x' + c2·y' per window, solved in closed form (the symmetric
    # 3 × 3 matrix [[s, lx, ly], [lx, lxx, lxy], [ly, lxy, lyy]] by its adjugate).
    a00, a01, a02 = lyy * lxx - lxy**2, ly * lxy - lx * lyy, lx * lxy - ly * lxx
    a11, a12, a22 = s * lyy - ly**2, lx * ly - s * lxy, s * lxx - lx**2
    det = s * a00 + lx * a01 + ly * a02
    enough = (s >= 6) & (np.abs(det) > 1e-6)
    inv_det = np.where(enough, 1.0 / np.where(enough, det, 1.0), 0.0)
    c0 = (a00 * sd + a01 * lxd + a02 * lyd) * inv_det
    c1 = (a01 * sd + a11 * lxd + a12 * lyd) * inv_det
    c2 = (a02 * sd + a12 * lxd + a22 * lyd) * inv_det
    rss = sdd - (c0 * sd + c1 * lxd + c2 * lyd)
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.sqrt(np.maximum(rss, 0.0) / np.maximum(s - 3.0, 1.0))
    out: Float32Array = np.where(enough, rms, np.nan).astype(np.float32)
    return out
