"""``marsprint demo``: the embedded synthetic Mars scene, end to end, scored against its truth."""

from __future__ import annotations

import argparse
from pathlib import Path

from services.worker.cli import imports_without_gc
from services.worker.cli.common import output_dir, print_summary, stderr_progress
from services.worker.cli.options import add_job_options, learned_from_args, options_from_args
from shared.config import get_settings


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``demo`` command."""
    p = sub.add_parser(
        "demo",
        help="generate the synthetic Mars scene and run it end to end",
        description="Generate a synthetic Mars stereo pair with known geometry, reconstruct it, and "
        "report errors against the ground truth (metrics.json → ground_truth).",
    )
    p.add_argument("-o", "--out", type=Path, default=Path("out/demo"), help="output directory")
    p.add_argument("--seed", type=int, default=0, help="scene seed")
    add_job_options(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    with imports_without_gc(freeze=True):
        from services.worker import prepare
        from services.worker.pipeline import run, synth

    settings = get_settings()
    options = options_from_args(args)
    out = output_dir(args.out)
    progress = stderr_progress()
    progress("synthesising scene", 0.0)
    scene = synth.make_scene(args.seed)
    synth.write_scene(scene, out / "scene")
    job = run.RunInput(
        left=scene.left,
        right=scene.right,
        calibration=scene.calib,
        up=scene.up,
        ground_truth=run.GroundTruth(scene.disparity_gt, scene.surface_vertices, scene.surface_faces),
        scene={"seed": args.seed, **scene.info},
    )
    ctx = prepare.run_context(settings, options, out, progress=progress, learned=learned_from_args(args, settings))
    print_summary(run.reconstruct(job, ctx), out)
    return 0
