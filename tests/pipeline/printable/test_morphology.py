"""The footprint's binary morphology equals scipy.ndimage's, mask for mask."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from services.worker.pipeline.printable.morphology import dilate, disc, erode, fill_holes, interior


def _masks() -> list[np.ndarray]:
    rng = np.random.default_rng(7)
    masks = [np.zeros((1, 1), dtype=bool), np.ones((3, 5), dtype=bool), np.zeros((6, 4), dtype=bool)]
    for k in range(40):
        ny, nx = (int(v) for v in rng.integers(1, 30, size=2))
        mask = rng.random((ny, nx)) < rng.uniform(0.1, 0.9)
        masks.append(ndimage.binary_dilation(mask) if k % 2 else mask)
    return masks


@pytest.mark.parametrize("border", [False, True])
@pytest.mark.parametrize("radius", [0, 1, 2, 3, 6])
def test_dilate_and_erode_equal_ndimage_with_the_disc(radius: int, border: bool) -> None:
    for mask in _masks():
        assert np.array_equal(
            dilate(mask, radius, border=border), ndimage.binary_dilation(mask, disc(radius), border_value=border)
        )
        assert np.array_equal(
            erode(mask, radius, border=border), ndimage.binary_erosion(mask, disc(radius), border_value=border)
        )


def test_fill_holes_equals_ndimage() -> None:
    for mask in _masks():
        assert np.array_equal(fill_holes(mask), ndimage.binary_fill_holes(mask))
        assert np.array_equal(fill_holes(~mask), ndimage.binary_fill_holes(~mask))


@pytest.mark.parametrize("radius", [0, 1, 2, 6])
def test_interior_equals_the_thresholded_distance_transform(radius: int) -> None:
    for mask in _masks():
        expected = ndimage.distance_transform_edt(np.pad(mask, 1))[1:-1, 1:-1] > radius
        assert np.array_equal(interior(mask, radius), expected)
