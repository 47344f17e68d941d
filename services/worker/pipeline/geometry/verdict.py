"""The verdict on a triangle mesh as a print: closed, consistently wound, a valid manifold, positive volume.

:func:`check_printable` is shared by the printable stage (both routes end in it) and the
printability metrics (which re-check a mesh whose report lacks a key), so it lives in this
leaf rather than in either.  Closedness, winding and the Euler number come from the mesh's
edges (:func:`~services.worker.pipeline.geometry.mesh.edge_topology`, trimesh's definitions);
manifold3d, imported on first use, judges the manifold.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from services.worker.pipeline.checks import check_shape
from services.worker.pipeline.geometry.mesh import component_summary, edge_topology, signed_volume
from services.worker.pipeline.types import FloatArray, IntArray

__all__ = ["check_printable"]


def check_printable(vertices: FloatArray, faces: IntArray) -> dict[str, Any]:
    """Judge a mesh as a print: closed, consistently wound, a valid manifold, positive volume.

    Parameters
    ----------
    vertices : (n, 3) float64, millimetres
    faces : (m, 3) int64

    Returns
    -------
    report : dict
        ``watertight`` (every edge shared by two faces, trimesh's ``is_watertight``, *and*
        manifold3d builds a valid manifold),
        ``edges_closed`` (every edge shared by exactly two faces), ``manifold_status``
        (manifold3d's error name), ``winding_consistent``,
        ``volume_mm3`` (signed; positive when faces point outward), ``bbox_mm`` [x, y, z],
        ``components`` (face-connected), ``lcc`` (faces in the largest component / all),
        ``euler_number`` (V − E + F), ``vertices``, ``faces``.
    """
    import manifold3d

    check_shape(vertices, ("n", 3), "vertices")
    check_shape(faces, ("m", 3), "faces")
    status = manifold3d.Manifold(
        manifold3d.Mesh64(
            vert_properties=np.ascontiguousarray(vertices, dtype=np.float64),
            tri_verts=np.ascontiguousarray(faces, dtype=np.uint64),
        )
    ).status()
    edges_closed, winding_consistent, euler_number = edge_topology(faces, vertices.shape[0])
    components, lcc = component_summary(faces, vertices.shape[0])
    return {
        "watertight": edges_closed and status == manifold3d.Error.NoError,
        "edges_closed": edges_closed,
        "manifold_status": status.name,
        "winding_consistent": winding_consistent,
        "volume_mm3": signed_volume(vertices, faces),
        "bbox_mm": np.ptp(vertices, axis=0).tolist(),
        "components": components,
        "lcc": lcc,
        "euler_number": euler_number,
        "vertices": int(vertices.shape[0]),
        "faces": int(faces.shape[0]),
    }
