"""Stage 5: turn a completed terrain mesh into a watertight solid in print millimetres.

Two routes share one ground frame and one verdict:

* ``solid`` (the default) resamples the surface into a regular height grid over the ground plane
  and closes it with four walls and a flat base, built directly by index arithmetic, so the result
  is a single manifold by construction.
* ``voxel`` is the study's route (repair, voxelise at longest side / 220, fill, marching cubes,
  largest component), with a vectorised rasteriser in place of trimesh's subdivision voxeliser.

The print frame is x = right and y = forward as seen from the rover, z = up, base at z = 0,
millimetres.  The study's camera frame (x right, y up, z forward) is left-handed, so the
camera → print transform is a rotation composed with a reflection (``det < 0``): the print is the
terrain with its true handedness.

Both routes end in :func:`check_printable` (trimesh *and* manifold3d) and raise
:class:`~shared.errors.NotPrintableError` rather than return a broken print.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse.linalg import spsolve
from scipy.spatial import cKDTree

from services.worker.pipeline.checks import check_shape
from services.worker.pipeline.geometry.mesh import largest_component, signed_volume, triangle_areas
from services.worker.pipeline.geometry.raster import expand_counts, rasterize_top
from services.worker.pipeline.geometry.transform import affine, apply_transform
from services.worker.pipeline.geometry.verdict import check_printable
from services.worker.pipeline.params import PrintParams
from services.worker.pipeline.types import BoolArray, FloatArray, IntArray, Mesh
from shared.errors import DegenerateGeometryError, InputError, NotPrintableError
from shared.schemas import PrintMode

__all__ = [
    "PrintableResult",
    "apply_transform",
    "check_printable",
    "ground_frame",
    "heightfield_solid",
    "largest_component",
    "make_printable",
    "rasterize_top",
    "voxelize_surface",
]


@dataclass(frozen=True)
class PrintableResult:
    """A printable solid and how it was made.

    Attributes
    ----------
    mesh : Mesh
        Watertight solid in millimetres, print frame (z up, base at z = 0); ``observed`` carried
        over from the nearest source vertex (walls and base are structure: ``False``).
    report : dict
        :func:`check_printable` verdict plus route details (grid, pitch, filled fraction, timings).
    transform : (4, 4) float64
        Affine map from camera-frame metres to print millimetres (homogeneous, column vectors).
    """

    mesh: Mesh
    report: dict[str, Any] = field(default_factory=dict)
    transform: FloatArray = field(default_factory=lambda: np.eye(4))


def make_printable(
    mesh: Mesh,
    mode: PrintMode | str,
    params: PrintParams,
    *,
    up: FloatArray | None = None,
    print_size_mm: float | None = None,
    base_thickness_mm: float | None = None,
    vertical_exaggeration: float | None = None,
    voxel_resolution: int | None = None,
) -> PrintableResult:
    """Build a watertight, positive-volume print from a completion mesh.

    Parameters
    ----------
    mesh : Mesh
        Completion mesh in camera-frame metres (x right, y up, z forward; camera at the origin).
        May be an open sheet, have holes, or be many fragments.
    mode : PrintMode
        ``solid`` (height grid + walls + flat base) or ``voxel`` (the study's route).
    params : PrintParams
        Knobs; the keyword overrides below (a user's job options) take precedence.
    up : (3,) float64, optional
        Up direction in camera coordinates (e.g. the rover frame's −z from a camera model).
        Estimated by a robust plane fit when omitted.
    print_size_mm : float, optional
        Longest horizontal side of the print, mm.
    base_thickness_mm : float, optional
        Solid route: base thickness below the lowest surface point, mm.  The voxel route makes
        no base (the study's shell), and records ``base_thickness_mm: None`` in the report.
    vertical_exaggeration : float, optional
        Factor applied to heights.
    voxel_resolution : int, optional
        Voxel route: cells along the longest bbox side.

    Returns
    -------
    PrintableResult

    Raises
    ------
    DegenerateGeometryError
        No faces, non-finite vertices, or no horizontal extent.
    InputError
        A non-positive size, thickness, exaggeration or resolution, or an ``up`` pointing away
        from the camera.
    NotPrintableError
        The built solid failed the watertight / volume check.
    """
    try:
        mode = PrintMode(mode)
    except ValueError:
        raise InputError(
            f"unknown print mode {mode!r}; expected one of {[m.value for m in PrintMode]}", mode=str(mode)
        ) from None
    size = _positive("print_size_mm", params.print_size_mm if print_size_mm is None else print_size_mm)
    base = _positive("base_thickness_mm", params.base_thickness_mm if base_thickness_mm is None else base_thickness_mm)
    exaggeration = _positive(
        "vertical_exaggeration",
        params.vertical_exaggeration if vertical_exaggeration is None else vertical_exaggeration,
    )
    resolution = params.voxel_resolution if voxel_resolution is None else int(voxel_resolution)
    if resolution < 8:
        raise InputError(f"voxel_resolution must be at least 8, got {resolution}", voxel_resolution=resolution)
    vertices, faces = _checked_surface(mesh)
    surface = _Surface(vertices, faces, mesh.observed, ground_frame(vertices, faces, params, up=up))
    if mode is PrintMode.solid:
        result = _solid_route(surface, params, size, base, exaggeration)
    else:
        result = _voxel_route(surface, params, size, exaggeration, resolution)
    report = result.report
    if not report["watertight"] or report["volume_mm3"] <= 0:
        raise NotPrintableError(
            f"{mode.value} route produced a solid that is not printable "
            f"(watertight={report['watertight']}, volume={report['volume_mm3']:.3g} mm³)",
            route=mode.value,
            report=report,
        )
    return result


# --------------------------------------------------------------------------------------------
# ground frame


def ground_frame(
    vertices: FloatArray, faces: IntArray, params: PrintParams, *, up: FloatArray | None = None
) -> FloatArray:
    """Camera-metres → ground-metres transform: x right, y forward (away from the rover), z up.

    The up axis is ``up`` when given, otherwise the normal of a robust plane fit (area-weighted
    face centroids, Cauchy-reweighted PCA) oriented toward the camera at the origin.  Forward is
    the camera's optical axis projected onto the ground plane (the image's up direction when the
    camera looks straight down), so the print is "seen from the rover".

    Parameters
    ----------
    vertices : (n, 3) float64, metres, camera frame
    faces : (m, 3) int64
    params : PrintParams
    up : (3,) float64, optional

    Returns
    -------
    transform : (4, 4) float64
        Homogeneous map; origin at the plane's robust centroid.  ``det < 0`` (the camera frame is
        left-handed).
    """
    tri = vertices[faces]  # (m, 3, 3)
    centroids = tri.mean(axis=1)
    areas = triangle_areas(tri)
    if not np.isfinite(areas).all() or areas.sum() <= 0:
        raise DegenerateGeometryError("mesh has zero surface area", faces=int(faces.shape[0]))
    centre, normal = _robust_plane(centroids, areas, params)
    if up is None:
        # The camera looks down at terrain, so the camera is on the up side of the ground.
        up_axis = normal if np.dot(normal, -centre) >= 0 else -normal
    else:
        check_shape(np.asarray(up), (3,), "up")
        up_axis = np.asarray(up, dtype=np.float64)
        norm = float(np.linalg.norm(up_axis))
        if not np.isfinite(norm) or norm == 0:
            raise InputError("up must be a finite non-zero vector", up=up_axis.tolist())
        up_axis = up_axis / norm
        # A mast camera may sit below the terrain's centroid (a hillside ahead), but it always sees
        # some ground beneath it: if nearly all of the surface lies above the camera, up is flipped.
        heights = centroids @ up_axis  # (m,) height above the camera, metres
        if np.percentile(heights, 2.0) > 0.0:
            raise InputError(
                "up points away from the camera (the camera would be below all of the terrain); pass "
                "the direction toward the sky",
                up=up_axis.tolist(),
            )
    # The optical axis, or, looking (almost) straight down, the image's up direction (the far
    # side).  The probes are orthogonal, so when one is near-parallel to up the other is not.
    forward = _tangent(np.array([0.0, 0.0, 1.0]), up_axis)
    if np.linalg.norm(forward) < 0.1:
        forward = _tangent(np.array([0.0, 1.0, 0.0]), up_axis)
    forward = forward / np.linalg.norm(forward)
    right = np.cross(up_axis, forward)  # = camera +x in the study's left-handed camera frame
    rotation = np.vstack([right, forward, up_axis])
    return affine(rotation, -rotation @ centre)


def _robust_plane(points: FloatArray, weights: FloatArray, params: PrintParams) -> tuple[FloatArray, FloatArray]:
    w = weights / weights.sum()
    centre = w @ points
    normal = np.array([0.0, 1.0, 0.0])
    for _ in range(params.ground_iterations):
        centre = (w @ points) / w.sum()
        d = points - centre
        cov = (d * w[:, None]).T @ d
        _, vecs = np.linalg.eigh(cov)
        normal = vecs[:, 0]
        residual = np.abs(d @ normal)
        sigma = 1.4826 * float(np.median(residual))
        if sigma <= 0:
            break
        w = weights / (1.0 + (residual / (params.ground_cauchy_scale * sigma)) ** 2)
    spread = np.linalg.eigvalsh(((points - centre) * (weights / weights.sum())[:, None]).T @ (points - centre))
    if spread[1] <= 1e-12 * max(spread[2], 1e-300):
        raise DegenerateGeometryError("surface is a line or a point: no ground plane", eigenvalues=spread.tolist())
    return centre, normal


def _tangent(vector: FloatArray, normal: FloatArray) -> FloatArray:
    return vector - float(np.dot(vector, normal)) * normal


# --------------------------------------------------------------------------------------------
# solid route


@dataclass(frozen=True)
class _Surface:
    """The checked input surface and its ground frame, handed to either route."""

    vertices: FloatArray  # (n, 3) camera metres
    faces: IntArray  # (m, 3)
    observed: BoolArray  # (n,)
    frame: FloatArray  # (4, 4) camera metres → ground metres


def _solid_route(
    surface: _Surface, params: PrintParams, size: float, base: float, exaggeration: float
) -> PrintableResult:
    vertices, faces, observed, frame = surface.vertices, surface.faces, surface.observed, surface.frame
    ground = apply_transform(frame, vertices)
    lo, hi = ground[:, :2].min(axis=0), ground[:, :2].max(axis=0)
    lo, hi = _trim_footprint(ground, faces, lo, hi, params)
    extent = hi - lo
    cell = float(extent.max()) / params.solid_grid_cells
    shape = (int(round(extent[1] / cell)) + 1, int(round(extent[0] / cell)) + 1)  # (ny, nx)
    if min(shape) < 2:
        raise DegenerateGeometryError(
            "terrain footprint is too narrow for a height grid", extent_m=extent.tolist(), grid=shape
        )
    heights, under, weights = rasterize_top(ground, faces, lo, cell, shape)
    covered = under >= 0
    filled = _harmonic_fill(heights, covered)
    scale = size / (cell * (max(shape) - 1))
    h_min = float(filled.min())
    top_mm = (filled - h_min) * scale * exaggeration + base
    sol_vertices, sol_faces = heightfield_solid(top_mm, cell * scale)

    transform = affine(np.diag([scale, scale, scale * exaggeration]), np.array([-lo[0] * scale, -lo[1] * scale, 0.0]))
    transform[2, 3] = base - h_min * scale * exaggeration
    transform = transform @ frame
    # Each covered node takes the flag of the nearest corner of the triangle above it (the
    # largest barycentric weight); filled nodes have no surface and are inferred.
    sol_observed = np.zeros(sol_vertices.shape[0], dtype=bool)
    corner = np.argmax(weights[covered], axis=1)
    top_observed = np.zeros(shape, dtype=bool)
    top_observed[covered] = observed[faces[under[covered], corner]]
    sol_observed[: covered.size] = top_observed.ravel()
    out = Mesh(sol_vertices, sol_faces, sol_observed, meta={"units": "mm", "route": "solid"})
    report = check_printable(sol_vertices, sol_faces)
    report.update(
        route="solid",
        grid_shape=[int(s) for s in shape],
        cell_mm=cell * scale,
        filled_fraction=float(1.0 - covered.mean()),
        base_thickness_mm=base,
        vertical_exaggeration=exaggeration,
        footprint_m=extent.tolist(),
    )
    return PrintableResult(out, report, transform)


def _trim_footprint(
    ground: FloatArray, faces: IntArray, lo: FloatArray, hi: FloatArray, params: PrintParams
) -> tuple[FloatArray, FloatArray]:
    """Shrink the footprint rectangle while an edge row/column is mostly empty.

    Strays and wedge tips would otherwise stretch the print over invented terrain.
    """
    extent = hi - lo
    if extent.min() <= 0:
        raise DegenerateGeometryError("surface has no horizontal extent", extent_m=extent.tolist())
    cell = float(extent.max()) / params.solid_grid_cells
    shape = (int(round(extent[1] / cell)) + 1, int(round(extent[0] / cell)) + 1)
    covered = np.isfinite(rasterize_top(ground, faces, lo, cell, shape)[0])
    if not covered.any():
        raise DegenerateGeometryError("surface covers no cell of its footprint grid", grid=shape)
    r0, r1, c0, c1 = 0, shape[0], 0, shape[1]
    # Each step drops one row or column; at most ny + nx cheap steps.
    while r1 - r0 > 2 and c1 - c0 > 2:
        edges = (
            covered[r0, c0:c1].mean(),
            covered[r1 - 1, c0:c1].mean(),
            covered[r0:r1, c0].mean(),
            covered[r0:r1, c1 - 1].mean(),
        )
        worst = int(np.argmin(edges))
        if edges[worst] >= params.solid_edge_coverage:
            break
        if worst == 0:
            r0 += 1
        elif worst == 1:
            r1 -= 1
        elif worst == 2:
            c0 += 1
        else:
            c1 -= 1
    new_lo = lo + cell * np.array([c0, r0])
    new_hi = lo + cell * np.array([c1 - 1, r1 - 1])
    return new_lo, np.minimum(new_hi, hi)


def _harmonic_fill(heights: FloatArray, known: BoolArray) -> FloatArray:
    """Fill unknown nodes with the discrete harmonic (membrane) interpolant of the known ones.

    Solves the 4-neighbour Laplace equation on the unknown nodes with the known nodes held fixed
    (natural boundary at the grid border): smooth, no overshoot beyond the known range.
    """
    out = heights.copy()
    unknown = ~known
    n_unknown = int(unknown.sum())
    if n_unknown == 0:
        return out
    ny, nx = heights.shape
    index = np.full(heights.shape, -1, dtype=np.int64)
    index[unknown] = np.arange(n_unknown)
    rows, cols = [], []
    degree = np.zeros(heights.shape)
    rhs = np.zeros(heights.shape)
    values = np.where(known, heights, 0.0)
    for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        # Pairs (p, q) of grid neighbours with p unknown: p gains degree, q joins the row or rhs.
        p_sl = (slice(max(-di, 0), ny - max(di, 0)), slice(max(-dj, 0), nx - max(dj, 0)))
        q_sl = (slice(max(di, 0), ny - max(-di, 0)), slice(max(dj, 0), nx - max(-dj, 0)))
        p_unknown = unknown[p_sl]
        degree[p_sl] += p_unknown
        q_idx = index[q_sl]
        link = p_unknown & (q_idx >= 0)
        rows.append(index[p_sl][link])
        cols.append(q_idx[link])
        rhs[p_sl] += np.where(p_unknown & known[q_sl], values[q_sl], 0.0)
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    diag = degree[unknown]
    matrix = sparse.csr_matrix(
        (
            np.concatenate([diag, -np.ones(r.size)]),
            (np.concatenate([np.arange(n_unknown), r]), np.concatenate([np.arange(n_unknown), c])),
        ),
        shape=(n_unknown, n_unknown),
    )
    out[unknown] = spsolve(matrix.tocsc(), rhs[unknown])
    return out


def heightfield_solid(heights: FloatArray, cell: float) -> tuple[FloatArray, IntArray]:
    """Close a height grid into one watertight solid: top surface, four walls, flat base at z = 0.

    Parameters
    ----------
    heights : (ny, nx) float64
        Top-surface heights, all > 0 (the base is at z = 0).
    cell : float
        Node spacing; node (i, j) sits at ``(j * cell, i * cell)``.

    Returns
    -------
    vertices : (ny * nx + 2 (nx + ny - 2) + 1, 3) float64
        Top nodes row-major first, then the wall's bottom loop, then the base centre.
    faces : (m, 3) int64
        Outward-facing (counter-clockwise seen from outside).

    Raises
    ------
    DegenerateGeometryError
        A side shorter than 2 nodes or a height ≤ 0 (walls would collapse).
    """
    check_shape(heights, ("ny", "nx"), "heights")
    ny, nx = heights.shape
    if ny < 2 or nx < 2 or not np.isfinite(heights).all() or heights.min() <= 0:
        raise DegenerateGeometryError("height grid needs ≥ 2×2 finite nodes above the base", shape=heights.shape)
    jj, ii = np.meshgrid(np.arange(nx), np.arange(ny))
    top = np.column_stack([jj.ravel() * cell, ii.ravel() * cell, heights.ravel()])
    idx = np.arange(ny * nx).reshape(ny, nx)
    v00, v01 = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    v10, v11 = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    top_faces = np.concatenate([np.column_stack([v00, v01, v11]), np.column_stack([v00, v11, v10])])
    # Border nodes counter-clockwise seen from above, each corner once.
    loop = np.concatenate([idx[0, :-1], idx[:-1, -1], idx[-1, :0:-1], idx[:0:-1, 0]])
    n_top, n_loop = ny * nx, loop.size
    bottom = top[loop] * np.array([1.0, 1.0, 0.0])
    centre = np.array([[(nx - 1) * cell / 2, (ny - 1) * cell / 2, 0.0]])
    a, b = loop, np.roll(loop, -1)
    a_low = n_top + np.arange(n_loop)
    b_low = np.roll(a_low, -1)
    walls = np.concatenate([np.column_stack([a, a_low, b]), np.column_stack([b, a_low, b_low])])
    base = np.column_stack([np.full(n_loop, n_top + n_loop), b_low, a_low])
    vertices = np.concatenate([top, bottom, centre])
    faces = np.concatenate([top_faces, walls, base]).astype(np.int64)
    return vertices, faces


# --------------------------------------------------------------------------------------------
# voxel route


def _voxel_route(
    surface: _Surface, params: PrintParams, size: float, exaggeration: float, resolution: int
) -> PrintableResult:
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
    report = check_printable(out_vertices, mc_faces)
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


# --------------------------------------------------------------------------------------------
# shared helpers and the verdict


def _positive(name: str, value: float) -> float:
    if not (np.isfinite(value) and value > 0):
        raise InputError(f"{name} must be a positive finite number, got {value}", **{name: value})
    return float(value)


def _checked_surface(mesh: Mesh) -> tuple[FloatArray, IntArray]:
    if mesh.n_faces == 0:
        raise DegenerateGeometryError("completion mesh has no faces", vertices=mesh.n_vertices)
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if faces.min() < 0 or faces.max() >= vertices.shape[0]:
        raise DegenerateGeometryError(
            "face indices out of range",
            index_range=[int(faces.min()), int(faces.max())],
            vertices=int(vertices.shape[0]),
        )
    used = vertices[np.unique(faces)]
    if not np.isfinite(used).all():
        raise DegenerateGeometryError("completion mesh has non-finite vertices", faces=int(faces.shape[0]))
    return vertices, faces


def _nearest_flags(src_points: FloatArray, src_flags: BoolArray, query: FloatArray) -> BoolArray:
    # An unbalanced, non-compact tree builds several times faster; queries barely differ.
    _, nearest = cKDTree(src_points, balanced_tree=False, compact_nodes=False).query(query, k=1)
    flags: BoolArray = np.asarray(src_flags, dtype=bool)[nearest]
    return flags
