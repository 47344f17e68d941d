"""Image-grid helpers shared by stages and metrics: grey levels and nearest valid pixels along rows.

Owns :func:`to_grey` (the one grey conversion: inputs, stereo metrics, benchmarks) and the
row-neighbour search (:func:`row_neighbours`, :func:`nearest_along_row`) that stereo's gap
filling and the Middlebury metrics share.  A leaf: numpy only.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from shared.errors import InputShapeError

BoolArray = npt.NDArray[np.bool_]

__all__ = ["nearest_along_row", "row_neighbours", "to_grey"]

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
    height, width = valid.shape
    cols = np.broadcast_to(np.arange(width, dtype=np.int64), (height, width))
    left_idx = np.maximum.accumulate(np.where(valid, cols, -1), axis=1)
    right_idx = np.minimum.accumulate(np.where(valid, cols, width)[:, ::-1], axis=1)[:, ::-1]
    return left_idx, right_idx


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
    height, width = values.shape
    cols = np.arange(width)[None, :]
    left_idx, right_idx = row_neighbours(valid)
    dist_l = np.where(left_idx >= 0, cols - left_idx, np.iinfo(np.int64).max)
    dist_r = np.where(right_idx < width, right_idx - cols, np.iinfo(np.int64).max)
    pick = np.where(dist_l <= dist_r, left_idx, right_idx)
    has = (left_idx >= 0) | (right_idx < width)
    rows = np.arange(height)[:, None]
    filled = values[rows, np.clip(pick, 0, width - 1)].astype(np.float64)
    out: npt.NDArray[np.float64] = np.where(has, filled, np.nan)
    return out
