"""Image-grid helpers: grey levels and the nearest valid pixel along a row."""

from __future__ import annotations

import numpy as np
import pytest

from services.worker.pipeline.geometry.image import nearest_along_row, row_neighbours, to_grey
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
