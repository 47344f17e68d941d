"""Which cells of a height grid the print covers: the ``footprint`` option's masks.

Owns :func:`footprint_cells`: from the grid's measured nodes (and the nodes that hold any height)
to the set of grid cells the solid is built over, for each :class:`~shared.schemas.Footprint`
mode.  Every mask it returns is one 4-connected piece without holes (holes inside it are kept
as inferred terrain: a print with holes through it would not be terrain) and without cells
that touch only at a corner, so :func:`~services.worker.pipeline.geometry.heightfield.masked_layout`
closes it into a manifold.

Grid conventions as the solid route's: node (i, j) at ``origin + (j, i) * cell``; cell (i, j)
spans nodes (i, j)..(i + 1, j + 1).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import ndimage

from services.worker.pipeline.geometry.heightfield import pinch_points
from services.worker.pipeline.params import PrintParams
from services.worker.pipeline.printable.islands import bridge_pieces, kept_pieces
from services.worker.pipeline.printable.morphology import dilate, erode, fill_holes, interior
from services.worker.pipeline.types import BoolArray
from shared.errors import DegenerateGeometryError, RegionOutsideDataError
from shared.schemas import Footprint

__all__ = ["NodeBox", "cell_nodes", "clean_cells", "footprint_cells", "footprint_plan", "region_box"]


@dataclass(frozen=True)
class NodeBox:
    """An axis-aligned box of grid nodes, rows ``r0..r1`` and columns ``c0..c1`` inclusive."""

    r0: int
    r1: int
    c0: int
    c1: int


def region_box(bounds: tuple[float, float, float, float], origin: np.ndarray, cell: float,
               shape: tuple[int, int]) -> NodeBox | None:  # fmt: skip
    """Nodes of a grid inside ``(x_min, x_max, y_min, y_max)`` (metres), clipped to the grid.

    Returns None when the bounds and the grid share fewer than 2 × 2 nodes.
    """
    x_min, x_max, y_min, y_max = bounds
    c0 = max(int(np.ceil((x_min - origin[0]) / cell - 1e-9)), 0)
    c1 = min(int(np.floor((x_max - origin[0]) / cell + 1e-9)), shape[1] - 1)
    r0 = max(int(np.ceil((y_min - origin[1]) / cell - 1e-9)), 0)
    r1 = min(int(np.floor((y_max - origin[1]) / cell + 1e-9)), shape[0] - 1)
    if r1 - r0 < 1 or c1 - c0 < 1:
        return None
    return NodeBox(r0, r1, c0, c1)


def footprint_cells(
    measured: BoolArray,
    data: BoolArray,
    mode: Footprint,
    params: PrintParams,
    *,
    region: NodeBox | None = None,
) -> tuple[BoolArray, dict[str, Any]]:
    """Return the cells the print covers (plinth included) and its facts: :func:`footprint_plan` less the plinth."""
    cells, _, info = footprint_plan(measured, data, mode, params, region=region)
    return cells, info


def footprint_plan(
    measured: BoolArray,
    data: BoolArray,
    mode: Footprint,
    params: PrintParams,
    *,
    region: NodeBox | None = None,
) -> tuple[BoolArray, BoolArray, dict[str, Any]]:
    """Return the cells the print covers, and which of them are plinth.

    Parameters
    ----------
    measured : (ny, nx) bool
        Nodes whose height was measured (well enough to print as measurement).
    data : (ny, nx) bool
        Nodes that hold any height (measured or inferred); ``bbox`` covers their bounding box.
    mode : Footprint
    params : PrintParams
        ``footprint_smooth_cells`` (outline smoothing radius), ``footprint_min_measured``
        (the measured fraction ``rectangle`` and ``disc`` must reach), ``footprint_min_piece_share``
        and ``footprint_bridge_width`` (``measured``: which pieces to keep, the plinth's width).
    region : NodeBox, optional
        ``region`` mode: the requested nodes, already clipped to the grid (None: outside it).

    Returns
    -------
    cells : (ny - 1, nx - 1) bool
        One 4-connected piece, no holes, no corner-only contacts.
    plinth : (ny - 1, nx - 1) bool
        The cells of ``cells`` that join several measured pieces (``measured`` mode only; all
        False for one piece): printed at base level, neither measured nor inferred terrain.
    info : dict
        ``footprint`` (the mode), ``cells`` (how many), ``measured_node_fraction`` of the
        covered nodes off the plinth; with several pieces also ``pieces`` (how many),
        ``piece_shares`` (each piece's share of the pieces' cells, largest first) and
        ``plinth_cells``.

    Raises
    ------
    RegionOutsideDataError
        ``region`` mode and the region holds no measured node.
    DegenerateGeometryError
        Nothing measured to follow (``measured``, ``rectangle``, ``disc``).
    """
    ny, nx = measured.shape
    if mode is Footprint.region:
        if region is None or not measured[region.r0 : region.r1 + 1, region.c0 : region.c1 + 1].any():
            raise RegionOutsideDataError(
                "the requested region holds no measured terrain (it lies outside the data)", grid=[ny, nx]
            )
        nodes = _box_nodes(region, measured.shape)
    elif mode is Footprint.bbox:
        rows, cols = np.nonzero(data)
        if rows.size == 0:
            raise DegenerateGeometryError("the height grid holds no data", grid=[ny, nx])
        nodes = _box_nodes(NodeBox(rows.min(), rows.max(), cols.min(), cols.max()), measured.shape)
    else:
        if measured.sum() < 4:
            raise DegenerateGeometryError("too little measured terrain to follow", measured_nodes=int(measured.sum()))
        if mode is Footprint.measured:
            pieces = _measured_nodes(
                measured,
                params.footprint_smooth_cells,
                params.footprint_min_piece_share,
                params.footprint_bay_radius_cells,
            )
            if len(pieces) > 1:
                return _joined(pieces, measured, params)
            nodes = pieces[0]
        elif mode is Footprint.rectangle:
            nodes = _box_nodes(_best_rectangle(measured, params.footprint_min_measured), measured.shape)
        else:
            nodes = _best_disc(measured, params.footprint_min_measured)
    cells = clean_cells(_node_cells(nodes))
    if not cells.any():
        raise DegenerateGeometryError("the footprint covers no grid cell", footprint=mode.value, grid=[ny, nx])
    covered = cell_nodes(cells)
    info = {
        "footprint": mode.value,
        "cells": int(cells.sum()),
        "measured_node_fraction": float(measured[covered].mean()),
    }
    return cells, np.zeros_like(cells), info


def _node_cells(nodes: BoolArray) -> BoolArray:
    """(ny - 1, nx - 1) bool: the cells whose four nodes are all in ``nodes``."""
    return np.asarray(nodes[:-1, :-1] & nodes[:-1, 1:] & nodes[1:, :-1] & nodes[1:, 1:], dtype=bool)


def _joined(
    node_pieces: list[BoolArray], measured: BoolArray, params: PrintParams
) -> tuple[BoolArray, BoolArray, dict[str, Any]]:
    """Several measured pieces and the plinth strips joining them into one clean piece of cells.

    The pieces are taken again on cells (a node piece's cells may split or shrink to a speck),
    joined along their minimum spanning tree by strips ``footprint_bridge_width`` of the pieces'
    longest span wide; what the clean-up adds (an area the strips enclose, a pinch's bridge
    cell) is plinth too.
    """
    union = np.zeros(measured.shape, dtype=bool)
    for nodes in node_pieces:
        union |= nodes
    pieces = kept_pieces(_node_cells(union), params.footprint_min_piece_share)
    if not pieces:
        raise DegenerateGeometryError("the footprint covers no grid cell", footprint=Footprint.measured.value)
    terrain = np.zeros_like(pieces[0])
    for piece in pieces:
        terrain |= piece
    rows, cols = np.nonzero(terrain)
    span = max(int(np.ptp(rows)), int(np.ptp(cols))) + 1
    width = max(_MIN_BRIDGE_CELLS, params.footprint_bridge_width * span)
    cells = clean_cells(terrain | bridge_pieces(pieces, width))
    plinth = cells & ~terrain
    terrain &= cells
    areas = np.array([float((p & cells).sum()) for p in pieces])
    areas = areas[areas > 0]  # a strip that failed to join would leave its piece out: count what is printed
    info = {
        "footprint": Footprint.measured.value,
        "cells": int(cells.sum()),
        "measured_node_fraction": float(measured[cell_nodes(terrain)].mean()),
        "pieces": int(areas.size),
        "piece_shares": (areas / areas.sum()).round(4).tolist(),
        "plinth_cells": int(plinth.sum()),
    }
    return cells, plinth, info


#: Narrowest plinth strip, cells: a strip 3 cells wide stays 4-connected along any diagonal.
_MIN_BRIDGE_CELLS = 3.0


def cell_nodes(cells: BoolArray) -> BoolArray:
    """(ny, nx) bool: the nodes some kept cell of a (ny - 1, nx - 1) mask touches."""
    ny, nx = cells.shape[0] + 1, cells.shape[1] + 1
    used = np.zeros((ny, nx), dtype=bool)
    for di in (0, 1):
        for dj in (0, 1):
            used[di : ny - 1 + di, dj : nx - 1 + dj] |= cells
    return used


def _box_nodes(box: NodeBox, shape: tuple[int, int]) -> BoolArray:
    nodes = np.zeros(shape, dtype=bool)
    nodes[box.r0 : box.r1 + 1, box.c0 : box.c1 + 1] = True
    return nodes


def _measured_nodes(measured: BoolArray, radius: int, min_share: float, bay_radius: int) -> list[BoolArray]:
    """Well-measured nodes: gaps and notches closed, strays and spurs opened away; the pieces kept, holes filled.

    The pieces are those ≥ ``min_share`` of the largest's area (:func:`kept_pieces`), largest first.

    Closing first bridges the small gaps stereo leaves between measured patches, so a scattered
    measurement stays one piece; the opening after it removes what is thinner than the disc.
    A bay of unmeasured ground that the closing sealed off from the outside (:func:`_sealed_bays`)
    is given back, so the outline goes round it rather than printing it as fill.
    """
    nodes = measured
    if radius > 0:
        # Pad so the closing does not eat the grid's border (outside counts as not measured).
        pad = radius + 1
        padded = np.pad(nodes, pad)
        padded = dilate(erode(erode(dilate(padded, radius), radius), radius), radius)  # closing, then opening
        nodes = padded[pad:-pad, pad:-pad]
        if not nodes.any():  # a sliver thinner than the smoothing: follow it unsmoothed
            nodes = measured
        bays = _sealed_bays(nodes, measured, bay_radius)
        if bays.any():
            opened = dilate(erode(np.pad(fill_holes(nodes) & ~bays, pad), radius), radius)
            nodes = opened[pad:-pad, pad:-pad] if opened.any() else nodes
    return kept_pieces(nodes, min_share)


def _sealed_bays(nodes: BoolArray, measured: BoolArray, bay_radius: int) -> BoolArray:
    """Unmeasured nodes open to the outside that ``nodes`` (holes filled) takes in, where they form a wide bay.

    A node is open to the outside when unmeasured nodes join it to the grid's border through a
    channel at least 3 nodes wide: a hole the measurement encloses (or leaves a crack into) is
    not a bay, and stays as inferred terrain.  A piece of
    what ``nodes`` takes in from the outside is a bay when some node of it lies more than
    ``bay_radius`` from every node it does not take in (it holds a disc that wide); narrower
    pieces are the notches and gaps the closing is meant to bridge.

    Returns
    -------
    (ny, nx) bool
        The bays' nodes (whole pieces).
    """
    # Through channels ≥ 3 nodes wide only: a bay behind a narrower crack stays whole (a crack would print).
    open_ground = dilate(erode(np.pad(~measured, 2, constant_values=True), 1, border=True), 1, border=True)
    labels, _ = ndimage.label(open_ground)
    outside = np.asarray(labels == labels[0, 0], dtype=bool)[2:-2, 2:-2]
    taken: BoolArray = fill_holes(nodes) & outside
    if not taken.any():
        return taken
    pieces, n = ndimage.label(taken)
    # A piece is wide when some node of it lies farther than bay_radius from all it does not take.
    wide = np.zeros(n + 1, dtype=bool)
    wide[pieces[interior(taken, bay_radius)]] = True
    wide[0] = False
    return np.asarray(wide[pieces], dtype=bool)


def _largest_piece(mask: BoolArray) -> BoolArray:
    """Keep the largest 8-connected piece, holes filled (pieces meeting at a corner count as one: bridged later)."""
    labels, n = ndimage.label(mask, structure=np.ones((3, 3), dtype=bool))
    if n == 0:
        return np.asarray(mask, dtype=bool)
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    return fill_holes(labels == int(np.argmax(sizes)))


def clean_cells(cells: BoolArray) -> BoolArray:
    """Largest piece, holes filled, corner-only contacts bridged (repeat until stable).

    A pinch (two kept cells meeting at a corner, the other two dropped) is bridged by keeping one
    dropped cell, the north one of the pair; bridging can close a hole, so the loop repeats.
    """
    cells = _largest_piece(cells)
    while True:
        pinch = pinch_points(cells)
        if not pinch.any():
            return cells
        pi, pj = np.nonzero(pinch)
        # Node (pi + 1, pj + 1): its north-west cell (pi + 1, pj) or north-east (pi + 1, pj + 1) is the dropped one.
        west = ~cells[pi + 1, pj]
        cells = cells.copy()
        cells[pi[west] + 1, pj[west]] = True
        cells[pi[~west] + 1, pj[~west] + 1] = True
        cells = fill_holes(cells)


def _best_rectangle(measured: BoolArray, min_fraction: float) -> NodeBox:
    """Largest node box whose measured fraction is ≥ ``min_fraction``.

    Searched exhaustively on blocks of nodes (at most ``_BLOCKS`` a side, exact measured sums
    from a summed-area table), then each side is pushed out node by node while the box stays
    ≥ ``min_fraction`` measured.
    """
    ny, nx = measured.shape
    table = np.zeros((ny + 1, nx + 1))
    table[1:, 1:] = np.cumsum(np.cumsum(measured, axis=0), axis=1)

    def fraction(r0: int, r1: int, c0: int, c1: int) -> float:
        total = table[r1 + 1, c1 + 1] - table[r0, c1 + 1] - table[r1 + 1, c0] + table[r0, c0]
        return float(total) / ((r1 - r0 + 1) * (c1 - c0 + 1))

    step = max(1, int(np.ceil(max(ny, nx) / _BLOCKS)))
    edges_r = np.unique(np.append(np.arange(0, ny, step), ny))  # block row starts, then ny
    edges_c = np.unique(np.append(np.arange(0, nx, step), nx))
    best, best_area = None, 0
    sr = edges_r[:, None]
    sc = edges_c[None, :]
    block_sum = table[sr, sc]  # (BR + 1, BC + 1) sums over nodes [0, edge)
    for a in range(edges_r.size - 1):
        # Boxes with rows [edges_r[a], edges_r[b]) for every b > a and columns [edges_c[c], edges_c[d]).
        rows = block_sum[a + 1 :] - block_sum[a]  # (B, BC + 1): sums of rows a..b-1 up to each column edge
        sums = rows[:, None, :] - rows[:, :, None]  # (B, c, d)
        height = (edges_r[a + 1 :] - edges_r[a])[:, None, None]
        width = (edges_c[None, :] - edges_c[:, None])[None]
        area = height * width
        ok = (width > 0) & (sums >= min_fraction * area - 1e-9) & (area > best_area)
        if ok.any():
            k = np.argmax(np.where(ok, area, -1))
            b, c, d = np.unravel_index(k, ok.shape)
            best_area = int(area[b, c, d])
            best = [int(edges_r[a]), int(edges_r[a + 1 + b]) - 1, int(edges_c[c]), int(edges_c[d]) - 1]
    if best is None:
        # No block box is measured enough: start from the most measured single node.
        i, j = np.unravel_index(int(np.argmax(measured)), measured.shape)
        best = [int(i), int(i), int(j), int(j)]
    grown = True
    while grown:
        grown = False
        for side, delta in ((0, -1), (1, 1), (2, -1), (3, 1)):
            trial = list(best)
            trial[side] += delta
            r0, r1, c0, c1 = trial
            if 0 <= r0 and r1 < ny and 0 <= c0 and c1 < nx and fraction(r0, r1, c0, c1) >= min_fraction:
                best, grown = trial, True
    r0, r1, c0, c1 = best
    if r1 == r0 or c1 == c0:
        raise DegenerateGeometryError("no rectangle of two cells a side is measured enough", fraction=min_fraction)
    return NodeBox(r0, r1, c0, c1)


#: Blocks a side in the exhaustive rectangle search: ~50⁴/4 candidate boxes, ~0.1 s.
_BLOCKS = 48


def _best_disc(measured: BoolArray, min_fraction: float) -> BoolArray:
    """Nodes of the largest disc about the measured centroid that is ≥ ``min_fraction`` measured.

    The disc's area counts the whole disc, also where it runs off the grid (no data there), so
    the fraction is ``measured nodes inside / max(grid nodes inside, π r²)``.
    """
    ny, nx = measured.shape
    mi, mj = np.nonzero(measured)
    ci, cj = float(mi.mean()), float(mj.mean())
    ii, jj = np.mgrid[0:ny, 0:nx]
    dist = np.hypot(ii - ci, jj - cj).ravel()
    order = np.argsort(dist, kind="stable")
    d = dist[order]
    inside_measured = np.cumsum(measured.ravel()[order])
    inside = np.arange(1, d.size + 1)
    frac = inside_measured / np.maximum(inside, np.pi * d**2)
    # Radii at which the last node of a ring has been counted (ties share one radius).
    last_of_ring = np.append(d[1:] > d[:-1], True)
    ok = np.flatnonzero(last_of_ring & (frac >= min_fraction) & (d >= 1.0))
    if ok.size == 0:
        raise DegenerateGeometryError("no disc about the measured centroid is measured enough", fraction=min_fraction)
    radius = float(d[ok[-1]])
    return np.asarray(dist.reshape(ny, nx) <= radius, dtype=bool)
