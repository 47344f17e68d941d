"""Triangle-mesh geometry shared by stages and metrics: areas, signed volume, components.

Owns face connectivity (:func:`face_components`, :func:`component_summary`,
:func:`largest_component`, :func:`edge_topology`) and the triangle integrals that the routes, the preview, the
exporters and the metrics share (:func:`triangle_normals`, :func:`triangle_areas`,
:func:`signed_volume`, :func:`terrain_inferred_fraction`).  A leaf: numpy and scipy only.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph

from services.worker.pipeline.checks import check_shape
from services.worker.pipeline.types import FloatArray, IntArray, Mesh
from shared.errors import DegenerateGeometryError

__all__ = [
    "component_summary",
    "edge_topology",
    "face_components",
    "largest_component",
    "signed_volume",
    "terrain_inferred_fraction",
    "triangle_areas",
    "triangle_normals",
]


def triangle_normals(tri: FloatArray) -> FloatArray:
    """Area-weighted normal of each triangle: (b − a) × (c − a), of length twice its area.

    Parameters
    ----------
    tri : (m, 3, 3) float64
        Corner positions ``(a, b, c)``, e.g. ``vertices[faces]``.

    Returns
    -------
    normals : (m, 3) float64
        Pointing to the side from which the corners run counter-clockwise (right-handed).
    """
    normals: FloatArray = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return normals


def triangle_areas(tri: FloatArray) -> FloatArray:
    """Area of each triangle.

    Parameters
    ----------
    tri : (m, 3, 3) float64
        Corner positions, e.g. ``vertices[faces]``.

    Returns
    -------
    areas : (m,) float64
        Square units of the positions.
    """
    areas: FloatArray = 0.5 * np.linalg.norm(triangle_normals(tri), axis=1)
    return areas


def signed_volume(vertices: FloatArray, faces: IntArray) -> float:
    """Signed volume enclosed by a triangle mesh (positive when faces point outward).

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64

    Returns
    -------
    volume : float
        Cubic units of ``vertices``; meaningful for a closed mesh.
    """
    tri = vertices[faces]
    return float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)


def face_components(faces: IntArray, n_vertices: int, *, shared: str = "vertex") -> IntArray:
    """Label the connected components of a mesh's faces.

    Parameters
    ----------
    faces : (F, 3) int64
    n_vertices : int
    shared : {"vertex", "edge"}
        What connects two faces: any shared vertex (a fan of triangles touching at one corner is
        one piece), or a shared edge (Open3D's ``cluster_connected_triangles`` and trimesh's
        face adjacency: pieces touching only at a corner count apart — the study's component
        count).

    Returns
    -------
    labels : (F,) int64
        Component id of each face, 0..k-1.

    Raises
    ------
    ValueError
        Unknown ``shared``.
    """
    if shared not in ("vertex", "edge"):
        raise ValueError(f"shared must be 'vertex' or 'edge', not {shared!r}")
    if faces.size == 0:
        return np.zeros(0, dtype=np.int64)
    check_shape(faces, ("F", 3), "faces")
    n_faces = faces.shape[0]
    if shared == "edge":
        # Faces listed next to each other under one sorted edge key share that edge.
        edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1).astype(np.int64)
        keys = edges[:, 0] * max(int(n_vertices), int(faces.max()) + 1) + edges[:, 1]
        order = np.argsort(keys, kind="stable")
        owner = np.repeat(np.arange(n_faces), 3)[order]
        same = keys[order][1:] == keys[order][:-1]
        graph = sparse.coo_matrix(
            (np.ones(int(same.sum()), dtype=np.int8), (owner[:-1][same], owner[1:][same])), shape=(n_faces, n_faces)
        )
        _, edge_labels = csgraph.connected_components(graph, directed=False)
        _, face_labels = np.unique(edge_labels, return_inverse=True)
        return face_labels.reshape(-1).astype(np.int64)
    # Bipartite face–vertex graph: two faces are connected through any shared vertex.
    rows = np.repeat(np.arange(n_faces), 3)
    graph = sparse.coo_matrix(
        (np.ones(rows.size, dtype=np.int8), (rows, n_faces + faces.reshape(-1))),
        shape=(n_faces + n_vertices, n_faces + n_vertices),
    )
    _, labels = csgraph.connected_components(graph, directed=False)
    _, face_labels = np.unique(labels[:n_faces], return_inverse=True)
    return face_labels.reshape(-1).astype(np.int64)


def component_summary(faces: IntArray, n_vertices: int, *, shared: str = "vertex") -> tuple[int, float]:
    """Count the face-connected components and the largest one's share of the faces.

    Parameters
    ----------
    faces : (F, 3) int64
    n_vertices : int
    shared : {"vertex", "edge"}
        What connects two faces (see :func:`face_components`).

    Returns
    -------
    components : int
        0 for a mesh without faces.
    lcc : float
        Faces in the largest component / all faces, in (0, 1]; 0 for a mesh without faces.
    """
    labels = face_components(faces, n_vertices, shared=shared)
    if labels.size == 0:
        return 0, 0.0
    counts = np.bincount(labels)
    return int(counts.size), float(counts.max() / labels.size)


def edge_topology(faces: IntArray, n_vertices: int) -> tuple[bool, bool, int]:
    """Closedness, winding and Euler number of a triangle mesh from its edges.

    The definitions trimesh uses (``is_watertight``, ``is_winding_consistent``,
    ``euler_number``), computed with one sort of the edge keys instead of importing trimesh
    (~0.5 s of a cold CLI run).

    Parameters
    ----------
    faces : (m, 3) int64
    n_vertices : int

    Returns
    -------
    watertight : bool
        Every edge is shared by exactly two faces (``False`` for no faces).
    winding_consistent : bool
        Every edge shared by two faces runs opposite ways in them (``False`` for no faces).
    euler_number : int
        Referenced vertices − unique edges + faces.
    """
    if faces.size == 0:
        return False, False, 0
    check_shape(faces, ("m", 3), "faces")
    directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2).astype(np.int64)
    ordered = np.sort(directed, axis=1)
    key = ordered[:, 0] * max(int(n_vertices), int(faces.max()) + 1) + ordered[:, 1]
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    starts = np.flatnonzero(np.r_[True, sorted_key[1:] != sorted_key[:-1]])
    counts = np.diff(np.r_[starts, sorted_key.size])
    pairs = starts[counts == 2]
    first, second = directed[order[pairs]], directed[order[pairs + 1]]
    referenced = np.zeros(max(int(n_vertices), int(faces.max()) + 1), dtype=bool)
    referenced[faces.ravel()] = True
    return (
        bool((counts == 2).all()),
        bool((first[:, 1] == second[:, 0]).all()),
        int(referenced[:n_vertices].sum()) - int(starts.size) + int(faces.shape[0]),
    )


def largest_component(vertices: FloatArray, faces: IntArray) -> tuple[FloatArray, IntArray]:
    """Keep the face-connected component with the most faces, vertices re-indexed.

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64

    Returns
    -------
    vertices : (n', 3) float64
    faces : (m', 3) int64
    """
    labels = face_components(faces, vertices.shape[0])
    if labels.size == 0:
        raise DegenerateGeometryError("mesh has no faces", vertices=int(vertices.shape[0]))
    keep = faces[labels == np.argmax(np.bincount(labels))]
    used, inverse = np.unique(keep, return_inverse=True)
    return vertices[used], inverse.reshape(-1, 3).astype(np.int64)


def terrain_inferred_fraction(mesh: Mesh) -> float:
    """Area fraction of the terrain top surface that is inferred.

    The terrain top is every upward-facing triangle (normal z > 0): in the solid route exactly
    the height grid (walls are vertical, the base faces down); in the voxel route the upper
    side of the shell.  A triangle counts by the mean inferred flag of its three vertices.

    Parameters
    ----------
    mesh : Mesh
        Printable mesh, print frame (z up).

    Returns
    -------
    fraction : float
        In [0, 1]; 0 when the mesh has no upward-facing area.
    """
    if mesh.n_faces == 0:
        return 0.0
    tri = mesh.vertices[mesh.faces]  # (m, 3, 3)
    normal_z2 = triangle_normals(tri)  # 2·area·n
    area = 0.5 * np.linalg.norm(normal_z2, axis=1)
    top = normal_z2[:, 2] > 0
    total = float(area[top].sum())
    if total <= 0:
        return 0.0
    inferred = 1.0 - mesh.observed[mesh.faces[top]].mean(axis=1)
    return float((area[top] * inferred).sum() / total)
