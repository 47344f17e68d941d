"""Interior holes of a fused DEM: filled by the completion's conservative fill, σ growing with distance.

Only holes surrounded by measurement are filled (a morphological closing of the measured cells
by ``fill_max_hole_m``, its enclosed holes included); what lies beyond the data's outline stays
empty (NaN), so the print's footprint follows the measurement.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from services.worker.pipeline.completion.fills import conservative_fill
from services.worker.pipeline.params_mosaic import MosaicParams
from services.worker.pipeline.types import BoolArray, FloatArray

__all__ = ["fill_holes", "fill_region"]


def fill_region(measured: BoolArray, max_hole_cells: float) -> BoolArray:
    """Unmeasured cells enclosed by measurement: holes up to ``max_hole_cells`` across, (H, W) bool."""
    radius = max(1.0, max_hole_cells / 2.0)
    pad = int(np.ceil(radius)) + 1
    padded = np.pad(measured, pad)
    # A closing by a disc of that radius, through distance transforms (memory and time linear in
    # the grid, unlike a structuring element hundreds of cells wide).
    dilated = ndimage.distance_transform_edt(~padded) <= radius
    closed = ndimage.distance_transform_edt(dilated) > radius
    footprint = ndimage.binary_fill_holes(closed[pad:-pad, pad:-pad] | measured)
    return np.asarray(footprint & ~measured, dtype=bool)


def fill_holes(
    height: FloatArray, sigma: FloatArray, measured: BoolArray, cell_m: float, params: MosaicParams
) -> tuple[FloatArray, FloatArray]:
    """Fill a DEM's interior holes and give them a σ that grows with their distance from data.

    Parameters
    ----------
    height, sigma : (H, W) float64, metres
        Fused heights and their σ (used on ``measured`` cells only).
    measured : (H, W) bool
    cell_m : float
        Cell size, metres.
    params : MosaicParams
        ``fill_max_hole_m``, ``fill_tension_cells``, ``fill_sigma_growth``.

    Returns
    -------
    height, sigma : (H, W) float64, metres
        Measured cells as given, filled holes from the completion's conservative fill (the
        nearest measured height smoothed, no slope carried across a hole, always solvable) with
        σ = sqrt(σ_nearest² + (growth·d)²), NaN elsewhere.
    """
    out_h = np.where(measured, height, np.nan)
    out_s = np.where(measured, sigma, np.nan)
    if not measured.any():
        return out_h, out_s
    region = fill_region(measured, params.fill_max_hole_m / cell_m)
    if not region.any():
        return out_h, out_s
    # Solve on the bounding box of the region and its rim only: the spline needs its boundary values.
    rows = np.flatnonzero(region.any(axis=1))
    cols = np.flatnonzero(region.any(axis=0))
    r0, r1 = max(rows[0] - 2, 0), min(rows[-1] + 3, region.shape[0])
    c0, c1 = max(cols[0] - 2, 0), min(cols[-1] + 3, region.shape[1])
    box = (slice(r0, r1), slice(c0, c1))
    filled = conservative_fill(np.nan_to_num(out_h[box]), measured[box], region[box], params.fill_tension_cells)
    out_h[box] = np.where(region[box], filled, out_h[box])
    distance, (ii, jj) = ndimage.distance_transform_edt(~measured, return_indices=True)
    nearest = np.where(measured, sigma, 0.0)[ii, jj]
    grown = np.sqrt(nearest**2 + (params.fill_sigma_growth * distance * cell_m) ** 2)
    out_s = np.where(region, grown, out_s)
    return out_h, out_s
