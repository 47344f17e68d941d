"""The masked height-grid solid: walls along any outline (concave, holed), a strip-zipped flat base."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from services.worker.pipeline.geometry.heightfield import masked_layout, pinch_points
from services.worker.pipeline.geometry.verdict import check_printable
from services.worker.pipeline.printable.footprint import clean_cells
from tests.utils.meshes import assert_printable


def _solid(cells: np.ndarray, heights: np.ndarray, cell: float = 1.0) -> tuple[np.ndarray, np.ndarray, object]:
    layout = masked_layout(cells)
    nx = cells.shape[1] + 1
    ti, tj = np.divmod(layout.top_nodes, nx)
    bi, bj = np.divmod(layout.bottom_nodes, nx)
    top = np.column_stack([tj * cell, ti * cell, heights.ravel()[layout.top_nodes]])
    bottom = np.column_stack([bj * cell, bi * cell, np.zeros(bi.size)])
    return np.concatenate([top, bottom]), layout.faces, layout


def _prism_volume(cells: np.ndarray, heights: np.ndarray, cell: float = 1.0) -> float:
    """Exact volume under the two top triangles (v00, v01, v11), (v00, v11, v10) of each kept cell."""
    h00, h01, h10, h11 = heights[:-1, :-1], heights[:-1, 1:], heights[1:, :-1], heights[1:, 1:]
    per_cell = (cell * cell / 2) * ((h00 + h01 + h11) / 3 + (h00 + h11 + h10) / 3)
    return float(per_cell[cells].sum())


def _l_shape() -> np.ndarray:
    cells = np.ones((10, 14), dtype=bool)
    cells[5:, 7:] = False
    return cells


def _u_shape() -> np.ndarray:
    cells = np.ones((12, 15), dtype=bool)
    cells[3:, 5:10] = False  # the U's notch, open to the north
    return cells


def _ring() -> np.ndarray:
    cells = np.ones((11, 11), dtype=bool)
    cells[3:8, 3:8] = False  # a hole: walls go round it too
    return cells


@pytest.mark.parametrize("make", [_l_shape, _u_shape, _ring])
def test_concave_and_holed_masks_close_into_one_manifold_with_the_exact_volume(make):
    cells = make()
    ny, nx = cells.shape[0] + 1, cells.shape[1] + 1
    rng = np.random.default_rng(1)
    heights = 2.0 + rng.random((ny, nx))
    vertices, faces, layout = _solid(cells, heights)
    report = check_printable(vertices, faces)
    assert_printable(report)
    holes = 1 if make is _ring else 0
    assert report["euler_number"] == 2 - 2 * holes
    assert report["volume_mm3"] == pytest.approx(_prism_volume(cells, heights), rel=1e-12)
    assert trimesh.Trimesh(vertices, faces, process=False).is_watertight
    # The top covers exactly the kept cells' area, and the base (facing down) the same area.
    tri = vertices[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert 0.5 * normal[: layout.n_top_faces, 2].sum() == pytest.approx(cells.sum())
    assert -0.5 * normal[normal[:, 2] < -1e-12, 2].sum() == pytest.approx(cells.sum())


def test_walls_follow_the_outline_and_are_vertical():
    cells = _l_shape()
    heights = np.full((cells.shape[0] + 1, cells.shape[1] + 1), 3.0)
    vertices, faces, layout = _solid(cells, heights)
    tri = vertices[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    walls = np.abs(normal[:, 2]) < 1e-12
    # Every wall stands on an edge between a kept and a dropped cell: its footprint is the outline.
    pad = np.pad(cells, 1)
    mid = tri[walls].mean(axis=1)[:, :2]  # wall-face centroids, on the outline
    outward = normal[walls, :2] / np.linalg.norm(normal[walls, :2], axis=1, keepdims=True)
    inside = np.floor(mid - 0.25 * outward).astype(int)  # the kept cell behind the wall
    outside = np.floor(mid + 0.25 * outward).astype(int)  # the dropped cell (or off the grid) in front
    assert pad[inside[:, 1] + 1, inside[:, 0] + 1].all()
    assert not pad[outside[:, 1] + 1, outside[:, 0] + 1].any()
    # The outline of an L of 10 × 14 cells with a 5 × 7 notch is 2 (10 + 14) cells long: 2 faces per cell edge.
    assert walls.sum() == 2 * 2 * (10 + 14)
    # The base holds no interior vertex: only the outline's bottom vertices.
    assert layout.bottom_nodes.size == 2 * (10 + 14)


def test_cells_touching_only_diagonally_are_refused_then_bridged_into_a_manifold():
    cells = np.zeros((6, 6), dtype=bool)
    cells[:3, :3] = True
    cells[3:, 3:] = True  # the two blocks meet at one corner: a pinch vertex
    assert pinch_points(cells).sum() == 1
    with pytest.raises(ValueError, match="corner"):
        masked_layout(cells)
    bridged = clean_cells(cells)
    assert not pinch_points(bridged).any()
    assert (bridged >= cells).all() and bridged.sum() == cells.sum() + 1
    vertices, faces, _ = _solid(bridged, np.full((7, 7), 2.0))
    report = check_printable(vertices, faces)
    assert_printable(report)
    assert report["volume_mm3"] == pytest.approx(2.0 * bridged.sum())


def test_random_masks_cleaned_are_always_printable():
    rng = np.random.default_rng(7)
    for _ in range(40):
        cells = clean_cells(rng.random((14, 17)) < 0.55)
        heights = 1.0 + rng.random((15, 18))
        vertices, faces, _ = _solid(cells, heights)
        report = check_printable(vertices, faces)
        assert_printable(report)
        assert report["euler_number"] == 2  # one piece, holes filled
        assert report["volume_mm3"] == pytest.approx(_prism_volume(cells, heights), rel=1e-12)


def test_a_single_cell_is_a_box():
    vertices, faces, _ = _solid(np.ones((1, 1), dtype=bool), np.full((2, 2), 4.0), cell=0.5)
    report = check_printable(vertices, faces)
    assert_printable(report)
    assert report["volume_mm3"] == pytest.approx(0.25 * 4.0)


def test_an_empty_mask_is_refused():
    with pytest.raises(ValueError, match="at least one cell"):
        masked_layout(np.zeros((3, 3), dtype=bool))
