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
    heights, face_index, weights = rasterize_top(points, np.concatenate([faces, faces + 4]), np.zeros(2), 1.0, (12, 12))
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


def _reference_top(points, faces, origin, cell, shape):
    """The z-buffer by ``np.maximum.at`` over every covering pair, the last pair winning ties."""
    from services.worker.pipeline.geometry.raster import _covering_pairs

    best = np.full(shape[0] * shape[1], -np.inf)
    face = np.full(best.size, -1)
    pairs = list(_covering_pairs(points, faces, origin, cell, shape))
    z = points[faces, 2]
    for owner, node, l1, l2 in pairs:
        zt = z[owner]
        np.maximum.at(best, node, zt[:, 0] + l1 * (zt[:, 1] - zt[:, 0]) + l2 * (zt[:, 2] - zt[:, 0]))
    for owner, node, l1, l2 in pairs:
        zt = z[owner]
        h = zt[:, 0] + l1 * (zt[:, 1] - zt[:, 0]) + l2 * (zt[:, 2] - zt[:, 0])
        win = h == best[node]
        face[node[win]] = owner[win]
    return np.where(face >= 0, best, np.nan), face


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("chunk", [7, 4_000_000])
def test_z_buffer_is_the_maximum_over_covering_pairs_in_any_chunking(seed: int, chunk: int, monkeypatch) -> None:
    from services.worker.pipeline.geometry import raster

    # Many overlapping layers (nodes covered up to ~10 times), some with equal heights (ties).
    rng = np.random.default_rng(seed)
    points = rng.uniform(-2.0, 12.0, size=(90, 3))
    points[:, 2] = np.round(points[:, 2])  # shared heights: ties between layers
    faces = rng.integers(0, 90, size=(150, 3))
    origin, shape = np.array([0.0, 0.0]), (11, 9)
    want_h, want_face = _reference_top(points, faces, origin, 1.0, shape)
    monkeypatch.setattr(raster, "_CHUNK", chunk)
    heights, face_index, weights = rasterize_top(points, faces, origin, 1.0, shape)
    np.testing.assert_array_equal(heights.ravel(), want_h)
    np.testing.assert_array_equal(face_index.ravel(), want_face)
    top = raster.top_faces(points, faces, origin, 1.0, shape)
    np.testing.assert_array_equal(np.sort(top.node), np.flatnonzero(face_index.ravel() >= 0))
    np.testing.assert_array_equal(top.face, face_index.ravel()[top.node])
    np.testing.assert_array_equal(top.l1, weights.reshape(-1, 3)[top.node, 1])
    np.testing.assert_array_equal(top.l2, weights.reshape(-1, 3)[top.node, 2])
    np.testing.assert_array_equal(raster.top_heights(points, faces, top), heights.ravel()[top.node])


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("cell", [1.0, 2.5])  # 2.5: most boxes hold no node (dropped before any pair)
def test_top_faces_is_the_z_buffer_at_its_covered_nodes_over_many_box_sizes(seed: int, cell: float) -> None:
    from services.worker.pipeline.geometry import raster

    # Thousands of small triangles (every common box size its own broadcast pass) and a few large
    # ones, flat at one of three heights: some nodes shared, many of those by equal heights.
    rng = np.random.default_rng(seed)
    corner = rng.uniform(-1.0, 121.0, size=(3000, 1, 2))
    small = corner + rng.uniform(-2.5, 2.5, size=(3000, 3, 2))
    large = rng.uniform(0.0, 12.0, size=(10, 3, 2)) + rng.uniform(0.0, 110.0, size=(10, 1, 2))
    xy = np.concatenate([small, large]).reshape(-1, 2)
    level = np.repeat(rng.integers(0, 3, size=xy.shape[0] // 3), 3).astype(float)
    points = np.column_stack([xy, level])
    faces = np.arange(points.shape[0]).reshape(-1, 3)
    origin, shape = np.array([0.0, 0.0]), (round(120 / cell), round(121 / cell))
    heights, face_index, weights = rasterize_top(points, faces, origin, cell, shape)
    top = raster.top_faces(points, faces, origin, cell, shape)
    np.testing.assert_array_equal(np.sort(top.node), np.flatnonzero(face_index.ravel() >= 0))
    np.testing.assert_array_equal(top.face, face_index.ravel()[top.node])
    np.testing.assert_array_equal(top.l1, weights.reshape(-1, 3)[top.node, 1])
    np.testing.assert_array_equal(top.l2, weights.reshape(-1, 3)[top.node, 2])
    np.testing.assert_array_equal(raster.top_heights(points, faces, top), heights.ravel()[top.node])
