"""The ``voxel`` printable route, the study's: repair, voxelise, fill, marching cubes, largest component.

Owns the route (:func:`voxel_route`) and its steps: pymeshlab clean-up, a vectorised surface
voxeliser at longest side / ``voxel_resolution`` (in place of trimesh's subdivision one),
dilate-fill-erode, skimage's marching cubes, and the observed flags carried over from the
nearest source vertex.  The voxel route makes no base (the study's shell).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from services.worker.pipeline.geometry.mesh import largest_component, signed_volume
from services.worker.pipeline.geometry.raster import expand_counts
from services.worker.pipeline.geometry.transform import affine, apply_transform
from services.worker.pipeline.geometry.verdict import check_printable
from services.worker.pipeline.params import PrintParams
from services.worker.pipeline.printable.frame import Surface
from services.worker.pipeline.printable.verdict import PrintableResult
from services.worker.pipeline.types import BoolArray, FloatArray, IntArray, Mesh
from shared.errors import DegenerateGeometryError

__all__ = ["voxel_route", "voxelize_surface"]


def voxel_route(
    surface: Surface, params: PrintParams, size: float, exaggeration: float, resolution: int
) -> PrintableResult:
    """Build the study's voxel shell of a surface.

    Parameters
    ----------
    surface, params, size, exaggeration
        As :func:`~services.worker.pipeline.printable.solid.solid_route` (the voxel route makes no base).
    resolution : int
        Voxels along the longest side of the (exaggerated) ground-frame bbox.

    Returns
    -------
    PrintableResult
        The largest marching-cubes component, base at z = 0; the report adds
        ``voxel_resolution``, ``voxel_grid`` and ``pitch_mm`` to the verdict.
    """
    vertices, faces, observed, frame = surface.vertices, surface.faces, surface.observed, surface.frame
    rep_vertices, rep_faces = _repair(vertices, faces)
    stretch = affine(np.diag([1.0, 1.0, exaggeration]), np.zeros(3)) @ frame
    ground = apply_transform(stretch, rep_vertices)
    pitch = float(np.ptp(ground, axis=0).max()) / resolution
    if not pitch > 0:
        raise DegenerateGeometryError("surface has zero extent", extent=np.ptp(ground, axis=0).tolist())
    grid, origin = voxelize_surface(ground, rep_faces, pitch, params)
    solid = _fill_solid(grid, params.voxel_dilation, params.voxel_erode_filled)
    mc_vertices, mc_faces = _marching_cubes(solid, pitch, origin)
    mc_vertices, mc_faces = largest_component(mc_vertices, mc_faces)
    lo = mc_vertices.min(axis=0)
    scale = size / float((mc_vertices.max(axis=0) - lo)[:2].max())
    transform = affine(np.eye(3) * scale, -lo * scale) @ stretch
    out_vertices = (mc_vertices - lo) * scale
    out_observed = _nearest_flags(apply_transform(transform, vertices), observed, out_vertices)
    out = Mesh(out_vertices, mc_faces, out_observed, meta={"units": "mm", "route": "voxel"})
    report = check_printable(out_vertices, mc_faces, confirm=True)  # marching cubes: ask manifold3d too
    report.update(
        route="voxel",
        voxel_resolution=resolution,
        voxel_grid=[int(s) for s in grid.shape],
        pitch_mm=pitch * scale,
        base_thickness_mm=None,
        vertical_exaggeration=exaggeration,
    )
    return PrintableResult(out, report, transform)


def _repair(vertices: FloatArray, faces: IntArray) -> tuple[FloatArray, IntArray]:
    """Run the study's clean-up with pymeshlab: duplicates, null faces, non-manifold, unreferenced."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=vertices, face_matrix=faces.astype(np.int32)))
    ms.meshing_remove_duplicate_vertices()
    ms.meshing_remove_duplicate_faces()
    ms.meshing_remove_null_faces()
    ms.meshing_repair_non_manifold_edges()
    ms.meshing_repair_non_manifold_vertices()
    ms.meshing_remove_unreferenced_vertices()
    cur = ms.current_mesh()
    out_faces = np.asarray(cur.face_matrix(), dtype=np.int64)
    if out_faces.size == 0:
        raise DegenerateGeometryError("no faces survived mesh repair", faces=int(faces.shape[0]))
    return np.asarray(cur.vertex_matrix(), dtype=np.float64), out_faces


def voxelize_surface(
    vertices: FloatArray, faces: IntArray, pitch: float, params: PrintParams
) -> tuple[BoolArray, FloatArray]:
    """Mark every voxel a triangle passes through (dense barycentric samples, vectorised).

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64
    pitch : float
        Voxel edge, same unit as ``vertices``.
    params : PrintParams
        ``voxel_sample_spacing`` (in voxels) and ``voxel_dilation`` (sets the empty margin).

    Returns
    -------
    grid : (X, Y, Z) bool
        Surface voxels, with an empty margin of ``voxel_dilation + 1`` voxels on every side.
    origin : (3,) float64
        Position of voxel (0, 0, 0)'s lower corner.
    """
    margin = params.voxel_dilation + 1
    lo = vertices.min(axis=0)
    origin = lo - margin * pitch
    shape = tuple(int(s) for s in np.floor(np.ptp(vertices, axis=0) / pitch).astype(np.int64) + 1 + 2 * margin)
    grid = np.zeros(shape, dtype=bool)
    # Voxel units in float32: coordinates stay below ~10³, far inside float32's precision.
    tri = ((vertices[faces] - origin) / pitch).astype(np.float32)  # (m, 3, 3)
    corner, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    longest = np.max(np.linalg.norm(np.stack([e1, e2, e2 - e1], axis=1), axis=2), axis=1)
    # Triangular lattice of (n+1)(n+2)/2 barycentric points per triangle, spaced ≤ spacing.
    steps = np.maximum(np.ceil(longest / params.voxel_sample_spacing), 1).astype(np.int64)
    for owner, local in expand_counts((steps + 1) * (steps + 2) // 2):
        # local = row (row + 1) / 2 + col with 0 ≤ col ≤ row ≤ n (inverse triangular number).
        row = np.floor((np.sqrt(8.0 * local + 1.0) - 1.0) / 2.0).astype(np.int64)
        row += (row + 1) * (row + 2) // 2 <= local  # guard the float sqrt at exact squares
        col = local - row * (row + 1) // 2
        inv_n = (1.0 / steps[owner]).astype(np.float32)
        points = corner[owner] + ((row - col) * inv_n)[:, None] * e1[owner] + (col * inv_n)[:, None] * e2[owner]
        # Points lie in [margin, shape - margin) voxel units, so truncation is floor and in range.
        ijk = points.astype(np.intp)
        grid[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
    return grid, origin


def _fill_solid(grid: BoolArray, dilation: int, erode: bool) -> BoolArray:
    """Dilate (close diagonal gaps), fill enclosed cavities, erode back around the cavities.

    Erosion only where a cavity was filled: a closed shell then keeps its true volume (the
    closing contains the surface voxels), while an open sheet keeps the dilated thickness,
    which stays free of the pin-holes a one-voxel digital sheet has under marching cubes.
    """
    if dilation <= 0:
        return np.asarray(ndimage.binary_fill_holes(grid), dtype=bool)
    # k rounds of 26-neighbour dilation = one (2k+1)³ cube max filter, separable and O(N).
    shell = ndimage.maximum_filter(grid, size=2 * dilation + 1, mode="constant", cval=False)
    solid = ndimage.binary_fill_holes(shell)
    cavity = solid & ~shell
    if erode and cavity.any():
        # The dilated shell is at most 2·dilation + 2 voxels thick around its surface voxels.
        closed = ndimage.maximum_filter(cavity, size=2 * (2 * dilation + 2) + 1, mode="constant", cval=False)
        eroded = ndimage.minimum_filter(solid, size=2 * dilation + 1, mode="constant", cval=False) | grid
        solid = np.where(closed, eroded, solid)
    return np.asarray(solid, dtype=bool)


def _marching_cubes(solid: BoolArray, pitch: float, origin: FloatArray) -> tuple[FloatArray, IntArray]:
    from skimage import measure

    if not solid.any():
        raise DegenerateGeometryError("voxel grid is empty", grid=solid.shape)
    # Pad so the iso-surface closes at the border; voxel centres sit at origin + (k + 0.5)·pitch.
    volume = np.pad(solid, 1).astype(np.float32)
    verts, faces, _, _ = measure.marching_cubes(  # type: ignore[no-untyped-call]
        volume, level=0.5, spacing=(pitch, pitch, pitch)
    )
    verts = verts.astype(np.float64) + origin + (0.5 - 1.0) * pitch
    faces = faces.astype(np.int64)
    # skimage orients faces toward the low side (outside = 0) differently by version: fix by volume.
    if signed_volume(verts, faces) < 0:
        faces = faces[:, ::-1]
    return verts, np.ascontiguousarray(faces)


def _nearest_flags(src_points: FloatArray, src_flags: BoolArray, query: FloatArray) -> BoolArray:
    # An unbalanced, non-compact tree builds several times faster; queries barely differ.
    _, nearest = cKDTree(src_points, balanced_tree=False, compact_nodes=False).query(query, k=1)
    flags: BoolArray = np.asarray(src_flags, dtype=bool)[nearest]
    return flags
