"""Completion fidelity and mesh topology (the study's appendix protocol, vectorised).

Fidelity compares ``samples`` area-weighted points on a mesh with a reference cloud: the two
one-way mean nearest-neighbour distances (summed into a Chamfer distance normalised by the
reference bbox diagonal), coverage (reference points with a mesh sample within τ) and novelty
(mesh samples farther than τ from every reference point), τ = ``tau_fraction`` × diagonal.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from services.worker.pipeline.checks import check_shape
from services.worker.pipeline.geometry.mesh import component_summary, face_areas
from services.worker.pipeline.types import FloatArray, IntArray
from shared.errors import DegenerateGeometryError

__all__ = ["completion_metrics", "sample_mesh", "topology_metrics"]


def sample_mesh(vertices: FloatArray, faces: IntArray, n: int, seed: int) -> FloatArray:
    """Draw points uniformly by area on a triangle mesh.

    Parameters
    ----------
    vertices : (V, 3) float64
    faces : (F, 3) int64
    n : int
        Number of samples.
    seed : int
        Seed of the generator: the same mesh and seed give the same samples.

    Returns
    -------
    samples : (n, 3) float64
        Same unit as ``vertices``.

    Raises
    ------
    DegenerateGeometryError
        The mesh has no faces or zero area.
    """
    check_shape(vertices, ("V", 3), "vertices")
    if faces.size == 0:
        raise DegenerateGeometryError("mesh has no faces to sample", n_vertices=int(vertices.shape[0]))
    check_shape(faces, ("F", 3), "faces")
    area = face_areas(vertices, faces)
    total = float(area.sum())
    if not total > 0:
        raise DegenerateGeometryError("mesh has zero area", n_faces=int(faces.shape[0]))
    rng = np.random.default_rng(seed)
    chosen = rng.choice(faces.shape[0], size=n, p=area / total)
    r1, r2 = rng.random(n), rng.random(n)
    # Reflecting (r1, r2) into the lower triangle keeps the barycentric draw uniform.
    flip = r1 + r2 > 1.0
    r1[flip], r2[flip] = 1.0 - r1[flip], 1.0 - r2[flip]
    t = vertices[faces[chosen]]
    return t[:, 0] + r1[:, None] * (t[:, 1] - t[:, 0]) + r2[:, None] * (t[:, 2] - t[:, 0])


def completion_metrics(
    mesh_vertices: FloatArray,
    mesh_faces: IntArray,
    reference_points: FloatArray,
    *,
    samples: int = 5000,
    tau_fraction: float = 0.01,
    seed: int = 0,
) -> dict[str, Any]:
    """Score a mesh against a reference cloud with the study's protocol.

    Parameters
    ----------
    mesh_vertices : (V, 3) float64, metres
    mesh_faces : (F, 3) int64
    reference_points : (R, 3) float64, metres
        The visible cloud, or points sampled on a true surface.
    samples : int
        Area-weighted samples drawn on the mesh (the study: 5 000).
    tau_fraction : float
        τ as a fraction of the reference bbox diagonal (the study: 0.01).
    seed : int
        Sampling seed.

    Returns
    -------
    metrics : dict
        ``chamfer`` (dimensionless, sum of both one-way mean distances / diagonal),
        ``accuracy`` and ``completeness`` (the two one-way means, same normalisation),
        ``coverage`` and ``novelty`` (fractions in [0, 1]), ``tau`` (metres) and
        ``diagonal`` (metres).
    """
    check_shape(reference_points, ("R", 3), "reference_points")
    diagonal = float(np.linalg.norm(reference_points.max(axis=0) - reference_points.min(axis=0)))
    if not diagonal > 0:
        raise DegenerateGeometryError("reference cloud has zero extent", n_points=int(reference_points.shape[0]))
    tau = tau_fraction * diagonal
    mesh_samples = sample_mesh(mesh_vertices, mesh_faces, samples, seed)
    to_reference, _ = cKDTree(reference_points).query(mesh_samples)  # accuracy side
    to_mesh, _ = cKDTree(mesh_samples).query(reference_points)  # completeness side
    accuracy = float(to_reference.mean()) / diagonal
    completeness = float(to_mesh.mean()) / diagonal
    return {
        "chamfer": accuracy + completeness,
        "accuracy": accuracy,
        "completeness": completeness,
        "coverage": float((to_mesh <= tau).mean()),
        "novelty": float((to_reference > tau).mean()),
        "tau": tau,
        "diagonal": diagonal,
    }


def topology_metrics(vertices: FloatArray, faces: IntArray, *, one_piece: bool = False) -> dict[str, Any]:
    """Count vertices, faces and edge-connected components (the study's CC and LCC).

    Two faces are in one component when a chain of faces each sharing an *edge* with the next
    joins them (Open3D's ``cluster_connected_triangles``, trimesh's face adjacency): an alpha
    shape's triangles touching only at a corner are separate pieces, as the study counted them.

    Parameters
    ----------
    vertices : (V, 3) float64
    faces : (F, 3) int64
    one_piece : bool
        The caller built the faces as one edge-connected piece (the terrain completion keeps
        only its largest): then they are not labelled again (1 component, LCC 1).

    Returns
    -------
    metrics : dict
        ``vertices``, ``faces``, ``components`` (ints, edge-connected) and ``lcc`` (faces in
        the largest component / all faces; 0 for an empty mesh).
    """
    if vertices.size:
        check_shape(vertices, ("V", 3), "vertices")
    if one_piece and faces.shape[0]:
        components, lcc = 1, 1.0
    else:
        components, lcc = component_summary(faces, vertices.shape[0], shared="edge")
    return {
        "vertices": int(vertices.shape[0]),
        "faces": int(faces.shape[0]),
        "components": components,
        "lcc": lcc,
    }
