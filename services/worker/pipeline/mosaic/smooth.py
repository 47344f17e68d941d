"""σ-aware, edge-preserving smoothing of a fused DEM's measured heights.

Fused heights carry noise of about their σ from cell to cell; the discrete Laplacian of the
printed top amplifies exactly that cell-to-cell noise, so an unsmoothed top prints rougher than
the ground.  Each pass replaces a measured cell's height by a weighted mean over its 3 × 3
measured neighbourhood:

* **spatial** weights of the binomial kernel (1-2-1), the smallest low-pass that removes the
  checkerboard the Laplacian sees most;
* **inverse variance** 1/σ_q²: a well-measured cell barely moves, a noisy one is pulled towards
  its neighbours;
* **range** weight exp(−d² / (2 k² (σ_p² + σ_q²))), d the height difference: neighbours that
  differ by less than their combined σ are averaged (they may well be the same ground), a
  difference many σ wide is real relief (a rock's edge) and is left alone.

A symmetric kernel leaves planes unchanged, so slopes are kept; only curvature within the
noise is smoothed.  σ is left as fused (the neighbours' errors are correlated along stereo rays,
so the mean's error does not shrink as for independent samples): an upper bound, still honest.
"""

from __future__ import annotations

import numpy as np

from services.worker.pipeline.params_mosaic import MosaicParams
from services.worker.pipeline.types import BoolArray, FloatArray

__all__ = ["sigma_smooth"]

#: Binomial 3 × 3 weights by offset: centre 4, edge neighbours 2, diagonal ones 1 (÷ 16).
_OFFSETS = [(di, dj, (2 - abs(di)) * (2 - abs(dj))) for di in (-1, 0, 1) for dj in (-1, 0, 1)]


def sigma_smooth(height: FloatArray, sigma: FloatArray, measured: BoolArray, params: MosaicParams) -> FloatArray:
    """Smooth the measured heights where neighbours agree within their σ; keep steps larger than that.

    Parameters
    ----------
    height : (H, W) float64, metres
        Fused heights (read on ``measured`` cells only).
    sigma : (H, W) float64, metres
        Their 1-σ (> 0 on measured cells).
    measured : (H, W) bool
    params : MosaicParams
        ``smooth_passes`` (0: heights returned as given), ``smooth_range_k`` (k above).

    Returns
    -------
    (H, W) float64, metres
        Measured cells smoothed, every other cell as given.
    """
    out = np.array(height, dtype=np.float64, copy=True)
    if params.smooth_passes == 0 or not measured.any():
        return out
    ok = np.asarray(measured, dtype=bool) & np.isfinite(height) & np.isfinite(sigma) & (sigma > 0)
    var = np.where(ok, np.asarray(sigma, dtype=np.float64) ** 2, np.inf)
    k2 = 2.0 * params.smooth_range_k**2
    h, w = out.shape
    for _ in range(params.smooth_passes):
        z = np.pad(np.where(ok, out, 0.0), 1)
        v = np.pad(var, 1, constant_values=np.inf)
        acc, norm = np.zeros((h, w)), np.zeros((h, w))
        for di, dj, g in _OFFSETS:
            zq = z[1 + di : 1 + di + h, 1 + dj : 1 + dj + w]
            vq = v[1 + di : 1 + di + h, 1 + dj : 1 + dj + w]
            with np.errstate(invalid="ignore", over="ignore"):
                wq = g / vq * np.exp(-((zq - out) ** 2) / (k2 * (var + vq)))
            wq = np.where(np.isfinite(vq) & ok, wq, 0.0)
            acc += wq * zq
            norm += wq
        out = np.where(ok & (norm > 0), acc / np.where(norm > 0, norm, 1.0), out)
    return out
