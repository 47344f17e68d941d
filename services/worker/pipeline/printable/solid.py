"""The ``solid`` printable route: a height grid over the ground plane, walls and a flat base.

Owns the route (:func:`solid_route`): rasterise the surface's top onto a regular grid, trim
footprint edges that are mostly empty, then either close the whole tile with four walls
(footprint ``bbox``, :func:`heightfield_solid`) or print the footprint's cells only, walls along
its outline (:func:`~services.worker.pipeline.printable.masked.grid_print`); holes are filled with
a harmonic membrane and flagged inferred.  Both solids are manifolds by index arithmetic.
"""

from __future__ import annotations

import numpy as np

from services.worker.pipeline.checks import check_shape
from services.worker.pipeline.geometry.heightfield import heightfield_layout
from services.worker.pipeline.geometry.raster import rasterize_coverage, rasterize_top, top_faces, top_heights
from services.worker.pipeline.geometry.transform import affine, apply_transform
from services.worker.pipeline.geometry.verdict import check_printable
from services.worker.pipeline.params import PrintParams
from services.worker.pipeline.printable.footprint import footprint_plan
from services.worker.pipeline.printable.frame import Surface
from services.worker.pipeline.printable.masked import GroundGrid, grid_print, harmonic_fill
from services.worker.pipeline.printable.verdict import PrintableResult
from services.worker.pipeline.types import BoolArray, FloatArray, IntArray, Mesh
from shared.errors import DegenerateGeometryError, RegionOutsideDataError
from shared.schemas import Footprint

__all__ = ["heightfield_solid", "solid_route"]


#: Re-rasterise over the footprint when it spans less than this share of the first grid's
#: longest side, so the print keeps ``solid_grid_cells`` cells along its own longest side.
_REGRID_BELOW = 0.9


def solid_route(
    surface: Surface,
    params: PrintParams,
    size: float,
    base: float,
    exaggeration: float,
    *,
    footprint: Footprint = Footprint.bbox,
    region: tuple[float, float, float, float] | None = None,
) -> PrintableResult:
    """Build the height-grid solid of a surface.

    Parameters
    ----------
    surface : Surface
        Checked surface (camera metres) and its ground frame.
    params : PrintParams
    size : float
        Longest horizontal side of the print, mm.
    base : float
        Base thickness below the lowest surface point, mm.
    exaggeration : float
        Factor applied to heights.
    footprint : Footprint
        ``bbox``: the whole (trimmed) tile; otherwise the cells :func:`footprint_cells` keeps,
        measured = covered by an observed part of the surface.
    region : (x_min, x_max, y_min, y_max), optional
        ``region`` footprint: bounds in ground-frame metres (x right, y forward, origin at the
        ground's robust centroid).

    Returns
    -------
    PrintableResult
        Top nodes first (row-major over ``grid_shape``), then walls and base; the report adds
        ``grid_shape``, ``cell_mm``, ``filled_fraction`` and ``footprint_m`` to the verdict.
    """
    if footprint is not Footprint.bbox:
        return _footprint_route(surface, params, size, base, exaggeration, footprint, region)
    vertices, faces, observed, frame = surface.vertices, surface.faces, surface.observed, surface.frame
    ground = apply_transform(frame, vertices)
    lo, hi = _xy_bounds(ground)
    lo, hi = _trim_footprint(ground, faces, lo, hi, params)
    extent = hi - lo
    cell, shape = _grid(extent, params)
    heights, under, weights = rasterize_top(ground, faces, lo, cell, shape)
    covered = under >= 0
    filled = harmonic_fill(heights, covered)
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


def _footprint_route(
    surface: Surface,
    params: PrintParams,
    size: float,
    base: float,
    exaggeration: float,
    footprint: Footprint,
    region: tuple[float, float, float, float] | None,
) -> PrintableResult:
    """Print the footprint's cells of the rasterised top, re-gridded finely over the footprint."""
    ground = apply_transform(surface.frame, surface.vertices)
    lo, hi = _xy_bounds(ground)
    if footprint is Footprint.region and region is not None:
        lo = np.maximum(lo, [region[0], region[2]])
        hi = np.minimum(hi, [region[1], region[3]])
        if (hi <= lo).any():
            raise RegionOutsideDataError(
                "the requested region lies outside the reconstructed terrain",
                region=list(region), terrain_m=[*_xy_bounds(ground)[0], *_xy_bounds(ground)[1]],
            )  # fmt: skip
    else:
        lo, hi = _trim_footprint(ground, surface.faces, lo, hi, params)
    grid = _ground_grid(ground, surface, lo, hi, params)
    plan = None
    if footprint is not Footprint.region:
        plan = footprint_plan(grid.measured, np.isfinite(grid.heights), footprint, params)
        rows, cols = np.nonzero(plan[0])
        span = np.array([cols.max() + 1 - cols.min(), rows.max() + 1 - rows.min()]) * grid.cell
        if span.max() < _REGRID_BELOW * float((hi - lo).max()):
            new_lo = lo + grid.cell * np.array([cols.min(), rows.min()])
            grid = _ground_grid(ground, surface, new_lo, new_lo + span, params)
            plan = None  # a new grid: grid_print plans its footprint
    result = grid_print(grid, footprint, params, size, base, exaggeration, region=region, plan=plan)
    return PrintableResult(result.mesh, result.report, result.transform @ surface.frame, grid=result.grid)


def _xy_bounds(ground: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(2,) lowest and highest x, y of (n, 3) points: ``ground[:, :2].min(axis=0)``, ``.max(axis=0)``.

    A column at a time: a reduction down the rows of an (n, 3) array runs ~8× slower.
    """
    x, y = ground[:, 0], ground[:, 1]
    return np.array([x.min(), y.min()]), np.array([x.max(), y.max()])


def _ground_grid(
    ground: FloatArray, surface: Surface, lo: FloatArray, hi: FloatArray, params: PrintParams
) -> GroundGrid:
    """Rasterise the surface's top over [lo, hi] with ``solid_grid_cells`` cells along the longest side."""
    extent = hi - lo
    cell, shape = _grid(extent, params)
    # The covered nodes only (rasterize_top's values there, without its full weight grid).
    top = top_faces(ground, surface.faces, lo, cell, shape)
    heights = np.full(shape[0] * shape[1], np.nan)
    heights[top.node] = top_heights(ground, surface.faces, top)
    # A covered node is measured when the nearest corner of the triangle above it was observed:
    # the first of the largest barycentric weights, as argmax over (1 − l1 − l2, l1, l2) picks it.
    l0 = 1.0 - top.l1 - top.l2
    corner = np.where((l0 >= top.l1) & (l0 >= top.l2), 0, np.where(top.l1 >= top.l2, 1, 2))
    measured = np.zeros(shape[0] * shape[1], dtype=bool)
    measured[top.node] = surface.observed[surface.faces[top.face, corner]]
    return GroundGrid(heights.reshape(shape), measured.reshape(shape), None, np.asarray(lo, dtype=np.float64), cell)


def _grid(extent: FloatArray, params: PrintParams, *, check: bool = True) -> tuple[float, tuple[int, int]]:
    """Return the node spacing (m) and (ny, nx) of a grid over ``extent`` (x, y metres).

    ``solid_grid_cells`` cells along the longest side.

    Raises
    ------
    DegenerateGeometryError
        ``check`` and a side shorter than 2 nodes.
    """
    cell = float(extent.max()) / params.solid_grid_cells
    shape = (int(round(extent[1] / cell)) + 1, int(round(extent[0] / cell)) + 1)  # (ny, nx)
    if check and min(shape) < 2:
        raise DegenerateGeometryError(
            "terrain footprint is too narrow for a height grid", extent_m=extent.tolist(), grid=shape
        )
    return cell, shape


def _trim_footprint(
    ground: FloatArray, faces: IntArray, lo: FloatArray, hi: FloatArray, params: PrintParams
) -> tuple[FloatArray, FloatArray]:
    """Shrink the footprint rectangle while an edge row/column is mostly empty.

    Strays and wedge tips would otherwise stretch the print over invented terrain.  The trim
    reads the coverage of border rows and columns only, so the surface is rasterised over bands
    along the border (a tenth of each side, then twice as wide while the trim runs past them):
    a rover view trims 1–26 nodes a side, and the bands hold about a third of the triangles.
    """
    extent = hi - lo
    if extent.min() <= 0:
        raise DegenerateGeometryError("surface has no horizontal extent", extent_m=extent.tolist())
    cell, shape = _grid(extent, params, check=False)
    ny, nx = shape
    # Node units, as the rasteriser takes them.
    x = (ground[:, 0] - lo[0]) / cell
    y = (ground[:, 1] - lo[1]) / cell
    band = (max(ny // 10, 1), max(nx // 10, 1))
    while True:
        whole = 2 * band[0] >= ny or 2 * band[1] >= nx
        if whole:
            near_faces = faces
        else:
            # A triangle over a node of a band has a corner in it: within 1e-9 of the node
            # (the rasteriser's tolerance) on the band's side, and the bands are half-planes.
            near = (y < band[0]) | (y > ny - 1 - band[0]) | (x < band[1]) | (x > nx - 1 - band[1])
            corners = np.ascontiguousarray(faces.T)
            near_faces = faces[near.take(corners[0]) | near.take(corners[1]) | near.take(corners[2])]
        covered = rasterize_coverage(ground, near_faces, lo, cell, shape)
        if not covered.any() and whole:
            raise DegenerateGeometryError("surface covers no cell of its footprint grid", grid=shape)
        bounds = _trimmed(covered, params.solid_edge_coverage, None if whole else band) if covered.any() else None
        if bounds is not None:
            break
        band = (2 * band[0], 2 * band[1])
    r0, r1, c0, c1 = bounds
    new_lo = lo + cell * np.array([c0, r0])
    new_hi = lo + cell * np.array([c1 - 1, r1 - 1])
    return new_lo, np.minimum(new_hi, hi)


def _trimmed(covered: BoolArray, min_coverage: float, band: tuple[int, int] | None) -> tuple[int, int, int, int] | None:
    """Node rows ``r0:r1`` and columns ``c0:c1`` left when edges covered below ``min_coverage`` are dropped.

    ``band``: only the rows and columns within (rows, columns) of the border are known; None
    when the trim would read one farther in.
    """
    ny, nx = covered.shape
    r0, r1, c0, c1 = 0, ny, 0, nx
    # Each step drops one row or column; at most ny + nx cheap steps.
    while r1 - r0 > 2 and c1 - c0 > 2:
        if band is not None and not (
            r0 < band[0] and r1 - 1 >= ny - band[0] and c0 < band[1] and c1 - 1 >= nx - band[1]
        ):
            return None
        # Covered fractions as .mean() gives them (the same quotient of two integers), without
        # its float conversion: a few µs a step instead of ~50.
        width, height = c1 - c0, r1 - r0
        edges = (
            np.count_nonzero(covered[r0, c0:c1]) / width,
            np.count_nonzero(covered[r1 - 1, c0:c1]) / width,
            np.count_nonzero(covered[r0:r1, c0]) / height,
            np.count_nonzero(covered[r0:r1, c1 - 1]) / height,
        )
        worst = edges.index(min(edges))  # the first of the least, as np.argmin
        if edges[worst] >= min_coverage:
            break
        if worst == 0:
            r0 += 1
        elif worst == 1:
            r1 -= 1
        elif worst == 2:
            c0 += 1
        else:
            c1 -= 1
    return r0, r1, c0, c1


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
    faces, loop = heightfield_layout(ny, nx)
    bottom = top[loop] * np.array([1.0, 1.0, 0.0])
    centre = np.array([[(nx - 1) * cell / 2, (ny - 1) * cell / 2, 0.0]])
    vertices = np.concatenate([top, bottom, centre])
    return vertices, faces
