"""Fusion of many pairs' points into one DEM: σ-weighted robust heights per cell.

Why each step is there:

* **Height σ, not range σ.**  A point's error lies along its viewing ray.  Its vertical part is
  σ_r·|sin(elevation)| — small for a far, grazing ray — but its horizontal part moves the
  sample into another cell, which on sloped ground (a rock flank) is a height error too:
  σ_h² = σ_r²·(r_u² + s²·(1 − r_u²)) with s the ``slope_factor``.  Weighting by 1/σ_h² lets
  near, steep rays win over far, grazing ones wherever both reach a cell: far rays cannot smear
  rocks radially.
* **Weighted median, then rejection.**  Each cell's weighted median is robust to a minority of
  wrong samples (another view's mismatch, a ray past a rock's silhouette); samples farther than
  ``outlier_k``·σ from it are dropped and the rest averaged with 1/σ² weights.  A cell losing
  most of its weight that way has samples that disagree: it is left to the fill.
* **Correlated samples.**  One pair's samples in a cell share matching windows: their spread
  counts once per pair, not once per sample, in the cell's σ.
* **Clusters of mismatches** standing out of the ground by more than a rock can
  (:mod:`.relief`) are not measured and their samples leave the coarse levels.
* **Coarse levels** measure cells the fine grid leaves empty; their σ grows with the distance
  to the nearest sample, as a fill's does.
* **Smoothing** (:mod:`.smooth`): measured heights averaged where neighbours agree within their
  σ, so the print's top is not rougher than the ground; steps of many σ are kept.
* **Measured** means a fused σ within the print tolerance at print scale.
* **Cell size** from the print resolution (``cell_print_mm``), grown until cells hold enough
  samples (``min_cell_samples``), capped at ``max_cells``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from services.worker.pipeline.geometry.dem import Dem, FramePoints
from services.worker.pipeline.mosaic.fill import fill_holes
from services.worker.pipeline.mosaic.frames import common_frame
from services.worker.pipeline.mosaic.points import print_scale_mm_per_m
from services.worker.pipeline.mosaic.relief import relief_outliers
from services.worker.pipeline.mosaic.smooth import sigma_smooth
from services.worker.pipeline.params_mosaic import MosaicParams
from services.worker.pipeline.types import FloatArray, IntArray
from shared.errors import InputError, NoValidDepthError

__all__ = ["CellStats", "cell_statistics", "choose_cell", "fuse", "height_sigma"]

#: JobOptions.print_size_mm's default, for callers fusing without a job (tests, benchmarks).
_DEFAULT_PRINT_MM = 120.0


@dataclass(frozen=True)
class CellStats:
    """Robust per-cell statistics of samples on a grid (flat cell index ``i·W + j``)."""

    height: FloatArray  # (C,) metres, NaN where no sample survived
    sigma: FloatArray  # (C,) metres
    count: npt.NDArray[np.int32]  # (C,) inlier samples
    rejected_fraction: FloatArray  # (C,) weight share rejected, NaN where empty
    spread: FloatArray  # (C,) weighted variance of the inliers about their mean, m²
    inlier: np.ndarray  # (N,) bool, per sample


def height_sigma(points: FloatArray, sigma_range: FloatArray, centres: FloatArray, slope_factor: float) -> FloatArray:
    """1-σ height error of each sample from its range error and its ray's direction.

    Parameters
    ----------
    points : (N, 3) float64, metres, (e, n, u)
    sigma_range : (N,) float64, metres
        1-σ error along the viewing ray.
    centres : (N, 3) or (3,) float64, metres
        The camera centre each ray starts from.
    slope_factor : float
        Height error per metre of horizontal displacement (typical terrain slope).

    Returns
    -------
    (N,) float64, metres
        σ_r·sqrt(r_u² + s²·(1 − r_u²)), r_u the ray's vertical direction cosine.
    """
    ray = np.asarray(points, dtype=np.float64) - np.asarray(centres, dtype=np.float64)
    norm = np.linalg.norm(ray, axis=1)
    r_u = np.abs(ray[:, 2]) / np.maximum(norm, 1e-12)
    out: FloatArray = np.asarray(sigma_range, dtype=np.float64) * np.sqrt(r_u**2 + slope_factor**2 * (1.0 - r_u**2))
    return out


def choose_cell(points: FloatArray, scale_mm_per_m: float, params: MosaicParams) -> float:
    """DEM cell size, metres: the print resolution, grown until the median occupied cell has enough samples.

    Where the data is sparser than that (the far field), :func:`fuse` measures on coarser
    levels of the same grid instead of leaving a speckle of empty cells.

    Parameters
    ----------
    points : (N, 3) float64, metres, (e, n, u)
    scale_mm_per_m : float
        Print scale.
    params : MosaicParams
        ``cell_print_mm``, ``min_cell_samples``, ``max_cells``.

    Returns
    -------
    float
        Cell edge, metres.
    """
    cell = params.cell_print_mm / scale_mm_per_m
    lo, hi = points[:, :2].min(axis=0), points[:, :2].max(axis=0)
    span = np.maximum(hi - lo, 1e-9)
    cell = max(cell, float(np.sqrt(span[0] * span[1] / params.max_cells)))
    for _ in range(40):
        keys = np.floor((points[:, :2] - lo) / cell).astype(np.int64)
        _, counts = np.unique(keys[:, 1] * (int(span[0] // cell) + 2) + keys[:, 0], return_counts=True)
        if float(np.median(counts)) >= params.min_cell_samples:
            break
        cell *= 1.25
    return float(cell)


def cell_statistics(
    cells: IntArray,
    heights: FloatArray,
    sigma: FloatArray,
    n_cells: int,
    params: MosaicParams,
    views: IntArray | None = None,
) -> CellStats:
    """Robust σ-weighted height of every cell: weighted median, rejection, weighted mean.

    Parameters
    ----------
    cells : (N,) int64
        Flat cell index of each sample, in [0, n_cells).
    heights : (N,) float64, metres
    sigma : (N,) float64, metres
        1-σ height error of each sample (> 0).
    n_cells : int
    params : MosaicParams
        ``outlier_k``, ``spread_floor_m``.
    views : (N,) int64, optional
        Which pair each sample comes from.  Samples of one pair in one cell are neighbouring
        pixels that share their matching windows, so their errors are correlated: the spread
        is divided by the number of pairs among the inliers, not by the sample count (two
        pairs that see a rock from two sides disagree by more than either's samples scatter).

    Returns
    -------
    CellStats
        σ² = 1/Σw + (weighted spread of the inliers)/n, n the effective sample count (the
        number of pairs with ``views``): the mean's error, widened where the samples scatter
        more than their own σ says.
    """
    w = 1.0 / np.maximum(sigma, 1e-9) ** 2
    order = np.lexsort((heights, cells))
    c_s, h_s, w_s = cells[order], heights[order], w[order]
    csum = np.cumsum(w_s)
    total = np.bincount(cells, weights=w, minlength=n_cells)
    first = np.searchsorted(c_s, np.arange(n_cells), side="left")
    before = np.where(first > 0, csum[np.maximum(first - 1, 0)], 0.0)
    occupied = total > 0
    median = np.full(n_cells, np.nan)
    pick = np.searchsorted(csum, before[occupied] + 0.5 * total[occupied], side="left")
    median[occupied] = h_s[np.minimum(pick, h_s.size - 1)]
    dev = np.abs(heights - median[cells])
    inlier = dev <= params.outlier_k * np.sqrt(sigma**2 + params.spread_floor_m**2)
    wi = np.where(inlier, w, 0.0)
    sw = np.bincount(cells, weights=wi, minlength=n_cells)
    sw2 = np.bincount(cells, weights=wi**2, minlength=n_cells)
    swh = np.bincount(cells, weights=wi * heights, minlength=n_cells)
    count = np.bincount(cells, weights=inlier.astype(np.float64), minlength=n_cells).astype(np.int32)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = swh / sw
        spread = np.bincount(cells, weights=wi * (heights - mean[cells]) ** 2, minlength=n_cells) / sw
        n_eff = sw**2 / sw2
        if views is not None:
            pairs = np.unique(cells[inlier] * (int(views.max()) + 1) + views[inlier]) // (int(views.max()) + 1)
            n_eff = np.minimum(n_eff, np.bincount(pairs, minlength=n_cells))
        sig = np.sqrt(1.0 / sw + spread / n_eff)
        rejected = np.where(occupied, 1.0 - sw / total, np.nan)
    mean[sw <= 0] = np.nan
    sig[sw <= 0] = np.nan
    return CellStats(mean, sig, count, rejected, spread, inlier)


def fuse(pairs: Sequence[FramePoints], params: MosaicParams, *, print_size_mm: float = _DEFAULT_PRINT_MM) -> Dem:
    """Fuse pairs' points into one DEM with per-cell σ, count and measured flag, holes filled.

    Parameters
    ----------
    pairs : sequence of FramePoints
        One or more pairs; brought into one frame by :func:`~.frames.common_frame`.
    params : MosaicParams
    print_size_mm : float
        The print's longest side: sets the print scale, hence the cell and the measured tolerance.

    Returns
    -------
    Dem
        Heights in metres (u) on an (e, n) grid of the common frame; ``measured`` cells fused from
        samples within tolerance; interior holes filled with σ growing with the distance to the
        nearest measured cell (``measured`` False, ``count`` 0); NaN outside the data.

    Raises
    ------
    MosaicFrameError
        The pairs share no frame.
    NoValidDepthError
        No points at all.
    """
    if not pairs:
        raise InputError("fusion needs at least one stereo pair")
    pairs = common_frame(pairs)
    pts = np.concatenate([np.asarray(p.points, dtype=np.float64) for p in pairs])
    if pts.shape[0] == 0:
        raise NoValidDepthError("the pairs hold no points to fuse")
    centres = np.concatenate([np.broadcast_to(p.camera_center, (len(p.points), 3)) for p in pairs])
    sig_r = np.concatenate([np.asarray(p.sigma, dtype=np.float64) for p in pairs])
    sig_h = height_sigma(pts, sig_r, centres, params.slope_factor)
    scale = print_scale_mm_per_m(pts, print_size_mm, params)
    cell = choose_cell(pts, scale, params)
    origin, shape, flat = grid_index(pts, cell)
    views = np.concatenate([np.full(len(p.points), k, dtype=np.int64) for k, p in enumerate(pairs)])
    stats = cell_statistics(flat, pts[:, 2], sig_h, shape[0] * shape[1], params, views)
    height = stats.height.reshape(shape)
    sigma = stats.sigma.reshape(shape)
    count = stats.count.reshape(shape)
    agree = np.nan_to_num(stats.rejected_fraction.reshape(shape), nan=1.0) <= params.max_rejected_fraction
    measured = np.isfinite(height) & agree & (sigma * scale <= params.measured_sigma_mm)
    measured &= ~isolated_outliers(height, sigma, count, params)
    floating = relief_outliers(height, cell, params)
    measured &= ~floating
    # Samples lie anywhere in their cell, not at its centre: on a slope g that is g·cell/sqrt(6)
    # of height (a uniform offset over a square), which few samples do not average away.
    gy, gx = np.gradient(height, cell)
    slope = np.nan_to_num(np.hypot(gx, gy), nan=0.0)
    sigma = np.sqrt(sigma**2 + (slope * cell) ** 2 / 6.0 / np.maximum(count, 1))
    measured &= sigma * scale <= params.measured_sigma_mm
    # Samples of floating cells are mismatches: they leave the coarse levels too.
    kept = ~floating.ravel()[flat]
    flat_k = flat[kept]
    i, j = np.divmod(flat_k, shape[1])
    # How far (cells) each cell is from a cell holding any sample: a coarse level fills no farther.
    gap = ndimage.distance_transform_edt(np.bincount(flat_k, minlength=shape[0] * shape[1]).reshape(shape) == 0)
    for level in range(1, params.coarse_levels + 1):
        if 2**level * cell * scale > params.coarse_max_print_mm:
            break
        _coarse_level(
            i, j, pts[kept, 2], sig_h[kept], 2**level, scale, params, (height, sigma, count, measured), (gap, cell)
        )
    height = sigma_smooth(height, sigma, measured, params)
    filled_h, filled_s = fill_holes(height, sigma, measured, cell, params)
    counts: npt.NDArray[np.int32] = np.where(measured, count, 0).astype(np.int32)
    return Dem(filled_h, filled_s, counts, measured, origin, float(cell), pairs[0].frame)


def _coarse_level(
    i: IntArray,
    j: IntArray,
    heights: FloatArray,
    sigma_h: FloatArray,
    factor: int,
    scale: float,
    params: MosaicParams,
    grids: tuple[FloatArray, FloatArray, npt.NDArray[np.int32], npt.NDArray[np.bool_]],
    gap: tuple[FloatArray, float],
) -> None:
    """Measure still-unmeasured cells on a grid ``factor`` times coarser (in place).

    Coarse cells of enough agreeing samples are interpolated bilinearly (between their centres,
    over the valid ones) to the unmeasured fine cells within half a coarse cell of a sample
    (``gap_m``: each fine cell's distance to the nearest cell holding one); the σ adds the
    samples' spread within the coarse cell (the relief the coarse cell cannot resolve) to the
    coarse mean's own, and grows with that distance as a fill's does (``fill_sigma_growth``):
    the samples were taken where the ground was seen, and a gap between them (a rock's range
    shadow) may lie lower or higher than their plane.  So sparse far-field data is measured
    honestly coarse, without terraces.
    """
    height, sigma, count, measured = grids
    gap_cells, cell = gap
    h, w = height.shape
    ch, cw = -(-h // factor), -(-w // factor)
    stats = cell_statistics((i // factor) * cw + (j // factor), heights, sigma_h, ch * cw, params)
    fine_sigma = np.sqrt(stats.sigma**2 + np.nan_to_num(stats.spread, nan=np.inf))
    ok = (
        (stats.count >= params.min_cell_samples)
        & (np.nan_to_num(stats.rejected_fraction, nan=1.0) <= params.max_rejected_fraction)
        & (fine_sigma * scale <= params.measured_sigma_mm)
    )
    coarse_ok = ok.reshape(ch, cw)[(np.arange(h) // factor)[:, None], (np.arange(w) // factor)[None, :]]
    want = ~measured & (gap_cells <= 0.5 * factor) & coarse_ok
    fi, fj = np.nonzero(want)
    if fi.size == 0:
        return
    # Fine-cell centres in coarse-cell units, and their four surrounding coarse centres.
    y, x = (fi + 0.5) / factor - 0.5, (fj + 0.5) / factor - 0.5
    y0, x0 = np.floor(y).astype(np.int64), np.floor(x).astype(np.int64)
    acc_h, acc_s, acc_w = np.zeros(fi.size), np.zeros(fi.size), np.zeros(fi.size)
    for dy in (0, 1):
        for dx in (0, 1):
            ci, cj = y0 + dy, x0 + dx
            inside = (ci >= 0) & (ci < ch) & (cj >= 0) & (cj < cw)
            idx = np.clip(ci, 0, ch - 1) * cw + np.clip(cj, 0, cw - 1)
            wgt = (1.0 - np.abs(y - ci)) * (1.0 - np.abs(x - cj)) * (inside & ok[idx])
            acc_h += wgt * np.nan_to_num(stats.height[idx])
            acc_s += wgt * np.nan_to_num(fine_sigma[idx])
            acc_w += wgt
    with np.errstate(invalid="ignore", divide="ignore"):
        new_sigma = np.hypot(acc_s / acc_w, params.fill_sigma_growth * cell * gap_cells[fi, fj])
    good = (acc_w > 1e-9) & (new_sigma * scale <= params.measured_sigma_mm)
    fi, fj = fi[good], fj[good]
    height[fi, fj] = acc_h[good] / acc_w[good]
    sigma[fi, fj] = new_sigma[good]
    count[fi, fj] = stats.count[(fi // factor) * cw + (fj // factor)]
    measured[fi, fj] = True


def isolated_outliers(
    height: FloatArray, sigma: FloatArray, count: npt.NDArray[np.int32], params: MosaicParams
) -> npt.NDArray[np.bool_]:
    """Cells of too few samples to check themselves that stand out of their neighbourhood.

    A cell with fewer than ``min_cell_samples`` samples cannot reject its own outlier (one
    mismatched sample is its own median), so it is compared with the median of its 5 × 5
    neighbourhood: more than ``outlier_k`` × max(its σ, the neighbourhood's robust spread,
    ``spread_floor_m``) away means the sample is wrong, not a rock (a rock spans cells that
    lift the spread with it).

    Returns
    -------
    (H, W) bool
    """
    out = np.zeros(height.shape, dtype=bool)
    ii, jj = np.nonzero(np.isfinite(height) & (count < params.min_cell_samples))
    if ii.size == 0:
        return out
    r = 2
    padded = np.pad(height, r, constant_values=np.nan)
    offsets = [(a, b) for a in range(-r, r + 1) for b in range(-r, r + 1) if (a, b) != (0, 0)]
    nb = np.stack([padded[ii + r + a, jj + r + b] for a, b in offsets], axis=1)  # (k, 24) neighbours
    enough = np.isfinite(nb).sum(axis=1) >= 6
    ii, jj, nb = ii[enough], jj[enough], nb[enough]
    med = np.nanmedian(nb, axis=1)
    mad = np.nanmedian(np.abs(nb - med[:, None]), axis=1)
    scale = np.fmax(np.fmax(np.nan_to_num(sigma[ii, jj], nan=0.0), 1.4826 * mad), params.spread_floor_m)
    out[ii, jj] = np.abs(height[ii, jj] - med) > params.outlier_k * scale
    return out


def grid_index(points: FloatArray, cell: float) -> tuple[FloatArray, tuple[int, int], IntArray]:
    """Grid covering the points' (e, n) extent: origin (cell [0, 0] centre), (H, W), flat index (N,)."""
    lo = np.floor(points[:, :2].min(axis=0) / cell) * cell
    j = np.floor((points[:, 0] - lo[0]) / cell).astype(np.int64)
    i = np.floor((points[:, 1] - lo[1]) / cell).astype(np.int64)
    shape = (int(i.max()) + 1, int(j.max()) + 1)
    origin = lo + 0.5 * cell
    return origin.astype(np.float64), shape, i * shape[1] + j
