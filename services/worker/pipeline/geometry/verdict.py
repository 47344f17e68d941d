"""The verdict on a triangle mesh as a print: closed, consistently wound, a valid manifold, positive volume.

:func:`check_printable` is shared by the printable stage (both routes end in it) and the
printability metrics (which re-check a mesh whose report lacks a key), so it lives in this
leaf rather than in either.  Closedness, winding, the Euler number and the face components come
from one sort of the mesh's edges (:func:`~services.worker.pipeline.geometry.mesh.edge_report`, trimesh's
definitions); so does the manifold status, by manifold3d's own tests (finite vertices, indices in
range, every halfedge paired), which costs a few milliseconds where building the manifold3d
object costs ~0.1 s per 170k faces.  A route whose mesh is not closed by construction (the voxel
route's marching cubes) asks manifold3d itself as well (``confirm=True``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from services.worker.pipeline.checks import check_shape
from services.worker.pipeline.geometry.mesh import edge_report, signed_volume
from services.worker.pipeline.types import FloatArray, IntArray

__all__ = ["check_printable", "manifold_status"]


def check_printable(vertices: FloatArray, faces: IntArray, *, confirm: bool = False) -> dict[str, Any]:
    """Judge a mesh as a print: closed, consistently wound, a valid manifold, positive volume.

    Parameters
    ----------
    vertices : (n, 3) float64, millimetres
    faces : (m, 3) int64
    confirm : bool
        Also build the mesh in manifold3d and take the worse of its status and ours (they agree
        on every mesh the tests build; the library is the independent word on a mesh that no
        construction guarantees).

    Returns
    -------
    report : dict
        ``watertight`` (every edge shared by two faces, trimesh's ``is_watertight``, *and*
        a valid manifold by manifold3d's tests),
        ``edges_closed`` (every edge shared by exactly two faces), ``manifold_status``
        (manifold3d's error name), ``winding_consistent``,
        ``volume_mm3`` (signed; positive when faces point outward), ``bbox_mm`` [x, y, z],
        ``components`` (face-connected), ``lcc`` (faces in the largest component / all),
        ``euler_number`` (V − E + F), ``vertices``, ``faces``.
    """
    check_shape(vertices, ("n", 3), "vertices")
    check_shape(faces, ("m", 3), "faces")
    in_range = _in_range(faces, vertices.shape[0])
    edges = edge_report(faces, vertices.shape[0], components=True) if in_range else None
    status = _status(vertices, faces, edges)
    if confirm and status == "NoError":
        status = _manifold3d_status(vertices, faces)
    components, lcc = (edges.components, edges.lcc) if edges is not None else (0, 0.0)
    closed = edges is not None and edges.closed
    return {
        "watertight": closed and status == "NoError",
        "edges_closed": closed,
        "manifold_status": status,
        "winding_consistent": edges is not None and edges.winding_consistent,
        "volume_mm3": signed_volume(vertices, faces) if edges is not None else 0.0,
        "bbox_mm": [float(np.ptp(vertices[:, k])) for k in range(3)],  # by column: ~8× np.ptp(axis=0)'s speed
        "components": components,
        "lcc": lcc,
        "euler_number": 0 if edges is None else edges.euler_number,
        "vertices": int(vertices.shape[0]),
        "faces": int(faces.shape[0]),
    }


def manifold_status(vertices: FloatArray, faces: IntArray) -> str:
    """manifold3d's status name for a mesh, by its tests, without building the manifold.

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64

    Returns
    -------
    str
        ``NonFiniteVertex`` (any vertex, referenced or not), else ``VertexOutOfBounds`` (an
        index outside ``0 .. n − 1``), else ``NotManifold`` (an edge between two distinct
        vertices run more often one way than the other), else ``NoError``.
    """
    check_shape(vertices, ("n", 3), "vertices")
    check_shape(faces, ("m", 3), "faces")
    edges = edge_report(faces, vertices.shape[0]) if _in_range(faces, vertices.shape[0]) else None
    return _status(vertices, faces, edges)


def _in_range(faces: IntArray, n_vertices: int) -> bool:
    return faces.size == 0 or (int(faces.min()) >= 0 and int(faces.max()) < n_vertices)


def _status(vertices: FloatArray, faces: IntArray, edges: Any) -> str:
    # manifold3d's order: finiteness first, then index range, then halfedge pairing.
    if not np.isfinite(vertices).all():
        return "NonFiniteVertex"
    if edges is None:
        return "VertexOutOfBounds"
    return "NoError" if edges.halfedges_paired else "NotManifold"


def _manifold3d_status(vertices: FloatArray, faces: IntArray) -> str:
    import manifold3d

    mesh = manifold3d.Mesh64(
        vert_properties=np.ascontiguousarray(vertices, dtype=np.float64),
        tri_verts=np.ascontiguousarray(faces, dtype=np.uint64),
    )
    return str(manifold3d.Manifold(mesh).status().name)
