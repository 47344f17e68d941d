"""A DEM job: ``print_dem_job(dem, ctx)`` prints a DEM and writes every file and the report.

The DEM comes fused from many stereo pairs (:mod:`services.worker.pipeline.mosaic`) or uploaded
(:func:`services.worker.prepare.load_dem`).  Like :func:`~services.worker.pipeline.run.reconstruct`,
this module owns stage order, progress, cancellation at stage boundaries and timing (with
``run``'s stage helper and clock); the print is :func:`~services.worker.pipeline.printable.print_dem`,
the files :func:`~services.worker.pipeline.demfiles.write_dem_artifacts`, the report
:func:`~services.worker.pipeline.report.measure_dem`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from services.worker.pipeline import demfiles, printable, report
from services.worker.pipeline.export import PrintableFiles
from services.worker.pipeline.geometry.dem import Dem
from services.worker.pipeline.resources import StageClock
from services.worker.pipeline.run import RunContext, _stage
from shared.report import MetricsReport

__all__ = ["print_dem_job"]


def print_dem_job(
    dem: Dem,
    ctx: RunContext,
    *,
    source: dict[str, Any] | None = None,
    extra_sections: Mapping[str, Any] | Callable[[Mapping[str, Any]], Mapping[str, Any]] | None = None,
) -> MetricsReport:
    """Print a DEM, write its files into ``ctx.out_dir`` and return the report.

    Parameters
    ----------
    dem : Dem
        Heights in metres on (e, n) cells with per-cell sigma, sample count and measured flag.
    ctx : RunContext
        ``options`` (footprint, region, print size, base, exaggeration, formats), ``params``,
        ``out_dir``, progress and cancellation.
    source : dict, optional
        Provenance (mission, sol, pairs' clocks, an upload's file name) for the report and headers.
    extra_sections : dict or callable, optional
        Report sections computed by the caller, added as given; or a function of the measured
        sections returning them (a mosaic's ``mosaic`` section, completed with the printed top's
        figures), so the report is assembled and written once.

    Returns
    -------
    MetricsReport
        Sections ``options``, ``dem``, ``printable`` (with ``measured_fraction`` and the top's
        sigma), ``artifacts``, ``resources`` and the extras; also written to ``metrics.json``.
        Files: ``dem.tif``, ``printable.<ext>`` per format, ``uncertainty.ply``/``.obj``,
        ``preview.png``, ``metrics.json``.

    Raises
    ------
    PipelineError
        The DEM or the options cannot make a print (``region_outside_data``,
        ``degenerate_geometry``, ``not_printable``, ...); ``CancelledError`` when cancelled.
    """
    ctx.out_dir.mkdir(parents=True, exist_ok=True)
    clock, options = StageClock(), ctx.options
    with _stage(ctx, clock, "printable"):
        printed = printable.print_dem(
            dem, ctx.params.printing, footprint=options.footprint, region=options.region,
            print_size_mm=options.print_size_mm, base_thickness_mm=options.base_thickness_mm,
            vertical_exaggeration=options.vertical_exaggeration,
        )  # fmt: skip
    with _stage(ctx, clock, "export"):
        header = dem_header(dem, options.footprint.value, options.vertical_exaggeration, source)
        files = PrintableFiles(printed.mesh, options.formats, header, report.file_metadata(header))
        artifacts = demfiles.write_dem_artifacts(ctx.out_dir, dem, files)
    with _stage(ctx, clock, "metrics"):
        sections = report.measure_dem(dem, options, printed, source)
        sections.update((extra_sections(sections) if callable(extra_sections) else extra_sections) or {})
    with _stage(ctx, clock, "preview"):
        from services.worker.pipeline import preview

        title = _title(dem, options.footprint.value, source)
        inferred = sections["printable"]["inferred_fraction"]
        preview.render_preview(printed.mesh, ctx.out_dir / "preview.png", title=title, inferred_fraction=inferred)
    result = report.assemble(sections, [*artifacts, "preview.png"], clock.report())
    report.write(ctx.out_dir / "metrics.json", result)
    ctx.progress("done", 1.0)
    return result


def dem_header(dem: Dem, footprint: str, exaggeration: float, source: dict[str, Any] | None) -> list[str]:
    """OBJ / 3MF header lines of a DEM print: units, the DEM's grid and frame, provenance."""
    lines = [
        "marsprint terrain model (units: millimetres)",
        f"printed from a DEM: {dem.shape[1]}x{dem.shape[0]} cells of {dem.cell_m:.4g} m, frame {dem.frame}; "
        f"footprint={footprint} vertical_exaggeration={exaggeration}",
        "vertex colours: observed = measured; inferred = filled in (approximation)",
    ]
    if source is not None:
        lines += report.source_lines(source, credit=bool(source.get("mission")))
    return lines


def _title(dem: Dem, footprint: str, source: dict[str, Any] | None) -> str:
    where = f"sol {source['sol']} · " if source is not None and "sol" in source else ""
    return f"{where}DEM {dem.cell_m * 100:.3g} cm cells → footprint {footprint}"
