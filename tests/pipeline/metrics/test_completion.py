import numpy as np
import pytest

from services.worker.pipeline.geometry.mesh import face_components
from services.worker.pipeline.metrics.completion import (
    completion_metrics,
    sample_mesh,
    topology_metrics,
)
from shared.errors import DegenerateGeometryError


def grid_mesh(n=40, size=1.0, z=0.0):
    """A flat n×n square in the z plane, two triangles per cell."""
    xs = np.linspace(0.0, size, n)
    xx, yy = np.meshgrid(xs, xs)
    vertices = np.c_[xx.ravel(), yy.ravel(), np.full(n * n, z)]
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.r_[np.c_[a, b, c], np.c_[b, d, c]].astype(np.int64)
    return vertices, faces


def test_sample_mesh_uniform_on_square():
    vertices, faces = grid_mesh()
    pts = sample_mesh(vertices, faces, 20000, seed=1)
    assert pts.shape == (20000, 3)
    assert (pts[:, :2] >= 0).all() and (pts[:, :2] <= 1).all() and (pts[:, 2] == 0).all()
    # Area-uniform: each quadrant holds a quarter of the samples.
    counts = np.histogram2d(pts[:, 0], pts[:, 1], bins=2, range=[[0, 1], [0, 1]])[0]
    np.testing.assert_allclose(counts / 20000, 0.25, atol=0.02)
    np.testing.assert_array_equal(pts, sample_mesh(vertices, faces, 20000, seed=1))


def test_sample_mesh_weights_by_area():
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [10, 0, 0], [13, 0, 0], [10, 3, 0]], dtype=float)
    faces = np.array([[0, 1, 2], [3, 4, 5]])
    pts = sample_mesh(vertices, faces, 10000, seed=0)
    assert (pts[:, 0] >= 10).mean() == pytest.approx(9 / 10, abs=0.02)


def test_sample_mesh_without_faces():
    with pytest.raises(DegenerateGeometryError, match="no faces"):
        sample_mesh(np.zeros((3, 3)), np.zeros((0, 3), dtype=np.int64), 10, seed=0)


def test_mesh_against_its_own_samples_scores_the_floor():
    vertices, faces = grid_mesh()
    reference = sample_mesh(vertices, faces, 40000, seed=7)
    m = completion_metrics(vertices, faces, reference)
    assert m["tau"] == pytest.approx(0.01 * np.sqrt(2.0), rel=1e-3)
    assert m["chamfer"] < 0.008
    assert m["coverage"] > 0.95
    assert m["novelty"] < 0.005
    assert m["chamfer"] == pytest.approx(m["accuracy"] + m["completeness"])


def test_shifted_mesh_is_all_novel():
    vertices, faces = grid_mesh()
    reference = sample_mesh(vertices, faces, 20000, seed=7)
    shifted = vertices + np.array([0.0, 0.0, 0.2])  # 14 % of the diagonal off the reference
    m = completion_metrics(shifted, faces, reference)
    assert m["novelty"] == 1.0
    assert m["coverage"] == 0.0
    assert m["chamfer"] == pytest.approx(2 * 0.2 / np.sqrt(2.0), rel=0.05)


def test_half_mesh_covers_half():
    vertices, faces = grid_mesh()
    reference = sample_mesh(vertices, faces, 20000, seed=7)
    centroids = vertices[faces].mean(axis=1)
    half = faces[centroids[:, 0] < 0.5]
    m = completion_metrics(vertices, half, reference)
    assert m["coverage"] == pytest.approx(0.5, abs=0.03)
    assert m["novelty"] < 0.005


def test_topology_two_pieces():
    vertices, faces = grid_mesh(10)
    far = vertices + 5.0
    tri = np.array([[0, 1, 10]])
    all_vertices = np.r_[vertices, far]
    all_faces = np.r_[faces, tri + vertices.shape[0]]
    t = topology_metrics(all_vertices, all_faces)
    assert t == {
        "vertices": 200,
        "faces": faces.shape[0] + 1,
        "components": 2,
        "lcc": pytest.approx(faces.shape[0] / (faces.shape[0] + 1)),
    }
    labels = face_components(all_faces, all_vertices.shape[0])
    assert labels[-1] != labels[0] and (labels[:-1] == labels[0]).all()


def test_topology_counts_components_through_shared_edges():
    # The study's CC (Open3D's cluster_connected_triangles): two triangles touching at one
    # corner are two pieces; a third sharing an edge with the first joins it.
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0], [1, 1, 0]], dtype=float)
    bowtie = np.array([[0, 1, 2], [0, 3, 4]])
    t = topology_metrics(vertices, bowtie)
    assert t["components"] == 2 and t["lcc"] == pytest.approx(0.5)
    assert face_components(bowtie, 6).tolist() == [0, 0]  # by vertex: one piece
    t = topology_metrics(vertices, np.r_[bowtie, [[1, 5, 2]]])
    assert t["components"] == 2 and t["lcc"] == pytest.approx(2 / 3)


def test_topology_empty():
    t = topology_metrics(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))
    assert t == {"vertices": 0, "faces": 0, "components": 0, "lcc": 0.0}
