"""The multi-view job: every pair's points, their fusion, the print of the fused DEM and its report.

:func:`reconstruct_mosaic` is the whole job in one process (the CLI, tests, benchmarks); the
service runs :func:`~.points.pair_points` per pair as separate tasks and :func:`fuse_and_print`
as their callback.  A pair that fails is reported (:class:`PairFailure`) and skipped; the job
fails only when every pair does.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from services.worker.pipeline.geometry.dem import Dem, FramePoints
from services.worker.pipeline.mosaic.fuse import fuse
from services.worker.pipeline.mosaic.overlap import overlap_disagreement, top_statistics
from services.worker.pipeline.mosaic.points import pair_points, print_scale_mm_per_m
from shared.errors import CancelledError, NoValidDepthError, PipelineError
from shared.report import MetricsReport, MosaicReport

if TYPE_CHECKING:
    from services.worker.pipeline.run import RunContext, RunInput

__all__ = ["PairFailure", "fuse_and_print", "mosaic_section", "reconstruct_mosaic"]


@dataclass(frozen=True)
class PairFailure:
    """A pair that could not be measured: its name, the error's code and detail."""

    pair_id: str
    code: str
    detail: str


def mosaic_section(
    pairs: Sequence[FramePoints], dem: Dem, ctx: RunContext, failures: Sequence[PairFailure] = ()
) -> MosaicReport:
    """Build the report's ``mosaic`` section: pairs, failures, the DEM's measurement and overlap agreement.

    Parameters
    ----------
    pairs : sequence of FramePoints
        The pairs fused into ``dem``.
    dem : Dem
    ctx : RunContext
        ``options.print_size_mm`` sets the print scale; ``params.mosaic`` the overlap statistics.
    failures : sequence of PairFailure

    Returns
    -------
    MosaicReport
    """
    params = ctx.params.mosaic
    finite = np.isfinite(dem.height)
    e, n = dem.cell_centres()
    ee, nn = np.meshgrid(e, n)
    cells = np.column_stack([ee[finite], nn[finite], np.zeros(int(finite.sum()))])
    scale = print_scale_mm_per_m(cells, ctx.options.print_size_mm, params) if cells.shape[0] >= 2 else 0.0
    top = top_statistics(dem, scale)
    overlap = overlap_disagreement(pairs, dem, params) if len(pairs) > 1 else {}
    return MosaicReport(
        pairs=[
            {
                "pair_id": p.pair_id,
                "points": int(p.points.shape[0]),
                "frame": p.frame,
                "stereo": {
                    k: p.info.get(k)
                    for k in (
                        "valid_disparity_fraction",
                        "median_sigma_px",
                        "median_sigma_m",
                        "stereo_method",
                        "tolerance_cut",
                        "residuals",
                    )
                },
                "source": p.info.get("source"),
            }
            for p in pairs
        ],  # fmt: skip
        failures=[{"pair_id": f.pair_id, "code": f.code, "detail": f.detail} for f in failures],
        frame=dem.frame,
        cell_m=dem.cell_m,
        dem_shape=list(dem.shape),
        scale_mm_per_m=scale,
        measured_fraction_top=top["measured_fraction"],
        sigma_top_mean_mm=top["sigma_mean_mm"],
        sigma_top_p95_mm=top["sigma_p95_mm"],
        sigma_top_mean_cm=top["sigma_mean_cm"],
        sigma_top_p95_cm=top["sigma_p95_cm"],
        dem_measured_fraction=top["measured_fraction"],
        overlap_cells=int(overlap.get("overlap_cells", 0)),
        overlap_disagreement_median_m=overlap.get("overlap_disagreement_median_m"),
        overlap_disagreement_p95_m=overlap.get("overlap_disagreement_p95_m"),
    )


def fuse_and_print(
    pairs: Sequence[FramePoints], ctx: RunContext, *, failures: Sequence[PairFailure] = ()
) -> MetricsReport:
    """Fuse the pairs into a DEM, print it (``dem_job.print_dem_job``) and add the ``mosaic`` section.

    Parameters
    ----------
    pairs : sequence of FramePoints
        The pairs that were measured (at least one).
    ctx : RunContext
        Options, parameters and ``out_dir`` (receives the print's files and ``metrics.json``).
    failures : sequence of PairFailure
        Pairs that failed before (reported, skipped).

    Returns
    -------
    MetricsReport
        The print's report with its ``mosaic`` section.

    Raises
    ------
    NoValidDepthError
        No pair to fuse (every pair failed: the detail names their codes).
    MosaicFrameError
        The pairs share no frame.
    """
    if not pairs:
        codes = ", ".join(f"{f.pair_id}: {f.code}" for f in failures) or "none given"
        raise NoValidDepthError(f"no stereo pair could be measured ({codes})", failures=[f.code for f in failures])
    if ctx.should_cancel():
        raise CancelledError("job cancelled before stage 'fusion'", stage="fusion")
    dem = fuse(pairs, ctx.params.mosaic, print_size_mm=ctx.options.print_size_mm)
    section = mosaic_section(pairs, dem, ctx, failures)
    source = _merged_source(pairs)
    from services.worker.pipeline.dem_job import print_dem_job

    def with_top(sections: Mapping[str, Any]) -> dict[str, Any]:
        # The print decides its top (footprint, region): its measured share and sigma are the top's.
        printed = sections["printable"]
        sig_mm, sig_cm = printed.get("sigma_top_mm") or {}, printed.get("sigma_top_cm") or {}
        top = {
            "measured_fraction_top": printed.get("measured_fraction"),
            "sigma_top_mean_mm": sig_mm.get("mean"),
            "sigma_top_p95_mm": sig_mm.get("p95"),
            "sigma_top_mean_cm": sig_cm.get("mean"),
            "sigma_top_p95_cm": sig_cm.get("p95"),
        }
        completed = section.model_copy(update={k: v for k, v in top.items() if v is not None})
        return {"mosaic": completed.model_dump(mode="json")}

    return print_dem_job(dem, ctx, source=source, extra_sections=with_top)


def _merged_source(pairs: Sequence[FramePoints]) -> dict[str, Any] | None:
    sources = [p.info.get("source") or {} for p in pairs]
    if not any(sources):
        return None
    first = dict(sources[0])
    first["pairs"] = [p.pair_id for p in pairs]
    return first


def reconstruct_mosaic(jobs: Sequence[RunInput], ctx: RunContext) -> MetricsReport:
    """Measure every pair, skip the failing ones, fuse and print the rest.

    Parameters
    ----------
    jobs : sequence of RunInput
        The pairs; ``source["pair_id"]`` names each (else ``source["sclk"]``, else its index).
    ctx : RunContext

    Returns
    -------
    MetricsReport
        With its ``mosaic`` section (pairs, failures, measured fraction, σ, overlap agreement).

    Raises
    ------
    PipelineError
        Every pair failed (``NoValidDepthError`` naming their codes), the pairs share no frame,
        or the print failed; ``CancelledError`` when cancelled.
    """
    measured: list[FramePoints] = []
    failures: list[PairFailure] = []
    for index, job in enumerate(jobs):
        pair_id = _pair_id(job, index)
        sub = replace(ctx, progress=_scaled(ctx, index, len(jobs)))
        try:
            measured.append(pair_points(job, sub, pair_id=pair_id))
        except CancelledError:
            raise
        except PipelineError as exc:
            failures.append(PairFailure(pair_id, exc.code, exc.detail))
    return fuse_and_print(measured, ctx, failures=failures)


def _pair_id(job: RunInput, index: int) -> str:
    source = job.source or {}
    for key in ("pair_id", "sclk"):
        if source.get(key) is not None:
            return str(source[key])
    return f"pair{index + 1}"


def _scaled(ctx: RunContext, index: int, total: int) -> Callable[[str, float], None]:
    # Pairs take the first 70 % of the job's progress, in equal shares.
    def progress(stage: str, fraction: float) -> None:
        ctx.progress(f"pair {index + 1}/{total}: {stage}", 0.7 * (index + fraction) / max(total, 1))

    return progress
