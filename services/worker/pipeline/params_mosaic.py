"""Knobs of multi-view terrain (:mod:`~services.worker.pipeline.mosaic`), each default with its reason.

A sub-model of :class:`~services.worker.pipeline.params.PipelineParams` (``params.mosaic``),
kept in its own module so the parameters file stays readable.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class MosaicParams(BaseModel):
    """Points of many pairs in one frame, their depth cut and their fusion into a DEM."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    print_tolerance_mm: float = Field(
        0.5,
        gt=0,
        description="Keep a point while its 1-σ range error at print scale is ≤ 0.5 mm: a 0.4 mm nozzle "
        "and 0.2 mm layers cannot show less, and Navcam ranges stay within it to ~15 m on a 120 mm print "
        "(replaces the fixed 10 m / 25 m depth cut where camera models make depths metric).",
    )
    tolerance_rounds: int = Field(
        4,
        ge=1,
        description="Rounds of the tolerance cut: the print scale depends on the extent kept, which shrinks "
        "as far points go; the kept extent changes < 2 % after 3 rounds on rover pairs.",
    )
    extent_percentile: float = Field(
        1.0,
        description="The extent of a point set is taken between its 1st and 99th percentiles (per axis), so a "
        "few stray far points do not set the print scale.",
    )
    min_range_m: float = Field(
        0.5,
        description="Points nearer than 0.5 m to the left camera are the rover's own deck or a mismatch: a "
        "mast camera at 1.9 m sees no ground that close.",
    )
    cell_print_mm: float = Field(
        0.375,
        description="DEM cell at print scale, mm: the solid route's 320 cells over 120 mm, finer than a "
        "0.4 mm nozzle can show.",
    )
    min_cell_samples: int = Field(
        3,
        description="A cell with ≥ 3 samples checks itself (a weighted median and a spread need three); "
        "fewer are checked against their neighbours, coarse levels need 3, and the DEM cell grows (×1.25) from "
        "the print resolution until the median occupied cell holds 3.",
    )
    coarse_levels: int = Field(
        4,
        ge=0,
        description="Cells too sparse to measure at the DEM's cell are measured on grids 2, 4, 8 and 16 times "
        "coarser: a Navcam's far rows are metres apart on the ground, so the far field would otherwise be a "
        "speckle of empty cells (sol-395 pairs at 3.6 cm: 45 % of the data's outline measured).",
    )
    max_cells: int = Field(
        1_000_000,
        description="Largest DEM (cells): 1000 × 1000 is 8 MB per grid, far finer than any print resolves.",
    )
    slope_factor: float = Field(
        0.3,
        description="Height error from a sample's horizontal displacement along its ray, per metre: terrain "
        "slopes of ~17° (rock flanks, crater walls) turn a far point's range error into height error.",
    )
    outlier_k: float = Field(
        3.0,
        description="A sample farther than 3 σ (its own, with the cell's spread floor) from its cell's "
        "weighted median is rejected (cross-view outliers, radially smeared far rays).",
    )
    spread_floor_m: float = Field(
        0.01,
        description="Floor (m) of the rejection scale: sub-centimetre relief inside a cell is real, not an outlier.",
    )
    max_rejected_fraction: float = Field(
        0.5,
        description="A cell losing more than half its sample weight to rejection has samples that disagree "
        "(a rock edge seen from two sides, a streak): it is not measured, the fill decides it.",
    )
    measured_sigma_mm: float = Field(
        0.5,
        description="A cell is measured while its fused 1-σ height at print scale is ≤ 0.5 mm (the print "
        "tolerance above).",
    )
    fill_max_hole_m: float = Field(
        2.0,
        description="Interior holes up to 2 m across are filled (the shadow of a rock at 10 m); larger empty "
        "areas stay outside the data.",
    )
    fill_tension_cells: float = Field(
        8.0,
        description="Smoothing length λ of the hole fill, cells: what is carried d cells into a hole is "
        "smoothed over sqrt(λ·d) (the completion's conservative fill), so seams between rims vanish.",
    )
    fill_sigma_growth: float = Field(
        0.2,
        description="An inferred cell's σ grows by 0.2 m per metre from the nearest measurement: the fill "
        "carries no slope across a hole, and rocky ground slopes ~11° (1 in 5) over a metre (synthetic "
        "rock fields: 0.1 left 23 % of filled cells outside 2σ).",
    )
    coarse_max_print_mm: float = Field(
        6.0,
        description="No coarse level wider than 6 mm at print scale: beyond that a cell averages away "
        "rocks a print shows (a 30 cm rock is 3 mm on a 120 mm print of 12 m), and its σ is no longer "
        "honest on rocky ground.",
    )
    relief_window_m: float = Field(
        1.0,
        gt=0,
        description="A fused cell is compared with the median height of the 1 m square around it: twice the "
        "largest near-field boulder (30–60 cm), so a rock's own cells never make up that median.",
    )
    relief_max_m: float = Field(
        1.0,
        gt=0,
        description="A cell more than 1 m above or below that median is a cluster of mismatches, not terrain: "
        "rocks stand about half as tall as they are wide, so nothing within a 1 m square rises 1 m out of it "
        "(synthetic Navcam pairs: mismatched patches floating 2 m up).",
    )
    smooth_passes: int = Field(
        2,
        ge=0,
        description="Passes of the σ-aware smoothing of the fused heights (3 × 3 binomial, inverse-variance and "
        "range weighted): fused cells scatter by their σ from cell to cell, which the printed top's Laplacian "
        "amplifies; two passes spread a cell over ~1.4 cells, below a rock's width on every DEM cell used; 0 keeps "
        "the fused heights.",
    )
    smooth_range_k: float = Field(
        4.0,
        gt=0,
        description="Neighbours differing by many combined σ are taken for real relief and barely averaged "
        "(weight exp(−d²/(2·k²·(σ_p² + σ_q²))): 0.88 at 2σ, 0.14 at 8σ, 0.002 at 14σ), so rock edges (tens of "
        "cm against σ of mm) stay sharp; k = 2 left the top as rough as unsmoothed on dev seeds (an iterated "
        "narrow range kernel cuts noise into terraces).",
    )
    overlap_min_samples: int = Field(
        2,
        description="A cell counts for the cross-pair disagreement when each of two pairs put ≥ 2 samples in it.",
    )
