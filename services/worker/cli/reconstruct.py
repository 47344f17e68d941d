"""``marsprint reconstruct``: a stereo pair (+ calibration or camera models) to printable files."""

from __future__ import annotations

import argparse
from pathlib import Path

from services.worker.cli import imports_without_gc
from services.worker.cli.common import print_summary
from services.worker.cli.options import add_job_options, job_context
from shared.errors import InputError


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``reconstruct`` command."""
    p = sub.add_parser(
        "reconstruct",
        help="reconstruct a printable model from a stereo pair",
        description="Stereo matching → depth → point cloud → completion → printable solid, with a "
        "metrics report. Give a rectified pair with --calibration, or raw rover frames with "
        "--left-model/--right-model (CAHV/CAHVOR/CAHVORE) to rectify first.",
    )
    p.add_argument("--left", required=True, type=Path, help="left image (PNG/JPEG/TIFF)")
    p.add_argument("--right", required=True, type=Path, help="right image")
    p.add_argument("--calibration", type=Path, help="calibration JSON (fx, fy, cx, cy, baseline_m, width, height)")
    p.add_argument("--left-model", type=Path, help="left camera model (API record JSON, PDS3 label, model JSON)")
    p.add_argument("--right-model", type=Path, help="right camera model")
    p.add_argument("-o", "--out", required=True, type=Path, help="output directory")
    add_job_options(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    with imports_without_gc(freeze=True):
        from services.worker import prepare
        from services.worker.pipeline import run

    settings, ctx = job_context(args)
    models = (args.left_model, args.right_model)
    if any(m is not None for m in models):
        if None in models:
            raise InputError("--left-model and --right-model go together")
        if args.calibration is not None:
            raise InputError("give either --calibration or --left-model/--right-model, not both")
        job = prepare.load_raw_pair(args.left, args.right, args.left_model, args.right_model, settings)
    else:
        job = prepare.load_pair(args.left, args.right, args.calibration, settings)
    print_summary(run.reconstruct(job, ctx), ctx.out_dir)
    return 0
