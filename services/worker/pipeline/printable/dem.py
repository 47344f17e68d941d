"""Printing a digital elevation model: a :class:`~services.worker.pipeline.geometry.dem.Dem` to a solid.

Owns :func:`dem_route`, behind :func:`~services.worker.pipeline.printable.print_dem`: crop the
DEM to the region asked for (or to its data), average it down to the print's grid resolution
when it is finer, then
:func:`~services.worker.pipeline.printable.masked.grid_print` over the footprint.  The DEM's
per-cell sigma is carried to the top vertices (print millimetres), its measured flags to their
observed flags.
"""

from __future__ import annotations

import numpy as np

from services.worker.pipeline.geometry.dem import Dem
from services.worker.pipeline.params import PrintParams
from services.worker.pipeline.printable.footprint import NodeBox, footprint_cells, region_box
from services.worker.pipeline.printable.masked import GroundGrid, grid_print
from services.worker.pipeline.printable.verdict import PrintableResult, require_printable
from shared.errors import DegenerateGeometryError, RegionOutsideDataError
from shared.schemas import Footprint, PrintMode, Region

__all__ = ["dem_route"]


def dem_route(
    dem: Dem,
    params: PrintParams,
    footprint: Footprint,
    region: Region | None,
    size: float,
    base: float,
    exaggeration: float,
) -> PrintableResult:
    """Build a watertight print of a DEM over its footprint (options already checked).

    Parameters
    ----------
    dem : Dem
        Heights in metres on (e, n) cells; NaN outside the data.
    params : PrintParams
        ``solid_grid_cells`` caps the print's cells along its longest side: a finer DEM is
        averaged down (blocks of k × k cells).
    footprint : Footprint
    region : Region or None
        ``region`` footprint: (e, n) bounds in metres, in the DEM's frame.
    size, base, exaggeration : float
        Longest side (mm), base thickness (mm), height factor.

    Returns
    -------
    PrintableResult
        ``mesh.sigma`` (n,) float64: the top's height sigma in print mm (NaN on walls, base and
        where the DEM has none); ``transform`` maps DEM (e, n, u) metres to print millimetres;
        the report adds ``dem_cell_m`` (the cell printed), ``dem_decimation``, ``frame`` and the
        footprint's ``footprint`` / ``cells`` / ``measured_node_fraction``.

    Raises
    ------
    RegionOutsideDataError
        The region does not overlap the DEM or holds no measured cell.
    DegenerateGeometryError
        No height, fewer than 2 × 2 cells with data, or no footprint.
    NotPrintableError
        The solid failed the watertight / volume check.
    """
    height = np.asarray(dem.height, dtype=np.float64)
    if not np.isfinite(height).any():
        raise DegenerateGeometryError("the DEM holds no height", shape=list(dem.shape))
    measured = np.asarray(dem.measured, dtype=bool) & np.isfinite(height)
    sigma = np.asarray(dem.sigma, dtype=np.float64)
    origin = np.asarray(dem.origin, dtype=np.float64)
    bounds = None
    if region is not None:
        bounds = (region.e_min, region.e_max, region.n_min, region.n_max)
        box = region_box(bounds, origin, dem.cell_m, dem.shape)
        if box is None:
            raise RegionOutsideDataError(
                "the requested region does not overlap the DEM",
                region=list(bounds), dem_bounds_m=_bounds(dem),
            )  # fmt: skip
    else:
        rows, cols = np.nonzero(np.isfinite(height))
        box = NodeBox(int(rows.min()), int(rows.max()), int(cols.min()), int(cols.max()))
    grid, k = _decimated(height, measured, sigma, origin, dem.cell_m, box, params)
    if footprint is not Footprint.region and k > 1:
        # The footprint may cover a part of the data only (one of two pieces, a disc): grid that
        # part again, so the print keeps solid_grid_cells cells along its own longest side.
        cells, _ = footprint_cells(grid.measured, np.isfinite(grid.heights), footprint, params)
        rows, cols = np.nonzero(cells)
        part = NodeBox(
            box.r0 + int(rows.min()) * k, min(box.r0 + (int(rows.max()) + 2) * k - 1, box.r1),
            box.c0 + int(cols.min()) * k, min(box.c0 + (int(cols.max()) + 2) * k - 1, box.c1),
        )  # fmt: skip
        if max(part.r1 - part.r0, part.c1 - part.c0) < _REGRID_BELOW * max(box.r1 - box.r0, box.c1 - box.c0):
            grid, k = _decimated(height, measured, sigma, origin, dem.cell_m, part, params)
    result = grid_print(grid, footprint, params, size, base, exaggeration, region=bounds)
    result.report.update(dem_cell_m=grid.cell, dem_decimation=k, frame=dem.frame)
    return require_printable(result, PrintMode.solid)


#: Grid the footprint again when it spans less than this share of the data's longest side.
_REGRID_BELOW = 0.9


def _decimated(
    height: np.ndarray, measured: np.ndarray, sigma: np.ndarray, origin: np.ndarray, cell_m: float, box: NodeBox,
    params: PrintParams,
) -> tuple[GroundGrid, int]:
    """Grid the DEM's cells in ``box``, in k × k block means so at most ``solid_grid_cells`` span its longest side."""
    sub = np.s_[box.r0 : box.r1 + 1, box.c0 : box.c1 + 1]
    h, m, s = height[sub], measured[sub], sigma[sub]
    lo = origin + cell_m * np.array([box.c0, box.r0])
    k = max(1, int(np.ceil((max(h.shape) - 1) / params.solid_grid_cells)))
    if k > 1:
        h, m, s = _block_mean(h, m, s, k)
        # Block (0, 0) averages cells 0..k-1: its centre is (k - 1) / 2 cells on.
        lo = lo + cell_m * (k - 1) / 2.0
    if min(h.shape) < 2:
        raise DegenerateGeometryError("the DEM's data is too narrow for a height grid", shape=list(h.shape))
    return GroundGrid(h, m, s, lo, cell_m * k), k


def _bounds(dem: Dem) -> list[float]:
    e, n = dem.cell_centres()
    return [float(e[0]), float(e[-1]), float(n[0]), float(n[-1])]


def _block_mean(
    height: np.ndarray, measured: np.ndarray, sigma: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Average k × k blocks (NaN-aware); a block is measured when most of its data cells are.

    The sigma of a block is the mean of its cells' sigmas, not divided by √n: neighbouring cells'
    errors are correlated (one stereo ray spans several), so averaging does not make them shrink.
    """
    h, w = height.shape
    hp, wp = -(-h // k) * k, -(-w // k) * k
    pad = ((0, hp - h), (0, wp - w))

    def blocks(a: np.ndarray, fill: float) -> np.ndarray:
        return np.pad(a, pad, constant_values=fill).reshape(hp // k, k, wp // k, k)

    finite = np.isfinite(height)
    n = blocks(finite.astype(np.float64), 0.0).sum(axis=(1, 3))
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_h = blocks(np.where(finite, height, 0.0), 0.0).sum(axis=(1, 3)) / n
        sig_ok = finite & np.isfinite(sigma)
        n_sig = blocks(sig_ok.astype(np.float64), 0.0).sum(axis=(1, 3))
        mean_s = blocks(np.where(sig_ok, sigma, 0.0), 0.0).sum(axis=(1, 3)) / n_sig
        frac_measured = blocks(measured.astype(np.float64), 0.0).sum(axis=(1, 3)) / n
    mean_h = np.where(n > 0, mean_h, np.nan)
    mean_s = np.where(n_sig > 0, mean_s, np.nan)
    return mean_h, np.asarray((n > 0) & (frac_measured > 0.5), dtype=bool), mean_s
