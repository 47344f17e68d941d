"""Terrain from many views: pairs' points in one frame, fused into an uncertainty-weighted DEM.

Modules, one concern each: ``frames`` (camera → rover → site, and which pairs share a frame),
``points`` (one pair's points with range σ, the depth cut from the print tolerance),
``fuse`` (σ-weighted robust heights per cell), ``fill`` (interior holes, σ growing with
distance), ``overlap`` (cross-pair agreement, measured fraction and σ of the top) and ``job``
(the multi-view job and its report section).
"""

from __future__ import annotations

from services.worker.pipeline.mosaic.frames import common_frame
from services.worker.pipeline.mosaic.fuse import fuse
from services.worker.pipeline.mosaic.job import PairFailure, fuse_and_print, mosaic_section, reconstruct_mosaic
from services.worker.pipeline.mosaic.points import pair_points

__all__ = [
    "PairFailure",
    "common_frame",
    "fuse",
    "fuse_and_print",
    "mosaic_section",
    "pair_points",
    "reconstruct_mosaic",
]
