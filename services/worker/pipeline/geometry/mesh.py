"""Triangle-mesh geometry shared by stages and metrics: areas, signed volume, components.

Owns face connectivity (:func:`face_components`, :func:`component_summary`,
:func:`largest_component`), edge topology (:func:`edge_report`, :func:`edge_topology`) and the
triangle integrals that the routes, the preview, the exporters and the metrics share
(:func:`triangle_normals`, :func:`triangle_areas`, :func:`signed_volume`,
:func:`terrain_inferred_fraction`).  A leaf: numpy and scipy only.

:func:`face_corners` and :func:`corner_normals` give the corners and normals of a mesh's faces
without the (m, 3, 3) gather, the same numbers faster.

A mesh is ``vertices``, (n, 3) float64 positions, and ``faces``, (m, 3) int64 corner indices
into them; results come in the positions' units.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph

from services.worker.pipeline.checks import check_shape
from services.worker.pipeline.types import FloatArray, IntArray, Mesh
from shared.errors import DegenerateGeometryError

__all__ = [
    "component_summary",
    "corner_normals",
    "face_corners",
    "EdgeReport",
    "edge_report",
    "edge_topology",
    "face_areas",
    "face_components",
    "largest_component",
    "row_lengths",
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
    u, v = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    normals: FloatArray = np.empty(u.shape)
    _cross(u.T, v.T, normals.T)
    return normals


def face_corners(vertices: FloatArray, faces: IntArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Each face's corners by coordinate: ``vertices[faces[:, k]].T`` for k = 0, 1, 2.

    Parameters
    ----------
    vertices, faces : (n, 3) float64, (m, 3) int64
        A mesh (see the module docstring).

    Returns
    -------
    a, b, c : (3, m) float64
        x, y, z rows of the first, second and third corners, each the transpose of an (m, 3)
        row gather (``take`` along axis 0: ~2.5× faster than ``vertices[faces]``).  The memory
        stays (m, 3) rows, so a matrix product over them runs the same BLAS call, with the same
        rounding, as over ``vertices[faces][:, k]``.
    """
    corners = np.ascontiguousarray(faces.T)
    a, b, c = (vertices.take(corners[k], axis=0).T for k in range(3))
    return a, b, c


def corner_normals(a: FloatArray, b: FloatArray, c: FloatArray) -> FloatArray:
    """:func:`triangle_normals` of corners given by coordinate rows (:func:`face_corners`), bit for bit.

    Parameters
    ----------
    a, b, c : (3, m) float64

    Returns
    -------
    normals : (m, 3) float64
    """
    normals: FloatArray = np.empty((a.shape[1], 3))
    _cross(b - a, c - a, normals.T)
    return normals


def _cross(u: FloatArray, v: FloatArray, out: FloatArray) -> None:
    # np.cross's products on (3, m) coordinate rows, written out: the same bits without its
    # broadcasting set-up (~25 %).
    np.subtract(u[1] * v[2], u[2] * v[1], out=out[0])
    np.subtract(u[2] * v[0], u[0] * v[2], out=out[1])
    np.subtract(u[0] * v[1], u[1] * v[0], out=out[2])


def row_lengths(vectors: np.ndarray) -> FloatArray:
    """Euclidean length of each row of an (m, 3) float64 array, (m,) float64.

    ``np.linalg.norm(vectors, axis=1)`` bit for bit (its sum of squares runs x, y, z in that
    order too), on whole columns instead of a reduction over rows of three: ~3× faster.
    """
    x, y, z = vectors[:, 0], vectors[:, 1], vectors[:, 2]
    lengths: FloatArray = np.sqrt(x * x + y * y + z * z)
    return lengths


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


def face_areas(vertices: FloatArray, faces: IntArray) -> FloatArray:
    """Area of each face, without gathering the (m, 3, 3) corner array.

    :func:`triangle_areas` of ``vertices[faces]``, bit for bit: the same products, differences
    and sums (``np.linalg.norm`` adds a row's three squares in order), each on one contiguous
    (m,) row gathered from a contiguous coordinate column: ~1.8× as fast as on the strided
    (3, m) rows of :func:`face_corners` (153k faces: 8 → 4.5 ms).

    Parameters
    ----------
    vertices, faces : (n, 3) float64, (m, 3) int64
        A mesh (see the module docstring): the areas come in its square units.

    Returns
    -------
    areas : (m,) float64
    """
    a, b, c = np.ascontiguousarray(faces.T)
    x, y, z = (np.ascontiguousarray(vertices[:, k]) for k in range(3))
    ax, ay, az = x[a], y[a], z[a]
    ux, uy, uz = x[b] - ax, y[b] - ay, z[b] - az
    vx, vy, vz = x[c] - ax, y[c] - ay, z[c] - az
    # _cross's products, then the squared norm.
    n0 = uy * vz - uz * vy
    n1 = uz * vx - ux * vz
    n2 = ux * vy - uy * vx
    areas: FloatArray = 0.5 * np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    return areas


def signed_volume(vertices: FloatArray, faces: IntArray) -> float:
    """Signed volume enclosed by a triangle mesh (positive when faces point outward).

    Parameters
    ----------
    vertices, faces : (n, 3) float64, (m, 3) int64
        A mesh (see the module docstring); meaningful when it is closed.

    Returns
    -------
    volume : float
        Cubic units of the positions.
    """
    a, b, c = face_corners(vertices, faces)
    cross: FloatArray = np.empty((faces.shape[0], 3))
    _cross(b, c, cross.T)  # = np.cross(b.T, c.T), bit for bit
    # a.T is (m, 3) C-ordered: the same einsum kernel, so the same per-face bits, as on vertices[faces][:, 0].
    return float(np.einsum("ij,ij->i", a.T, cross).sum() / 6.0)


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
        faces = faces.astype(np.int64, copy=False)
        start, end = faces.reshape(-1), np.roll(faces, -1, axis=1).reshape(-1)
        keys = np.minimum(start, end) * max(int(n_vertices), int(faces.max()) + 1) + np.maximum(start, end)
        order = np.argsort(keys, kind="stable")
        owner = order // 3  # edge slot 3·f + k belongs to face f
        sorted_keys = keys[order]
        same = sorted_keys[1:] == sorted_keys[:-1]
        # CSR of float64, the form csgraph works on (an int8 COO would be converted first).
        graph = sparse.csr_matrix(
            (np.ones(int(same.sum())), (owner[:-1][same], owner[1:][same])), shape=(n_faces, n_faces)
        )
        # The graph's nodes are the faces, and its labels are already 0..k-1.
        _, face_labels = csgraph.connected_components(graph, directed=False)
        return np.asarray(face_labels, dtype=np.int64)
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


class EdgeReport(NamedTuple):
    """What one sort of a mesh's edges says about it (see :func:`edge_report`)."""

    closed: bool
    winding_consistent: bool
    euler_number: int
    halfedges_paired: bool
    components: int = 0  # vertex-connected face components, when asked for
    lcc: float = 0.0  # the largest one's share of the faces, when asked for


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
    report = edge_report(faces, n_vertices)
    return report.closed, report.winding_consistent, report.euler_number


def edge_report(faces: IntArray, n_vertices: int, *, components: bool = False) -> EdgeReport:
    """Edge topology of a triangle mesh: :func:`edge_topology` plus manifold3d's halfedge pairing.

    One sort of the directed edges, each packed as ``(undirected key) · 2 + direction`` in an
    int64, answers every question: the runs of equal undirected keys are the edges, their
    lengths the faces sharing each, the direction bits how those faces run along it.

    Parameters
    ----------
    faces : (m, 3) int64
        Indices below ``max(n_vertices, faces.max() + 1)`` < 2³¹.
    n_vertices : int
    components : bool
        Also count the face components, as :func:`component_summary` (``shared="vertex"``)
        does: from the sorted edges, already in the row order of a sparse graph on the vertices
        (about half the cost of that function's face–vertex graph).

    Returns
    -------
    EdgeReport
        ``closed``, ``winding_consistent``, ``euler_number`` as :func:`edge_topology`;
        ``halfedges_paired``: every edge between two distinct vertices is run as often in one
        direction as in the other, the condition under which manifold3d pairs every halfedge
        (its ``NotManifold`` test; ``True`` for no faces, as manifold3d's empty mesh);
        ``components`` and ``lcc`` as :func:`component_summary`, when asked for (else 0).
    """
    if faces.size == 0:
        return EdgeReport(False, False, 0, True)
    check_shape(faces, ("m", 3), "faces")
    faces = faces.astype(np.int64, copy=False)
    start = faces.reshape(-1)
    end = np.roll(faces, -1, axis=1).reshape(-1)
    n = max(int(n_vertices), int(faces.max()) + 1)
    key = np.minimum(start, end)
    key *= n
    key += np.maximum(start, end)
    key <<= 1
    key += start > end
    key.sort()
    edge = key >> 1
    new_edge = np.empty(edge.size, dtype=bool)
    new_edge[0] = True
    np.not_equal(edge[1:], edge[:-1], out=new_edge[1:])
    starts = np.flatnonzero(new_edge)
    counts = np.diff(starts, append=edge.size)
    backward = np.add.reduceat(key & 1, starts)
    # A run of two winds oppositely when its direction bits differ.  Only a degenerate face
    # (a repeated index) has self-edges (a, a): they read the same either way (trimesh counts
    # them consistent) and manifold3d drops them from the pairing.
    opposite = backward[counts == 2] == 1
    balanced = 2 * backward == counts
    if (start == end).any():
        self_edge = edge[starts] // n == edge[starts] % n
        opposite |= self_edge[counts == 2]
        balanced |= self_edge
    referenced = np.zeros(n, dtype=bool)
    referenced[start] = True
    euler = int(np.count_nonzero(referenced[:n_vertices])) - int(starts.size) + int(faces.shape[0])
    pieces, lcc = _edge_components(edge[starts], n, faces[:, 0]) if components else (0, 0.0)
    return EdgeReport(bool((counts == 2).all()), bool(opposite.all()), euler, bool(balanced.all()), pieces, lcc)


def _edge_components(edges: IntArray, n: int, first: IntArray) -> tuple[int, float]:
    """Face components from a mesh's sorted unique edge keys ``low · n + high`` (see :func:`edge_report`).

    Faces sharing a vertex are joined through the edges at it, so the faces' components are
    the vertex graph's, each face in its first corner's (``first``: (m,) int64).
    """
    low, high = np.divmod(edges, n)
    # Sorted keys list each low vertex's edges together, high vertices increasing: CSR rows.
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(low, minlength=n), out=indptr[1:])
    graph = sparse.csr_matrix((np.ones(edges.size), high, indptr), shape=(n, n))
    _, labels = csgraph.connected_components(graph, directed=False)
    sizes = np.bincount(labels.take(first))
    return int(np.count_nonzero(sizes)), float(sizes.max() / first.size)


def largest_component(vertices: FloatArray, faces: IntArray) -> tuple[FloatArray, IntArray]:
    """Keep the face-connected component with the most faces, vertices re-indexed.

    Parameters
    ----------
    vertices, faces : (n, 3) float64, (m, 3) int64
        A mesh (see the module docstring); faces sharing a vertex are connected.

    Returns
    -------
    vertices, faces : (n', 3) float64, (m', 3) int64
        The component, only the vertices it uses.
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
    Triangles touching a plinth vertex (``mesh.plinth``: the base-level strips joining several
    measured pieces) are structure, not terrain, and do not count.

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
    n = mesh.face_normals  # 2·area·n
    top = n[:, 2] > 0
    if mesh.plinth is not None:
        top &= ~mesh.plinth[mesh.faces].any(axis=1)
    faces = mesh.faces[top]
    n = n[top]
    # np.linalg.norm(n, axis=1) adds a row's squares in order: the same bits, ~3× faster by column.
    area = 0.5 * np.sqrt(n[:, 0] * n[:, 0] + n[:, 1] * n[:, 1] + n[:, 2] * n[:, 2])
    total = float(area.sum())
    if total <= 0:
        return 0.0
    # The mean of the three flags, as .mean(axis=1) gives it (an exact count over 3).
    observed = mesh.observed
    count = observed[faces[:, 0]].astype(np.float64) + observed[faces[:, 1]] + observed[faces[:, 2]]
    inferred = 1.0 - count / 3.0
    return float((area * inferred).sum() / total)
