"""MC-CNN stereo: CNES's Middlebury-trained MC-CNN-fast cost, libsgm aggregation, our post-processing.

Pipeline (Žbontar & LeCun, JMLR 2016, with CNES's packages):

1. Each image is normalised to zero mean and unit variance and passed through the 5-layer
   MC-CNN-fast feature network (weights: ``mc_cnn.weights.get_weights("fast", "middlebury")``,
   loaded ``strict``); features are L2-normalised per pixel.  Inputs are reflect-padded by the
   network's 5-pixel half window so features cover the whole frame.
2. The matching cost −⟨f_L(x), f_R(x − d)⟩ for every d comes from the package's C++ kernel
   (``mc_cnn.cost_volume_cpp``); the right view's volume is the same numbers re-indexed.
3. ``libsgm`` aggregates both volumes over 8 paths with MC-CNN's image-adaptive penalties.
4. Winner-takes-all, a left-right consistency check, parabola sub-pixel refinement, speckle
   removal and a median filter over valid pixels.  Rejected pixels are NaN (never filled).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import numpy.typing as npt

from services.worker.pipeline.learned.common import Float32Array, check_pair, finalize_disparity
from services.worker.pipeline.learned.device import select_device
from services.worker.pipeline.learned.runtime import LearnedConfig, LearnedRun
from services.worker.pipeline.learned.weights import ModelCache, cached_model, load_strict, read_state_dict
from services.worker.pipeline.params import DEFAULT_PARAMS, LearnedParams
from shared.errors import ExtrasMissingError, InputError

#: SGM paths as (row step, column step); libsgm takes exactly these 8.  Indices 1 and 5 are vertical.
DIRECTIONS = np.array([[0, 1], [1, 0], [1, 1], [1, -1], [0, -1], [-1, 0], [-1, -1], [-1, 1]], np.int32)
_VERTICAL = (1, 5)
#: MC-CNN-fast: five valid 3×3 convolutions, an 11×11 window, 5 px of context per side.
_HALF_WINDOW = 5


def _extras() -> tuple[Any, Any, Any]:
    try:
        import c_libsgm
        from mc_cnn.cost_volume_cpp import cost_volume_bind
        from mc_cnn.weights import get_weights
    except ImportError as exc:
        raise ExtrasMissingError(
            f"the mccnn stereo method needs the mccnn and libsgm packages ({exc.name} is missing): "
            "run scripts/setup_extras.sh",
            missing=exc.name,
        ) from exc
    return get_weights, cost_volume_bind, c_libsgm


def load_mccnn_fast(device_name: str, models: ModelCache | None = None) -> Any:
    """Return the MC-CNN-fast feature network with the package's Middlebury weights (cached in ``models``)."""
    get_weights, _, _ = _extras()

    def build() -> Any:
        from torch import nn

        layers: list[nn.Module] = []
        for i in range(5):
            layers.append(nn.Conv2d(1 if i == 0 else 64, 64, kernel_size=3))
            if i < 4:
                layers.append(nn.ReLU())
        model = nn.Module()
        model.conv_blocks = nn.Sequential(*layers)
        path = get_weights("fast", "middlebury")
        load_strict(model, read_state_dict(path), path)
        return model.conv_blocks.eval().to(device_name)

    return cached_model(models, ("mccnn-fast", device_name), build)


def normalise(image: Float32Array) -> Float32Array:
    """Zero mean, unit variance (MC-CNN's input normalisation; a flat image is only centred)."""
    std = float(image.std())
    return np.asarray((image - image.mean()) / (std if std > 0 else 1.0), dtype=np.float32)


def features(image: Float32Array, network: Any, device: Any) -> Float32Array:
    """MC-CNN-fast features of a normalised image.

    Parameters
    ----------
    image : (H, W) float32
        Normalised grey image.

    Returns
    -------
    (H, W, 64) float32
        Unit-length feature vector per pixel (row, column, channel order for the cost kernel).
    """
    import torch
    import torch.nn.functional as F

    x = torch.from_numpy(image)[None, None].to(device)
    x = F.pad(x, (_HALF_WINDOW,) * 4, mode="reflect")
    with torch.inference_mode():
        f = F.normalize(network(x), p=2, dim=1)[0]
    return np.ascontiguousarray(f.permute(1, 2, 0).cpu().numpy(), dtype=np.float32)


def cost_volume(left: Float32Array, right: Float32Array, ndisp: int, kernel: Any) -> Float32Array:
    """Left-view matching cost −⟨f_L(x), f_R(x − d)⟩ for d = 0 … ndisp − 1 (the package's C++ kernel).

    Parameters
    ----------
    left, right : (H, W, C) float32
        Unit feature vectors of the two views.
    ndisp : int
        Disparity candidates.

    Returns
    -------
    (H, W, ndisp) float32
        Cost in [−1, 1], index = disparity, NaN where x − d falls outside the image.
    """
    cv = kernel.cv_pixelmajor(left, right, -(ndisp - 1), 0)  # its axis runs from d = −(ndisp − 1) up to 0
    return np.ascontiguousarray(cv[:, :, ::-1])


def right_view_cost(cost_left: Float32Array) -> Float32Array:
    """Right-view cost from the left-view one: C_R(x, d) = C_L(x + d, d) (the same dot products).

    Parameters
    ----------
    cost_left : (H, W, D) float32

    Returns
    -------
    (H, W, D) float32
        NaN where x + d falls outside the image.
    """
    _, w, ndisp = cost_left.shape
    cols = np.arange(w)[:, None] + np.arange(ndisp)[None, :]  # (W, D) left column of each right match
    out = cost_left[:, np.minimum(cols, w - 1), np.arange(ndisp)[None, :]]
    out[:, cols >= w] = np.nan
    return np.ascontiguousarray(out)


def penalties(
    ref: Float32Array, other: Float32Array, params: LearnedParams
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """MC-CNN's image-adaptive SGM penalties per pixel and path.

    Along path r, P1 and P2 are divided by Q1 where one image has a grey step ≥ ``mccnn_edge``
    between p − r and p, by Q1·Q2 where both have, and P1 by V on vertical paths (the
    paper's rule, evaluated at the same pixel in both images as CNES's Pandora does).

    Parameters
    ----------
    ref, other : (H, W) float32
        Grey images, levels in [0, 1].

    Returns
    -------
    p1, p2 : (H, W, 8) float32
    """
    h, w = ref.shape
    edges = np.zeros((h, w, len(DIRECTIONS)), np.int8)
    for k, (dy, dx) in enumerate(DIRECTIONS):  # eight shifted differences, each vectorised
        for img in (ref, other):
            prev = np.full_like(img, np.nan)
            prev[max(dy, 0) : h + min(dy, 0), max(dx, 0) : w + min(dx, 0)] = img[
                max(-dy, 0) : h + min(-dy, 0), max(-dx, 0) : w + min(-dx, 0)
            ]
            edges[:, :, k] += np.abs(img - prev) >= params.mccnn_edge  # NaN (no predecessor) is no edge
    divisor = np.choose(edges, [1.0, params.mccnn_q1, params.mccnn_q1 * params.mccnn_q2]).astype(np.float32)
    p1 = params.mccnn_p1 / divisor
    p2 = params.mccnn_p2 / divisor
    p1[:, :, _VERTICAL] /= params.mccnn_vertical
    return p1.astype(np.float32), p2.astype(np.float32)


def aggregate(cv: Float32Array, p1: Float32Array, p2: Float32Array, sgm: Any) -> Float32Array:
    """Semi-global aggregation of a (H, W, D) cost volume over 8 paths (libsgm)."""
    # libsgm propagates NaN: impossible matches get a cost above any path's reach, as Pandora does.
    invalid = float(np.nanmax(cv)) + float(p2.max()) + 1.0
    filled = np.ascontiguousarray(np.where(np.isfinite(cv), cv, invalid), dtype=np.float32)
    segmentation = np.ones(cv.shape[:2], np.float32)
    out = sgm.sgm_api(filled, p1, p2, DIRECTIONS, invalid, segmentation, False, False)
    return np.asarray(out["cv"], dtype=np.float32)


def winner_subpixel(cost: Float32Array) -> Float32Array:
    """Winner-takes-all disparity refined by a parabola through the neighbouring costs.

    Parameters
    ----------
    cost : (H, W, D) float32
        Aggregated cost, index = disparity.

    Returns
    -------
    (H, W) float32
        Disparity, sub-pixel except at the ends of the range.
    """
    d = np.argmin(cost, axis=2)
    ndisp = cost.shape[2]
    inner = (d > 0) & (d < ndisp - 1)
    dc = np.clip(d, 1, ndisp - 2)[..., None]
    c_minus, c0, c_plus = (np.take_along_axis(cost, dc + k, axis=2)[..., 0] for k in (-1, 0, 1))
    curvature = c_plus - 2.0 * c0 + c_minus
    with np.errstate(divide="ignore", invalid="ignore"):
        offset = np.where(curvature > 0, (c_minus - c_plus) / (2.0 * curvature), 0.0)
    return np.asarray(np.where(inner, d + np.clip(offset, -0.5, 0.5), d), dtype=np.float32)


def left_right_check(disp_left: Float32Array, disp_right: Float32Array, tolerance: float) -> npt.NDArray[np.bool_]:
    """Return True where the right view's disparity at x − d(x) agrees with d(x) within ``tolerance`` px."""
    h, w = disp_left.shape
    cols = np.arange(w)[None, :] - np.rint(disp_left).astype(np.int64)
    inside = cols >= 0
    rows = np.broadcast_to(np.arange(h)[:, None], (h, w))
    back = disp_right[rows, np.clip(cols, 0, w - 1)]
    return np.asarray(inside & (np.abs(back - disp_left) <= tolerance), dtype=bool)


def clean(disparity: Float32Array, params: LearnedParams) -> Float32Array:
    """Remove small speckle regions and median-filter the valid pixels (NaN stays NaN).

    Parameters
    ----------
    disparity : (H, W) float32
        Disparity in pixels, NaN invalid.
    """
    import cv2

    valid = np.isfinite(disparity)
    fixed = np.where(valid, np.rint(disparity * 16), -16).astype(np.int16)  # OpenCV's 1/16-px format
    cv2.filterSpeckles(fixed, -16, params.mccnn_speckle_area, int(params.mccnn_speckle_range * 16))
    valid &= fixed != -16
    if params.mccnn_median > 1:
        disparity = nan_median(np.where(valid, disparity, np.nan).astype(np.float32), params.mccnn_median)
    return np.where(valid, disparity, np.nan).astype(np.float32)


def nan_median(image: Float32Array, size: int) -> Float32Array:
    """Median over the finite values of each ``size`` × ``size`` window (NaN where none is finite)."""
    import warnings

    from numpy.lib.stride_tricks import sliding_window_view

    padded = np.pad(image, size // 2, mode="edge")
    windows = sliding_window_view(padded, (size, size)).reshape(*image.shape, size * size)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN windows are expected
        return np.nanmedian(windows, axis=2).astype(np.float32)


def infer_disparity(
    left: np.ndarray,
    right: np.ndarray,
    *,
    config: LearnedConfig,
    max_disparity: float | None = None,
    params: LearnedParams = DEFAULT_PARAMS.learned,
) -> LearnedRun:
    """Left-view disparity of a rectified grey pair with MC-CNN-fast costs and SGM.

    Parameters
    ----------
    left, right : (H, W) float32
        Rectified grey images, levels in [0, 1].
    max_disparity : float, optional
        Largest disparity searched, px (default ``params.mccnn_max_disparity``).
    config : LearnedConfig
        Device and cache of the feature network (the weights come with the package).
    params : LearnedParams
        Penalties, checks and filters.

    Returns
    -------
    LearnedRun
        ``disparity`` (H, W) float32 in pixels, NaN where rejected (left-right check, speckles,
        ≤ 0, out of range); ``info``: method, device, max_disparity, seconds, weights.

    Raises
    ------
    ExtrasMissingError
        ``mccnn`` or ``libsgm`` is not installed.
    """
    left32, right32 = check_pair(left, right)
    _, kernel, sgm = _extras()
    width = left32.shape[1]
    limit = params.mccnn_max_disparity if max_disparity is None else max_disparity
    ndisp = min(int(np.ceil(limit)) + 1, width)
    if ndisp < 3:
        raise InputError(f"mccnn needs at least 3 disparity candidates, got {ndisp}", ndisp=ndisp, width=width)
    device = select_device(config.device)
    start = time.perf_counter()
    network = load_mccnn_fast(str(device), config.models)
    feat_l = features(normalise(left32), network, device)
    feat_r = features(normalise(right32), network, device)
    p1_l, p2_l = penalties(left32, right32, params)
    p1_r, p2_r = penalties(right32, left32, params)
    raw = cost_volume(feat_l, feat_r, ndisp, kernel)
    cost_l = aggregate(raw, p1_l, p2_l, sgm)
    cost_r = aggregate(right_view_cost(raw), p1_r, p2_r, sgm)
    disp_l = winner_subpixel(cost_l)
    disp_r = winner_subpixel(cost_r)
    disp = np.where(left_right_check(disp_l, disp_r, params.mccnn_lr_tolerance), disp_l, np.nan)
    disp = clean(disp.astype(np.float32), params)
    info = {
        "method": "mccnn",
        "device": str(device),
        "max_disparity": ndisp - 1,
        "seconds": round(time.perf_counter() - start, 3),
        "weights": "mc_cnn fast middlebury",
    }
    return LearnedRun(finalize_disparity(disp, max_disparity), info)
