"""How well pairs agree where they overlap: per-pair cell heights on the fused grid, compared."""

from __future__ import annotations

from collections.abc import Sequence
from itertools import combinations
from typing import Any

import numpy as np

from services.worker.pipeline.geometry.dem import Dem, FramePoints
from services.worker.pipeline.mosaic.frames import common_frame
from services.worker.pipeline.mosaic.fuse import cell_statistics, height_sigma
from services.worker.pipeline.params_mosaic import MosaicParams

__all__ = ["overlap_disagreement", "top_statistics"]


def overlap_disagreement(pairs: Sequence[FramePoints], dem: Dem, params: MosaicParams) -> dict[str, Any]:
    """Cross-pair height differences in the cells two pairs both measured.

    Parameters
    ----------
    pairs : sequence of FramePoints
        The fused pairs (brought into the DEM's frame again here).
    dem : Dem
        Their fused DEM (its grid is reused).
    params : MosaicParams
        ``overlap_min_samples`` and the robust cell statistics' knobs.

    Returns
    -------
    dict
        ``overlap_cells`` (cells with ≥ 2 pairs), ``overlap_disagreement_median_m`` and
        ``overlap_disagreement_p95_m`` of |h_a − h_b| over every such cell and pair combination
        (None without overlap), ``overlap_area_m2``.
    """
    h, w = dem.shape
    per_pair = []
    for p in common_frame(pairs):
        pts = np.asarray(p.points, dtype=np.float64)
        j = np.rint((pts[:, 0] - dem.origin[0]) / dem.cell_m).astype(np.int64)
        i = np.rint((pts[:, 1] - dem.origin[1]) / dem.cell_m).astype(np.int64)
        inside = (i >= 0) & (i < h) & (j >= 0) & (j < w)
        if not inside.any():
            per_pair.append(np.full(h * w, np.nan))
            continue
        sig = height_sigma(pts[inside], np.asarray(p.sigma)[inside], np.asarray(p.camera_center), params.slope_factor)
        stats = cell_statistics(i[inside] * w + j[inside], pts[inside, 2], sig, h * w, params)
        per_pair.append(np.where(stats.count >= params.overlap_min_samples, stats.height, np.nan))
    diffs, cells = [], np.zeros(h * w, dtype=bool)
    for a, b in combinations(per_pair, 2):
        both = np.isfinite(a) & np.isfinite(b)
        diffs.append(np.abs(a - b)[both])
        cells |= both
    values = np.concatenate(diffs) if diffs else np.zeros(0)
    return {
        "overlap_cells": int(cells.sum()),
        "overlap_area_m2": float(cells.sum() * dem.cell_m**2),
        "overlap_disagreement_median_m": float(np.median(values)) if values.size else None,
        "overlap_disagreement_p95_m": float(np.percentile(values, 95)) if values.size else None,
    }


def top_statistics(dem: Dem, scale_mm_per_m: float, top: np.ndarray | None = None) -> dict[str, Any]:
    """Measured fraction and σ of a DEM's top (its finite cells, or the ``top`` (H, W) bool mask).

    Returns
    -------
    dict
        ``measured_fraction``, ``sigma_mean_mm`` / ``sigma_p95_mm`` at print scale and
        ``sigma_mean_cm`` / ``sigma_p95_cm`` real, over the top's cells (None when empty).
    """
    mask = np.isfinite(dem.height) if top is None else (np.asarray(top, dtype=bool) & np.isfinite(dem.height))
    if not mask.any():
        return {"measured_fraction": None, "sigma_mean_mm": None, "sigma_p95_mm": None,
                "sigma_mean_cm": None, "sigma_p95_cm": None}  # fmt: skip
    sig = dem.sigma[mask]
    sig = sig[np.isfinite(sig)]
    mean, p95 = (float(sig.mean()), float(np.percentile(sig, 95))) if sig.size else (float("nan"), float("nan"))
    return {
        "measured_fraction": float(dem.measured[mask].mean()),
        "sigma_mean_mm": mean * scale_mm_per_m,
        "sigma_p95_mm": p95 * scale_mm_per_m,
        "sigma_mean_cm": mean * 100.0,
        "sigma_p95_cm": p95 * 100.0,
    }
