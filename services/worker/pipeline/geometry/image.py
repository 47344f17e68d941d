"""Image-grid helpers shared by stages and metrics: grey levels, nearest valid pixels, disparity filters.

Owns :func:`to_grey` (the one grey conversion: stereo's input preparation, stereo metrics,
benchmarks), the row-neighbour search (one int32 running-extremum pass behind
:func:`row_neighbours`, :func:`nearest_along_row`, the gap filling and the masked median; the
stereo metrics read :func:`nearest_along_row`), and the filters of a NaN-masked disparity
map that the refined matcher applies (:func:`left_right_consistency`, :func:`lr_disagreement`,
:func:`fill_small_gaps`, :func:`masked_median`).  A leaf: numpy, and OpenCV's median filter
imported where it is used.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from services.worker.pipeline.checks import check_same_shape, check_shape
from shared.errors import InputShapeError

BoolArray = npt.NDArray[np.bool_]
Float32Array = npt.NDArray[np.float32]
IntArray32 = npt.NDArray[np.int32]

__all__ = [
    "fill_small_gaps",
    "left_right_consistency",
    "lr_disagreement",
    "masked_median",
    "nearest_along_row",
    "row_neighbours",
    "to_grey",
]

#: Rec. 601 luma weights — the same as Pillow's "L" and OpenCV's RGB2GRAY, so grey levels
#: match what the study's OpenCV code computed.
_LUMA = np.array([0.299, 0.587, 0.114], dtype=np.float32)


def to_grey(img: npt.NDArray[Any]) -> npt.NDArray[np.float32]:
    """Convert an image to grey levels in [0, 1].

    Parameters
    ----------
    img : (H, W) or (H, W, 3) uint8, uint16 or float
        uint8 is scaled by 1/255, uint16 by 1/65535; float is taken to be in [0, 1] already.

    Returns
    -------
    (H, W) float32
        Rec. 601 luma in [0, 1].
    """
    if not isinstance(img, np.ndarray) or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
        shape = tuple(int(s) for s in img.shape) if isinstance(img, np.ndarray) else ()
        raise InputShapeError(
            f"image has shape {shape}, expected (H, W) or (H, W, 3)",
            name="img",
            actual_shape=shape,
            expected_shape=("H", "W", 3),
        )
    if img.dtype == np.uint8:
        scale = 1.0 / 255.0
    elif img.dtype == np.uint16:
        scale = 1.0 / 65535.0
    elif np.issubdtype(img.dtype, np.floating):
        scale = 1.0
    else:
        raise InputShapeError(
            f"image dtype {img.dtype} is not uint8, uint16 or float",
            name="img",
            actual_shape=tuple(int(s) for s in img.shape),
            expected_shape=("H", "W"),
            dtype=str(img.dtype),
        )
    grey = img.astype(np.float32) if img.ndim == 2 else img.astype(np.float32) @ _LUMA
    grey *= np.float32(scale)
    return np.clip(grey, 0.0, 1.0, out=grey)


def row_neighbours(valid: BoolArray) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Column of the nearest valid pixel at or left of, and at or right of, each pixel.

    Parameters
    ----------
    valid : (H, W) bool

    Returns
    -------
    left_idx, right_idx : (H, W) int64
        Column indices on the same row; −1 (left) or W (right) where there is none.
    """
    left_idx, right_idx = _row_bounds(valid, -1, valid.shape[1])
    return left_idx.astype(np.int64), right_idx.astype(np.int64)


def _row_bounds(valid: BoolArray, none_left: int, none_right: int) -> tuple[IntArray32, IntArray32]:
    """Nearest valid column at or left of / at or right of each pixel; the given values where none."""
    # int32: half the memory traffic of int64 in the two running extrema (columns fit easily).
    width = valid.shape[1]
    cols = np.arange(width, dtype=np.int32)
    left_idx = np.maximum.accumulate(np.where(valid, cols, np.int32(none_left)), axis=1)
    right_idx = np.minimum.accumulate(np.where(valid, cols, np.int32(none_right))[:, ::-1], axis=1)[:, ::-1]
    return left_idx, right_idx


def _row_offsets(shape: tuple[int, int]) -> npt.NDArray[np.intp]:
    return np.arange(0, shape[0] * shape[1], shape[1], dtype=np.intp)[:, None]


def _nearest_flat(valid: BoolArray) -> tuple[npt.NDArray[np.intp], BoolArray]:
    """Flat index of each pixel's nearest valid pixel on its row (left on a tie), and which rows have one."""
    width = valid.shape[1]
    # Sentinels far enough out that a missing side is never the nearer one (each real distance < W).
    left_idx, right_idx = _row_bounds(valid, -2 * width, 3 * width)
    cols = np.arange(width, dtype=np.int32)
    pick = np.where(cols - left_idx <= right_idx - cols, left_idx, right_idx)
    np.clip(pick, 0, width - 1, out=pick)
    has: BoolArray = np.any(valid, axis=1)
    return pick + _row_offsets(valid.shape), has


def nearest_along_row(values: npt.NDArray[np.floating], valid: BoolArray) -> npt.NDArray[np.float64]:
    """Fill invalid pixels with the nearest valid value on the same row.

    Parameters
    ----------
    values : (H, W) float
    valid : (H, W) bool

    Returns
    -------
    (H, W) float64
        ``values`` where valid; elsewhere the value of the nearest valid pixel in the row
        (the left one on a tie); NaN on rows with no valid pixel.
    """
    flat, has = _nearest_flat(valid)
    out: npt.NDArray[np.float64] = np.asarray(values).ravel().take(flat).astype(np.float64)
    out[~has] = np.nan
    return out


def masked_median(disparity: Float32Array, size: int) -> Float32Array:
    """Median-filter the valid disparities, leaving the invalid ones invalid.

    Parameters
    ----------
    disparity : (H, W) float32, pixels
        NaN = invalid.
    size : int
        Window side, 3 or 5 (OpenCV's float median supports no larger).

    Returns
    -------
    (H, W) float32
        Invalid pixels are first given their row's nearest valid value so they do not pull
        the median of their neighbours towards a placeholder, then masked again.
    """
    import cv2

    check_shape(disparity, ("H", "W"), "disparity")
    valid = np.isfinite(disparity)
    if not valid.any():
        return disparity.copy()
    # nearest_along_row's values in float32 (they are float32 disparities), 0 on empty rows.
    flat, has = _nearest_flat(valid)
    filled = np.ascontiguousarray(disparity, dtype=np.float32).ravel().take(flat)
    filled[~has] = 0.0
    smoothed = np.asarray(cv2.medianBlur(filled, size), dtype=np.float32)
    smoothed[~valid] = np.nan
    return smoothed


def left_right_consistency(disp_left: Float32Array, disp_right: Float32Array, tolerance: float) -> BoolArray:
    """Mark left-view disparities confirmed by the right view.

    Parameters
    ----------
    disp_left : (H, W) float, pixels
        Left-view disparity: left ``(u, v)`` ↔ right ``(u − d, v)``; NaN = invalid.
    disp_right : (H, W) float, pixels
        Right-view disparity: right ``(u, v)`` ↔ left ``(u + d, v)``; NaN = invalid.
    tolerance : float
        Largest accepted |d_L(u) − d_R(u − d_L(u))|, pixels.

    Returns
    -------
    (H, W) bool
        True where the left disparity is valid, lands inside the right image and agrees with
        the right disparity found there (sampled at the nearest pixel).
    """
    check_shape(disp_left, ("H", "W"), "disp_left")
    check_same_shape(disp_left, disp_right, ("disp_left", "disp_right"))
    height, width = disp_left.shape
    valid = np.isfinite(disp_left)
    target = np.rint(np.arange(width)[None, :] - np.where(valid, disp_left, 0.0)).astype(np.int64)
    inside = valid & (target >= 0) & (target < width)
    back = disp_right[np.arange(height)[:, None], np.clip(target, 0, width - 1)]
    with np.errstate(invalid="ignore"):
        agree: BoolArray = inside & (np.abs(back - disp_left) <= tolerance)
    return agree


def lr_disagreement(disp_left: Float32Array, disp_right: Float32Array) -> Float32Array:
    """Return |d_L(u) − d_R(u − d_L(u))|, (H, W) float32 pixels; NaN where either is unknown."""
    check_same_shape(disp_left, disp_right, ("disp_left", "disp_right"))
    height, width = disp_left.shape
    target = np.rint(np.arange(width)[None, :] - np.nan_to_num(disp_left, nan=0.0)).astype(np.int64)
    back = disp_right[np.arange(height)[:, None], np.clip(target, 0, width - 1)]
    out: Float32Array = np.abs(back - disp_left).astype(np.float32)
    out[(target < 0) | (target >= width)] = np.nan
    return out


def fill_small_gaps(disparity: Float32Array, max_gap: int) -> Float32Array:
    """Fill short runs of invalid pixels along each row with the farther neighbour.

    Parameters
    ----------
    disparity : (H, W) float32, pixels
        NaN = invalid.
    max_gap : int
        Longest run (pixels) that is filled; runs touching the image border are left alone.

    Returns
    -------
    (H, W) float32
        A copy where each filled run takes the smaller (farther, background) of the two
        disparities bounding it: after a left-right check the gaps are mostly occlusions,
        which belong to the background surface.
    """
    check_shape(disparity, ("H", "W"), "disparity")
    width = disparity.shape[1]
    valid = np.isfinite(disparity)
    left_idx, right_idx = _row_bounds(valid, -1, width)
    # Bounded on both sides (so not touching a border) and at most max_gap long.
    fill = np.flatnonzero(~valid & (left_idx >= 0) & (right_idx < width) & (right_idx - left_idx <= max_gap + 1))
    out = disparity.copy()
    if fill.size:
        row_start = fill - fill % width
        flat = disparity.ravel()
        out.ravel()[fill] = np.minimum(
            flat.take(row_start + left_idx.ravel().take(fill)), flat.take(row_start + right_idx.ravel().take(fill))
        )
    return out
