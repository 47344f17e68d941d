"""``marsprint print-dem``: a GeoTIFF DEM (an orbital terrain model, a ``dem.tif``) to printable files."""

from __future__ import annotations

import argparse
from pathlib import Path

from services.worker.cli.common import print_summary
from services.worker.cli.options import add_print_options, job_context


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``print-dem`` command."""
    p = sub.add_parser(
        "print-dem",
        help="print a GeoTIFF DEM (e.g. an orbital terrain model) over a region",
        description="Read a one-band GeoTIFF DEM in metres (or a dem.tif marsprint wrote), cut the footprint "
        "(--region E_MIN,E_MAX,N_MIN,N_MAX in the file's coordinates, or --footprint), and write the "
        "printable files, dem.tif, the uncertainty meshes, preview.png and metrics.json.",
    )
    p.add_argument("dem", type=Path, help="GeoTIFF DEM: heights in metres, square cells in metres")
    p.add_argument("-o", "--out", required=True, type=Path, help="output directory")
    add_print_options(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from services.worker import prepare
    from services.worker.pipeline import dem_job

    settings, ctx = job_context(args)
    ctx.progress("reading DEM", 0.0)
    dem = prepare.load_dem(args.dem, max_pixels=settings.max_image_pixels)
    report = dem_job.print_dem_job(dem, ctx, source={"dem_file": args.dem.name})
    print_summary(report, ctx.out_dir)
    return 0
