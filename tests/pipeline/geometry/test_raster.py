"""The triangle z-buffer on analytic planes."""

from __future__ import annotations

import numpy as np
import pytest

from services.worker.pipeline.geometry.raster import rasterize_top


def test_rasterize_top_interpolates_planes_exactly_and_keeps_the_top_layer():
    # Two triangles of the plane z = 1 + 0.3 x - 0.2 y over [0, 10]², and a copy 5 below.
    xy = np.array([[0, 0], [10, 0], [0, 10], [10, 10]], dtype=float)
    upper = np.column_stack([xy, 1 + 0.3 * xy[:, 0] - 0.2 * xy[:, 1]])
    faces = np.array([[0, 1, 3], [0, 3, 2]])
    points = np.concatenate([upper, upper - [0, 0, 5.0]])
    heights, face_index, weights = rasterize_top(
        points, np.concatenate([faces, faces + 4]), np.zeros(2), 1.0, (12, 12)
    )
    ii, jj = np.mgrid[0:11, 0:11]
    assert heights[:11, :11] == pytest.approx(1 + 0.3 * jj - 0.2 * ii)
    assert np.isnan(heights[11]).all() and (face_index[:, 11] == -1).all()
    assert (face_index[:11, :11] < 2).all()  # the lower copy never wins
    assert weights[:11, :11].sum(axis=2) == pytest.approx(np.ones((11, 11)))
    assert (weights[:11, :11] >= -1e-9).all()


@pytest.mark.parametrize("seed", range(4))
def test_coverage_is_exactly_where_the_z_buffer_has_a_height(seed: int) -> None:
    from services.worker.pipeline.geometry.raster import rasterize_coverage

    rng = np.random.default_rng(seed)
    points = rng.uniform(-2.0, 12.0, size=(60, 3))
    faces = rng.integers(0, 60, size=(80, 3))
    faces[:3, 2] = faces[:3, 1]  # degenerate triangles cover nothing
    origin, shape = np.array([0.0, 0.0]), (11, 9)
    heights = rasterize_top(points, faces, origin, 1.0, shape)[0]
    np.testing.assert_array_equal(rasterize_coverage(points, faces, origin, 1.0, shape), np.isfinite(heights))
