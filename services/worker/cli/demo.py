"""``marsprint demo``: the embedded synthetic Mars scene, end to end, scored against its truth."""

from __future__ import annotations

import argparse
from pathlib import Path

from services.worker.cli import imports_without_gc
from services.worker.cli.common import print_summary
from services.worker.cli.options import add_job_options, job_context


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
        # job_context uses prepare; loaded here so the freeze covers it too.
        from services.worker import prepare  # noqa: F401
        from services.worker.pipeline import run, synth

    _, ctx = job_context(args)
    ctx.progress("synthesising scene", 0.0)
    scene = synth.make_scene(args.seed)
    synth.write_scene(scene, ctx.out_dir / "scene")
    job = run.RunInput(
        left=scene.left,
        right=scene.right,
        calibration=scene.calib,
        up=scene.up,
        ground_truth=run.GroundTruth(scene.disparity_gt, scene.surface_vertices, scene.surface_faces),
        scene={"seed": args.seed, **scene.info},
    )
    print_summary(run.reconstruct(job, ctx), ctx.out_dir)
    return 0
