"""Fused cells that stand out of the ground around them by more than any rock can: mismatches, not terrain.

A per-cell robust median rejects a minority of wrong samples, and :func:`~.fuse.isolated_outliers`
checks cells too sparse to check themselves; neither sees a *cluster* of mismatched samples
that fills a patch of cells on its own (a matcher locking onto the wrong texture where the
true ground was not seen: synthetic Navcam pairs show patches of ~0.5 m floating 2 m up, in
front of the camera).  Rocks are about half as tall as they are wide, so a cell more than
``relief_max_m`` above or below the median of the ``relief_window_m`` square around it is no
rock: it is flagged, and its samples leave the coarse levels too.
"""

from __future__ import annotations

import warnings

import numpy as np

from services.worker.pipeline.params_mosaic import MosaicParams
from services.worker.pipeline.types import BoolArray, FloatArray

__all__ = ["relief_outliers"]


def relief_outliers(height: FloatArray, cell_m: float, params: MosaicParams) -> BoolArray:
    """Cells farther than ``relief_max_m`` from the median height of the square around them.

    The median is taken over blocks of about a third of ``relief_window_m`` (each block's
    median of its cells), then over the 3 × 3 blocks around a cell's block: a window of about
    ``relief_window_m`` at a cost linear in the grid.

    Parameters
    ----------
    height : (H, W) float64, metres
        Fused heights, NaN where empty.
    cell_m : float
        Cell edge, metres.
    params : MosaicParams
        ``relief_window_m``, ``relief_max_m``.

    Returns
    -------
    (H, W) bool
    """
    h, w = height.shape
    b = max(1, int(round(params.relief_window_m / (3.0 * cell_m))))
    hp, wp = -(-h // b) * b, -(-w // b) * b
    padded = np.pad(height, ((0, hp - h), (0, wp - w)), constant_values=np.nan)
    blocks = padded.reshape(hp // b, b, wp // b, b).transpose(0, 2, 1, 3).reshape(hp // b, wp // b, b * b)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN blocks hold no data: NaN median
        block_median = np.nanmedian(blocks, axis=2)
        around = np.pad(block_median, 1, constant_values=np.nan)
        bh, bw = block_median.shape
        stack = [around[1 + di : 1 + di + bh, 1 + dj : 1 + dj + bw] for di in (-1, 0, 1) for dj in (-1, 0, 1)]
        reference = np.nanmedian(np.stack(stack), axis=0)
    ref = reference[(np.arange(h) // b)[:, None], (np.arange(w) // b)[None, :]]
    with np.errstate(invalid="ignore"):
        out = np.abs(height - ref) > params.relief_max_m
    return np.asarray(out & np.isfinite(height), dtype=bool)
