import numpy as np

from services.worker.pipeline.completion.grid import grid_face_components, grid_faces, triangulate_grid
from services.worker.pipeline.geometry.mesh import face_components


def test_grid_faces_are_triangulate_grid_faces_by_grid_index():
    rng = np.random.default_rng(0)
    valid = rng.random((7, 9)) < 0.8
    points = rng.normal(size=(7, 9, 3))
    vertices, faces, index = triangulate_grid(points, valid)
    grid, face_cell = grid_faces(points, valid)
    assert np.array_equal(index[faces], grid) and face_cell.shape == (grid.shape[0],)
    assert np.array_equal(vertices, points.reshape(-1, 3)[index])


def test_grid_face_components_match_the_edge_graph():
    # Random grids, holes and cut faces: the block image labels the faces exactly as the
    # edge-sharing graph does, numbering included.
    rng = np.random.default_rng(1)
    for _ in range(100):
        rows, cols = (int(n) for n in rng.integers(2, 25, 2))
        valid = rng.random((rows, cols)) < rng.uniform(0.3, 1.0)
        faces, face_cell = grid_faces(rng.normal(size=(rows, cols, 3)), valid)
        keep = rng.random(faces.shape[0]) < rng.uniform(0.3, 1.0)
        expected = face_components(faces[keep], rows * cols, shared="edge")
        assert np.array_equal(grid_face_components(face_cell[keep], (rows, cols)), expected)


def test_grid_face_components_separate_pieces_touching_at_a_corner():
    _, face_cell = grid_faces(np.zeros((3, 3, 3)), np.ones((3, 3), dtype=bool))
    cell = face_cell // 4
    keep = (cell == 0) | (cell == 3)  # top-left and bottom-right cells: one shared vertex only
    labels = grid_face_components(face_cell[keep], (3, 3))
    kept_cell = cell[keep]
    assert sorted(labels.tolist()) == [0, 0, 1, 1]
    assert (labels[kept_cell == 0] == labels[0]).all() and (labels[kept_cell == 3] != labels[0]).all()
    assert grid_face_components(np.zeros(0, dtype=np.int64), (3, 3)).size == 0
