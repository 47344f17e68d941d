"""Plain containers that cross stage boundaries (numpy only, no library objects)."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
import numpy.typing as npt

from services.worker.pipeline.checks import check_shape

FloatArray = npt.NDArray[np.float64]
Float32Array = npt.NDArray[np.float32]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh with a per-vertex observed/inferred flag.

    Attributes
    ----------
    vertices : (n, 3) float64
        Vertex positions; metres in the camera frame (x right, y up, z forward) for completion
        meshes, millimetres in the print frame (z up, base at z = 0) for printable meshes.
    faces : (m, 3) int64
        Vertex indices, counter-clockwise seen from outside / from the camera.
    observed : (n,) bool
        True where the vertex lies within τ of a visible (measured) point; False = inferred.
    meta : dict
        Free-form facts (units, route, source path).
    sigma : (n,) float64 or None
        One-sigma height uncertainty per vertex, in the mesh's length unit (print millimetres
        for printable meshes, vertical exaggeration included); NaN where there is no estimate
        (walls, base).  None when the mesh carries none (single-pair completion meshes).
    plinth : (n,) bool or None
        Printable meshes of several measured pieces: the top vertices of the plinth joining
        them (structure at base level, neither observed nor inferred terrain).  None: no plinth.
    """

    vertices: FloatArray
    faces: IntArray
    observed: BoolArray
    meta: dict[str, Any] = field(default_factory=dict)
    sigma: FloatArray | None = None
    plinth: BoolArray | None = None

    def __post_init__(self) -> None:
        check_shape(self.vertices, ("N", 3), "vertices")
        if self.faces.size:
            check_shape(self.faces, ("M", 3), "faces")
        check_shape(self.observed, (self.vertices.shape[0],), "observed")
        if self.sigma is not None:
            check_shape(self.sigma, (self.vertices.shape[0],), "sigma")
        if self.plinth is not None:
            check_shape(self.plinth, (self.vertices.shape[0],), "plinth")

    @property
    def n_vertices(self) -> int:
        """Number of vertices."""
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        """Number of faces."""
        return int(self.faces.shape[0]) if self.faces.size else 0

    @property
    def inferred_fraction(self) -> float:
        """Fraction of vertices flagged inferred (0 when the mesh is empty)."""
        return float(1.0 - self.observed.mean()) if self.observed.size else 0.0

    @cached_property
    def face_normals(self) -> FloatArray:
        """Area-weighted normal of each face, (m, 3) float64, computed once per mesh.

        :func:`~services.worker.pipeline.geometry.mesh.triangle_normals` of the faces: the STL
        writer, the printability metrics and the preview all need them for the printable solid,
        and a mesh is not modified once built.  Read-only: callers that normalise make a copy.
        """
        from services.worker.pipeline.geometry.mesh import corner_normals, face_corners

        normals = corner_normals(*face_corners(self.vertices, self.faces))
        normals.flags.writeable = False
        return normals
