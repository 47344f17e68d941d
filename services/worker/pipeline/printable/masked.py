"""A height grid printed over its footprint: the solid both the solid route and DEM prints end in.

Owns :func:`grid_print` (footprint → crop → harmonic fill → millimetres → masked solid, with the
observed flag and the height uncertainty carried to the top vertices), :func:`masked_solid`
(the vertex positions of :func:`~services.worker.pipeline.geometry.heightfield.masked_layout`)
and :func:`harmonic_fill`, the membrane that fills unknown nodes under the footprint.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import ndimage, sparse

from services.worker.pipeline.checks import check_shape
from services.worker.pipeline.geometry.heightfield import MaskedGrid, MaskedLayout, masked_layout
from services.worker.pipeline.geometry.linsolve import solve_spd
from services.worker.pipeline.geometry.transform import affine
from services.worker.pipeline.geometry.verdict import check_printable
from services.worker.pipeline.params import PrintParams
from services.worker.pipeline.printable.footprint import cell_nodes, footprint_plan, region_box
from services.worker.pipeline.printable.verdict import PrintableResult
from services.worker.pipeline.types import BoolArray, FloatArray, Mesh
from shared.errors import DegenerateGeometryError
from shared.schemas import Footprint

__all__ = ["GroundGrid", "grid_print", "harmonic_fill", "masked_solid"]


@dataclass(frozen=True)
class GroundGrid:
    """Heights on a regular grid of the ground plane, and what is known about them.

    Attributes
    ----------
    heights : (ny, nx) float64
        Height (up) in metres; NaN where nothing is known.
    measured : (ny, nx) bool
        Measured nodes (the rest is inferred or empty).
    sigma : (ny, nx) float64 or None
        One-sigma height uncertainty, metres (NaN: no estimate).
    origin : (2,) float64
        Ground (x, y) of node (0, 0), metres.
    cell : float
        Node spacing, metres.
    """

    heights: FloatArray
    measured: BoolArray
    sigma: FloatArray | None
    origin: FloatArray
    cell: float


def grid_print(
    grid: GroundGrid,
    mode: Footprint,
    params: PrintParams,
    size: float,
    base: float,
    exaggeration: float,
    *,
    region: tuple[float, float, float, float] | None = None,
    plan: tuple[BoolArray, BoolArray, dict[str, Any]] | None = None,
) -> PrintableResult:
    """Print a ground grid over its footprint: top, walls along the outline, flat base.

    Parameters
    ----------
    grid : GroundGrid
    mode : Footprint
    params : PrintParams
    size : float
        Longest horizontal side of the footprint's bounding box in the print, mm.
    base : float
        Base thickness under the lowest top node, mm.
    exaggeration : float
        Factor applied to heights.
    region : (x_min, x_max, y_min, y_max), optional
        ``region`` mode: the bounds, metres in the grid's frame.
    plan : (cells, plinth, info), optional
        :func:`footprint_plan` of this grid's measured and data nodes in ``mode``, when the
        caller has already made it (the solid route, to decide whether to grid again).

    Returns
    -------
    PrintableResult
        Top vertices first (``report["top_vertices"]`` of them), then the outline's bottom
        vertices; ``mesh.sigma`` holds the top's height uncertainty in print millimetres (NaN on
        walls and base).  ``transform`` maps ground metres to print millimetres.  With several
        measured pieces (``report["pieces"]``) the plinth joining them is at base level and
        ``mesh.plinth`` flags its top vertices (neither observed nor inferred; sigma NaN).
    """
    heights = np.asarray(grid.heights, dtype=np.float64)
    data = np.isfinite(heights)
    measured = np.asarray(grid.measured, dtype=bool) & data
    box = None
    if mode is Footprint.region and region is not None:
        box = region_box(region, grid.origin, grid.cell, heights.shape)
    cells, plinth, info = footprint_plan(measured, data, mode, params, region=box) if plan is None else plan
    rows, cols = np.nonzero(cells)
    r0, r1, c0, c1 = int(rows.min()), int(rows.max()) + 1, int(cols.min()), int(cols.max()) + 1  # node bounds
    sub = np.s_[r0 : r1 + 1, c0 : c1 + 1]
    cells, plinth = cells[r0:r1, c0:c1], plinth[r0:r1, c0:c1]
    # Plinth nodes: those no terrain cell touches (a terrain cell's nodes keep their heights).
    base_nodes = cell_nodes(plinth) & ~cell_nodes(cells & ~plinth)
    known = data[sub] & ~base_nodes
    layout = masked_layout(cells)
    filled = harmonic_fill(np.where(known, heights[sub], 0.0), known, needed=cell_nodes(cells))
    on_plinth = base_nodes.ravel()[layout.top_nodes]
    top_h = filled.ravel()[layout.top_nodes]
    extent = np.array([(c1 - c0) * grid.cell, (r1 - r0) * grid.cell])
    scale = size / float(extent.max())
    h_min = float(top_h[~on_plinth].min())
    filled[base_nodes] = h_min  # the plinth's top at base level: base_thickness above z = 0
    z_scale = scale * exaggeration
    vertices = masked_solid((filled - h_min) * z_scale + base, layout, grid.cell * scale)
    n_top = layout.top_nodes.size
    observed = np.zeros(vertices.shape[0], dtype=bool)
    observed[:n_top] = measured[sub].ravel()[layout.top_nodes] & ~on_plinth
    sigma_mm = np.full(vertices.shape[0], np.nan)
    if grid.sigma is not None:
        sigma_mm[:n_top] = np.asarray(grid.sigma, dtype=np.float64)[sub].ravel()[layout.top_nodes] * z_scale
        sigma_mm[:n_top][on_plinth] = np.nan
    plinth_v = None
    if on_plinth.any():
        plinth_v = np.zeros(vertices.shape[0], dtype=bool)
        plinth_v[:n_top] = on_plinth
    mesh = Mesh(
        vertices, layout.faces, observed, meta={"units": "mm", "route": "solid"}, sigma=sigma_mm, plinth=plinth_v
    )
    lo = grid.origin + grid.cell * np.array([c0, r0])
    transform = affine(np.diag([scale, scale, z_scale]), np.array([-lo[0] * scale, -lo[1] * scale, 0.0]))
    transform[2, 3] = base - h_min * z_scale
    report = check_printable(vertices, layout.faces)
    report.update(
        route="solid",
        grid_shape=[r1 - r0 + 1, c1 - c0 + 1],
        cell_mm=grid.cell * scale,
        filled_fraction=float(1.0 - known.ravel()[layout.top_nodes][~on_plinth].mean()),
        base_thickness_mm=base,
        vertical_exaggeration=exaggeration,
        footprint_m=extent.tolist(),
        top_vertices=int(n_top),
        **info,
    )
    top_mm = np.full(filled.size, np.nan)
    top_mm[layout.top_nodes] = vertices[:n_top, 2]
    solid = MaskedGrid(cells, top_mm.reshape(filled.shape), grid.cell * scale, layout)
    return PrintableResult(mesh, report, transform, grid=solid)


def masked_solid(top_mm: FloatArray, layout: MaskedLayout, cell_mm: float) -> FloatArray:
    """Vertex positions of a masked height-grid solid.

    Parameters
    ----------
    top_mm : (ny, nx) float64
        Top heights of every node, mm, > 0 at the nodes ``layout`` uses.
    layout : MaskedLayout
        From :func:`masked_layout` of the grid's (ny − 1, nx − 1) cells.
    cell_mm : float
        Node spacing, mm; node (i, j) at ``(j * cell_mm, i * cell_mm)``.

    Returns
    -------
    (k + b, 3) float64
        The ``k`` top vertices, then the ``b`` outline vertices at z = 0.
    """
    check_shape(top_mm, ("ny", "nx"), "top_mm")
    nx = top_mm.shape[1]
    z = top_mm.ravel()[layout.top_nodes]
    if not (np.isfinite(z).all() and z.min() > 0):
        raise DegenerateGeometryError("height grid needs finite nodes above the base", shape=top_mm.shape)
    ti, tj = np.divmod(layout.top_nodes, nx)
    bi, bj = np.divmod(layout.bottom_nodes, nx)
    top = np.column_stack([tj * cell_mm, ti * cell_mm, z])
    bottom = np.column_stack([bj * cell_mm, bi * cell_mm, np.zeros(bi.size)])
    return np.concatenate([top, bottom]).astype(np.float64)


def harmonic_fill(heights: FloatArray, known: BoolArray, *, needed: BoolArray | None = None) -> FloatArray:
    """Fill unknown nodes with the discrete harmonic (membrane) interpolant of the known ones.

    Solves the 4-neighbour Laplace equation on the unknown nodes with the known nodes held fixed
    (natural boundary at the grid border): smooth, no overshoot beyond the known range.

    Parameters
    ----------
    heights : (ny, nx) float64
        Values at the known nodes (others ignored).
    known : (ny, nx) bool
        At least one node known.
    needed : (ny, nx) bool, optional
        The nodes whose values the caller reads.  Each 4-connected piece of unknown nodes is an
        independent system (known nodes separate the pieces), so a piece without a needed node
        is skipped: the same values where they are read, without solving the empty land outside
        a footprint (most of the unknown nodes of a rover view's crop).

    Returns
    -------
    (ny, nx) float64
        Skipped unknown nodes keep their ``heights`` value.
    """
    out = heights.copy()
    unknown = ~known
    if not known.any() and unknown.any():
        raise DegenerateGeometryError("no known height to fill from", grid=list(heights.shape))
    if needed is not None and unknown.any():
        labels, _ = ndimage.label(unknown)  # 4-connected: the Laplacian's links
        solved = np.zeros(int(labels.max()) + 1, dtype=bool)
        solved[labels[needed & unknown]] = True
        solved[0] = False  # label 0 is the known nodes
        unknown = solved[labels]
    flat = np.flatnonzero(unknown)  # row-major: the unknowns' order in the system
    n_unknown = flat.size
    if n_unknown == 0:
        return out
    ny, nx = heights.shape
    index = np.full(ny * nx, -1, dtype=np.int64)
    index[flat] = np.arange(n_unknown)
    values = np.where(known, heights, 0.0).ravel()
    known_flat = known.ravel()
    row, col = np.divmod(flat, nx)
    degree = np.zeros(n_unknown)
    rhs = np.zeros(n_unknown)
    # Per unknown node, its four links as columns (−1: none), in increasing column order.
    links = np.full((n_unknown, 5), -1, dtype=np.int64)
    links[:, 2] = np.arange(n_unknown)
    # The rhs sums its neighbours' fixed values in this order (down, up, right, left), so the
    # same bits as summing them over the whole grid.
    for di, dj, slot in ((1, 0, 4), (-1, 0, 0), (0, 1, 3), (0, -1, 1)):
        inside = (row + di >= 0) & (row + di < ny) & (col + dj >= 0) & (col + dj < nx)
        q = np.where(inside, flat + di * nx + dj, flat)
        degree += inside
        rhs += np.where(inside & known_flat[q], values[q], 0.0)
        links[:, slot] = np.where(inside, index[q], -1)
    # Symmetric, so these CSR rows (columns increasing) are its CSC columns too: SuperLU's canonical input.
    kept = links >= 0
    entries = np.full((n_unknown, 5), -1.0)
    entries[:, 2] = degree
    indptr = np.zeros(n_unknown + 1, dtype=np.int64)
    np.cumsum(kept.sum(axis=1), out=indptr[1:])
    matrix = sparse.csc_matrix((entries[kept], links[kept], indptr), shape=(n_unknown, n_unknown))
    np.put(out, flat, solve_spd(matrix, rhs))
    return out
