"""Mesh geometry: integrals, normals and components of boxes and spheres, the inferred share of a terrain top."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from services.worker.pipeline.geometry.mesh import (
    component_summary,
    edge_report,
    edge_topology,
    face_components,
    largest_component,
    signed_volume,
    terrain_inferred_fraction,
    triangle_areas,
    triangle_normals,
)
from shared.errors import DegenerateGeometryError
from tests.utils.meshes import terrain_block


def test_inferred_fraction_is_by_top_area():
    # Observed up to x = 5 of 20: five columns of cells observed, the next one half (its two
    # triangles have one and two observed corners of three).
    fraction = terrain_inferred_fraction(terrain_block(observed_left_of=5.0))
    assert fraction == pytest.approx(1 - 5.5 / 20)
    assert terrain_inferred_fraction(terrain_block(observed_left_of=-1.0)) == 1.0


def box(extents: tuple[float, float, float], offset: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    mesh = trimesh.creation.box(extents=extents)
    return np.asarray(mesh.vertices) + [offset, 0.0, 0.0], np.asarray(mesh.faces, dtype=np.int64)


def test_box_integrals_and_outward_normals():
    vertices, faces = box((10.0, 20.0, 5.0))
    tri = vertices[faces]
    assert signed_volume(vertices, faces) == pytest.approx(1000.0)
    assert signed_volume(vertices, faces[:, ::-1]) == pytest.approx(-1000.0)
    assert triangle_areas(tri).sum() == pytest.approx(2 * (10 * 20 + 10 * 5 + 20 * 5))
    normals = triangle_normals(tri)
    assert np.linalg.norm(normals, axis=1) == pytest.approx(2 * triangle_areas(tri))
    assert (np.einsum("ij,ij->i", normals, tri.mean(axis=1)) > 0).all()  # outward from the centre


def test_face_areas_are_the_triangle_areas_of_the_gathered_corners_bit_for_bit() -> None:
    from services.worker.pipeline.geometry.mesh import face_areas, triangle_areas

    rng = np.random.default_rng(3)
    vertices = rng.normal(size=(500, 3)) * 10
    faces = rng.integers(0, 500, size=(2000, 3))
    faces[:10, 1] = faces[:10, 0]  # degenerate faces have zero area
    areas = face_areas(vertices, faces)
    np.testing.assert_array_equal(areas, triangle_areas(vertices[faces]))
    assert np.all(areas[:10] == 0.0)


def test_components_of_two_boxes_and_of_nothing():
    small_v, small_f = box((1.0, 1.0, 1.0))
    sphere = trimesh.creation.icosphere(subdivisions=1)  # 80 faces against the box's 12
    big_v, big_f = np.asarray(sphere.vertices) + [5.0, 0.0, 0.0], np.asarray(sphere.faces, dtype=np.int64)
    vertices = np.concatenate([small_v, big_v])
    faces = np.concatenate([small_f, big_f + len(small_v)])
    components, lcc = component_summary(faces, len(vertices))
    assert components == 2 and lcc == pytest.approx(len(big_f) / len(faces))
    kept_v, kept_f = largest_component(vertices, faces)
    assert len(kept_f) == len(big_f) and len(kept_v) == len(big_v) and kept_f.max() == len(kept_v) - 1
    assert component_summary(np.zeros((0, 3), dtype=np.int64), 0) == (0, 0.0)
    with pytest.raises(DegenerateGeometryError):
        largest_component(vertices, np.zeros((0, 3), dtype=np.int64))


def _topology_cases() -> list[tuple[str, np.ndarray, np.ndarray]]:
    from services.worker.pipeline.printable.solid import heightfield_solid

    rng = np.random.default_rng(3)
    box = trimesh.creation.box()
    sphere = trimesh.creation.icosphere(2)
    v, f = np.asarray(box.vertices), np.asarray(box.faces, np.int64)
    flipped = f.copy()
    flipped[0] = flipped[0, ::-1]
    fin = np.concatenate([f, [[0, 1, 2]]])  # a third face on an edge: not two per edge
    spare = np.concatenate([v, rng.normal(size=(4, 3))])  # unreferenced vertices
    two = np.concatenate([f, f + len(v)])
    grid_v, grid_f = heightfield_solid(1.0 + rng.uniform(0, 2, (5, 7)), 0.5)
    soup = rng.integers(0, 30, size=(60, 3))
    return [
        ("box", v, f),
        ("open box", v, f[:-1]),
        ("flipped face", v, flipped),
        ("fin", v, fin),
        ("unreferenced vertices", spare, f),
        ("two boxes", np.concatenate([v, v + 3]), two),
        ("sphere", np.asarray(sphere.vertices), np.asarray(sphere.faces, np.int64)),
        ("height grid solid", grid_v, grid_f),
        ("random soup", rng.normal(size=(30, 3)), soup),
    ]


@pytest.mark.parametrize("case", range(9))
def test_edge_topology_agrees_with_trimesh(case: int) -> None:
    name, vertices, faces = _topology_cases()[case]
    tm = trimesh.Trimesh(vertices=vertices, faces=faces, process=False, validate=False)
    expected = (bool(tm.is_watertight), bool(tm.is_winding_consistent), int(tm.euler_number))
    assert edge_topology(faces, len(vertices)) == expected, name


def test_edge_topology_of_no_faces() -> None:
    assert edge_topology(np.zeros((0, 3), np.int64), 4) == (False, False, 0)


def test_components_through_edges_split_pinched_pieces():
    # Two boxes sharing one corner vertex: one piece through vertices, two through edges.
    v1, f1 = box((1.0, 1.0, 1.0))
    v2, f2 = box((1.0, 1.0, 1.0), offset=1.0)
    corner = np.flatnonzero(np.all(np.isclose(v1, [0.5, 0.5, 0.5]), axis=1))[0]
    other = np.flatnonzero(np.all(np.isclose(v2, [0.5, -0.5, -0.5]), axis=1))[0]
    shift = v2 + [0.0, 1.0, 1.0]  # that corner of the second box onto the first one's
    keep = np.arange(len(v2)) != other
    remap = np.cumsum(keep) - 1 + len(v1)
    remap[other] = corner
    vertices = np.concatenate([v1, shift[keep]])
    faces = np.concatenate([f1, remap[f2]])
    assert component_summary(faces, len(vertices)) == (1, 1.0)
    assert component_summary(faces, len(vertices), shared="edge") == (2, 0.5)
    labels = face_components(faces, len(vertices), shared="edge")
    assert set(labels[: len(f1)]) == {labels[0]} and labels[-1] != labels[0]
    with pytest.raises(ValueError, match="shared"):
        face_components(faces, len(vertices), shared="corner")


@pytest.mark.parametrize("seed", range(3))
def test_corner_rows_give_the_gathered_triangles_numbers_bit_for_bit(seed: int) -> None:
    from services.worker.pipeline.geometry.mesh import corner_normals, face_corners, signed_volume

    rng = np.random.default_rng(seed)
    vertices = rng.normal(size=(500, 3)) * 10.0 ** rng.integers(-3, 4)
    faces = rng.integers(0, 500, size=(2000, 3))
    tri = vertices[faces]
    a, b, c = face_corners(vertices, faces)
    for k, corner in enumerate((a, b, c)):
        np.testing.assert_array_equal(corner, tri[:, k].T)
    np.testing.assert_array_equal(corner_normals(a, b, c), triangle_normals(tri))
    # The einsum over gathered rows the volume was first written with.
    reference = float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)
    assert signed_volume(vertices, faces) == reference


def test_edge_report_counts_the_components_as_component_summary():
    rng = np.random.default_rng(11)
    for k in range(200):
        n = int(rng.integers(1, 50))
        faces = rng.integers(0, n, size=(int(rng.integers(1, 60)), 3))
        if k % 2:  # clustered indices: several pieces
            faces = (faces // 3) * 3 + rng.integers(0, 3, size=faces.shape)
        n_vertices = int(faces.max()) + 1 + int(rng.integers(0, 4))
        report = edge_report(faces, n_vertices, components=True)
        assert (report.components, report.lcc) == component_summary(faces, n_vertices)
        assert report[:4] == edge_report(faces, n_vertices)[:4]
