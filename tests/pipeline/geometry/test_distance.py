"""Exact point-to-mesh distance: both paths against brute force over every triangle."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from services.worker.pipeline.geometry.distance import point_mesh_distance, point_triangle_distance
from services.worker.pipeline.geometry.heightfield import heightfield_grid
from services.worker.pipeline.printable.solid import heightfield_solid


def brute_force(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    tri = vertices[faces]
    return np.array([point_triangle_distance(np.broadcast_to(p, (len(faces), 3)), tri).min() for p in points])


@pytest.mark.parametrize("seed", range(4))
def test_point_triangle_distance_is_a_lower_bound_attained_by_dense_samples(seed: int) -> None:
    rng = np.random.default_rng(seed)
    tri = rng.normal(size=(100, 3, 3))
    tri[:5, 2] = tri[:5, 0] + 0.5 * (tri[:5, 1] - tri[:5, 0])  # degenerate (collinear) triangles
    points = rng.normal(size=(100, 3)) * 2
    exact = point_triangle_distance(points, tri)
    u = rng.random((20000, 2))
    flip = u.sum(axis=1) > 1
    u[flip] = 1 - u[flip]
    samples = tri[:, None, 0] + u[None, :, :1] * (tri[:, None, 1] - tri[:, None, 0])
    samples = samples + u[None, :, 1:] * (tri[:, None, 2] - tri[:, None, 0])
    sampled = np.linalg.norm(samples - points[:, None], axis=2).min(axis=1)
    assert np.all(sampled >= exact - 1e-12)
    assert np.all(sampled - exact < 0.05)


@pytest.mark.parametrize("seed", range(5))
def test_height_grid_solid_matches_brute_force_everywhere(seed: int) -> None:
    rng = np.random.default_rng(seed)
    ny, nx = rng.integers(2, 14, size=2)
    heights = 1.0 + rng.uniform(0, 4, size=(ny, nx))
    vertices, faces = heightfield_solid(heights, cell=0.7)
    assert heightfield_grid(vertices, faces) is not None
    lo, hi = vertices.min(axis=0) - 3.0, vertices.max(axis=0) + 3.0
    # Around the solid, inside it, and close to the top surface (the metric's usual case).
    near = vertices[rng.integers(0, len(vertices), 100)] + rng.normal(0, 0.05, (100, 3))
    points = np.concatenate([rng.uniform(lo, hi, size=(300, 3)), near])
    exact = brute_force(points, vertices, faces)
    np.testing.assert_allclose(point_mesh_distance(points, vertices, faces), exact, atol=1e-9)


def test_other_meshes_take_the_general_path_and_match_brute_force() -> None:
    rng = np.random.default_rng(0)
    sphere = trimesh.creation.icosphere(2)
    box = trimesh.creation.box(extents=(30.0, 2.0, 1.0))  # long thin triangles: bisected
    for mesh in (sphere, box):
        vertices, faces = np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64)
        assert heightfield_grid(vertices, faces) is None
        points = rng.normal(size=(200, 3)) * np.ptp(vertices, axis=0)
        np.testing.assert_allclose(
            point_mesh_distance(points, vertices, faces), brute_force(points, vertices, faces), atol=1e-9
        )


def test_a_moved_grid_vertex_is_not_taken_for_a_height_grid() -> None:
    vertices, faces = heightfield_solid(np.full((4, 5), 2.0), cell=1.0)
    vertices[3, 0] += 0.25
    assert heightfield_grid(vertices, faces) is None
    points = np.array([[3.2, 0.1, 2.3], [-1.0, -1.0, 0.5]])
    np.testing.assert_allclose(point_mesh_distance(points, vertices, faces), brute_force(points, vertices, faces))


def _masked_solid(seed: int) -> tuple[np.ndarray, np.ndarray]:
    from services.worker.pipeline.geometry.heightfield import masked_layout
    from services.worker.pipeline.printable.footprint import clean_cells
    from services.worker.pipeline.printable.masked import masked_solid

    rng = np.random.default_rng(seed)
    ny, nx = rng.integers(4, 16, size=2)
    cells = clean_cells(rng.random((ny - 1, nx - 1)) < 0.6)
    heights = 1.0 + rng.uniform(0, 4, size=(ny, nx))
    layout = masked_layout(cells)
    return masked_solid(heights, layout, 0.7), layout.faces


@pytest.mark.parametrize("seed", range(6))
def test_masked_grid_solid_matches_brute_force_everywhere(seed: int) -> None:
    from services.worker.pipeline.geometry.heightfield import masked_grid

    rng = np.random.default_rng(seed)
    vertices, faces = _masked_solid(seed)
    assert heightfield_grid(vertices, faces) is None and masked_grid(vertices, faces) is not None
    lo, hi = vertices.min(axis=0) - 3.0, vertices.max(axis=0) + 3.0
    near = vertices[rng.integers(0, len(vertices), 150)] + rng.normal(0, 0.05, (150, 3))
    points = np.concatenate([rng.uniform(lo, hi, size=(300, 3)), near])
    np.testing.assert_allclose(point_mesh_distance(points, vertices, faces), brute_force(points, vertices, faces),
                               atol=1e-9)  # fmt: skip


def test_a_moved_masked_grid_vertex_is_not_taken_for_a_masked_grid() -> None:
    from services.worker.pipeline.geometry.heightfield import masked_grid

    vertices, faces = _masked_solid(1)
    vertices[len(vertices) - 1, 0] += 0.2  # an outline vertex off its node
    assert masked_grid(vertices, faces) is None
    points = np.random.default_rng(0).uniform(vertices.min(axis=0), vertices.max(axis=0), size=(50, 3))
    np.testing.assert_allclose(point_mesh_distance(points, vertices, faces), brute_force(points, vertices, faces),
                               atol=1e-9)  # fmt: skip


@pytest.mark.parametrize("seed", range(3))
def test_masked_grid_solid_far_and_batched_points_match_brute_force(seed: int, monkeypatch: pytest.MonkeyPatch) -> None:
    from services.worker.pipeline.geometry import distance

    rng = np.random.default_rng(100 + seed)
    vertices, faces = _masked_solid(seed)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    # Far beyond the footprint (many cells away), on cell borders and nodes, and under the base.
    far = rng.uniform(lo - 15.0, hi + 15.0, size=(200, 3))
    nodes = vertices[rng.integers(0, len(vertices), 100)].copy()
    nodes[:50, 2] += rng.normal(0, 0.3, 50)
    under = rng.uniform(lo, hi, size=(50, 3)) * np.array([1.0, 1.0, -1.0])
    points = np.concatenate([far, nodes, under])
    exact = brute_force(points, vertices, faces)
    np.testing.assert_allclose(point_mesh_distance(points, vertices, faces), exact, atol=1e-9)
    # Split into many small passes (the bound on the search's memory), the answer is the same.
    monkeypatch.setattr(distance, "_MAX_PAIRS", 50)
    np.testing.assert_allclose(point_mesh_distance(points, vertices, faces), exact, atol=1e-9)


def test_point_triangle_distance_over_many_slices_matches_one_by_one() -> None:
    rng = np.random.default_rng(7)
    tri = rng.normal(size=(20_000, 3, 3))
    points = rng.normal(size=(20_000, 3)) * 2
    one_by_one = np.array(
        [point_triangle_distance(points[k : k + 1], tri[k : k + 1])[0] for k in range(0, 20_000, 997)]
    )
    np.testing.assert_array_equal(point_triangle_distance(points, tri)[::997], one_by_one)
