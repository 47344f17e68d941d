"""Image-grid helpers: grey levels, the nearest valid pixel along a row, disparity filters."""

from __future__ import annotations

import numpy as np
import pytest

from services.worker.pipeline.geometry.image import (
    fill_small_gaps,
    left_right_consistency,
    masked_median,
    nearest_along_row,
    row_neighbours,
    to_grey,
)
from shared.errors import InputShapeError


def test_to_grey_scales_by_bit_depth_and_uses_rec601() -> None:
    assert np.allclose(to_grey(np.array([[0, 255]], np.uint8)), [[0.0, 1.0]])
    assert np.allclose(to_grey(np.array([[0, 65535]], np.uint16)), [[0.0, 1.0]])
    rgb = np.zeros((1, 3, 3), np.uint8)
    rgb[0, 0, 0], rgb[0, 1, 1], rgb[0, 2, 2] = 255, 255, 255
    grey = to_grey(rgb)
    assert grey.dtype == np.float32 and grey.shape == (1, 3)
    assert np.allclose(grey[0], [0.299, 0.587, 0.114], atol=1e-6)


def test_to_grey_rejects_other_shapes_and_dtypes() -> None:
    with pytest.raises(InputShapeError):
        to_grey(np.zeros((4, 4, 4), np.uint8))
    with pytest.raises(InputShapeError):
        to_grey(np.zeros((4,), np.uint8))
    with pytest.raises(InputShapeError):
        to_grey(np.zeros((4, 4), np.int32))


def test_row_neighbours() -> None:
    valid = np.array([[False, True, False, False, True, False]])
    left_idx, right_idx = row_neighbours(valid)
    assert left_idx.tolist() == [[-1, 1, 1, 1, 4, 4]]
    assert right_idx.tolist() == [[1, 1, 4, 4, 4, 6]]


def test_nearest_along_row_prefers_left_on_ties() -> None:
    values = np.array([[1.0, 0.0, 0.0, 4.0, 0.0], [0.0, 0.0, 0.0, 0.0, 0.0]])
    valid = np.array([[True, False, False, True, False], [False] * 5])
    out = nearest_along_row(values, valid)
    assert out[0].tolist() == [1.0, 1.0, 4.0, 4.0, 4.0]
    assert np.isnan(out[1]).all()


# --- disparity filters on hand-made arrays ------------------------------------------------------------


def test_left_right_consistency() -> None:
    nan = np.nan
    d_left = np.array([[nan, 1.0, 2.0, 1.0, 5.0]])
    # right pixel u matches left u + d_R
    d_right = np.array([[1.0, 1.5, 4.0, 9.0, nan]])
    ok = left_right_consistency(d_left, d_right, tolerance=1.0)
    # u=1 → right 0 (1.0 ✓); u=2 → right 0 (1.0, |2−1| ≤ 1 ✓); u=3 → right 2 (4.0 ✗); u=4 → right −1 (outside ✗)
    assert ok.tolist() == [[False, True, True, False, False]]


def test_fill_small_gaps_uses_the_background_and_leaves_borders() -> None:
    nan = np.nan
    d = np.array(
        [
            [nan, 5.0, nan, nan, 3.0, nan, nan, nan, 4.0],
            [9.0, nan, nan, nan, nan, nan, nan, nan, 2.0],
        ],
        dtype=np.float32,
    )
    out = fill_small_gaps(d, max_gap=3)
    assert np.isnan(out[0, 0])  # touches the border
    assert out[0, 2:4].tolist() == [3.0, 3.0]  # the smaller end wins
    assert out[0, 5:8].tolist() == [3.0, 3.0, 3.0]
    assert np.isnan(out[1, 1:8]).all()  # 7 px > max_gap
    assert np.isnan(d[0, 2])  # input untouched


def test_masked_median_removes_outliers_and_keeps_invalid() -> None:
    d = np.full((9, 9), 10.0, np.float32)
    d[4, 4] = 30.0  # an isolated spike
    d[:, :2] = np.nan
    out = masked_median(d, 5)
    assert out[4, 4] == 10.0
    assert np.isnan(out[:, :2]).all() and np.isfinite(out[:, 2:]).all()
    # next to the invalid band the placeholder is the row's nearest value, not a zero
    assert (out[:, 2] == 10.0).all()
    assert np.isnan(masked_median(np.full((4, 4), np.nan, np.float32), 3)).all()
