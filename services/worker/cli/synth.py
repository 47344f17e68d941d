"""``marsprint synth``: write a synthetic Mars stereo scene with its ground truth."""

from __future__ import annotations

import argparse
from pathlib import Path

from services.worker.cli.common import output_dir, stderr_progress


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``synth`` command."""
    p = sub.add_parser(
        "synth",
        help="write a synthetic Mars stereo scene with known geometry",
        description="Render a procedural Mars terrain (craters, rocks, ripples, slope) through a rectified "
        "stereo rig and write left.png, right.png, calib.json, disparity_gt.npy, depth_gt.npy, "
        "surface_gt.ply (true surface, left camera frame, metres) and scene.json.",
    )
    p.add_argument("--seed", type=int, default=0, help="scene seed (non-negative; default 0)")
    p.add_argument(
        "--rig",
        choices=("study", "navcam"),
        default="study",
        help="study: the study's 640×480 camera at 1.5 m; navcam: MSL Navcam-like 1024×1024 at 1.9 m",
    )
    p.add_argument("-o", "--out", required=True, type=Path, help="output directory")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    # Imported here: building the parser (every command registers) must not load the renderer.
    from services.worker.pipeline import synth

    out = output_dir(args.out)
    progress = stderr_progress()
    progress("synthesising scene", 0.0)
    scene = synth.make_scene(args.seed, rig=args.rig)
    progress("writing files", 0.9)
    paths = synth.write_scene(scene, out)
    progress("done", 1.0)
    info = scene.info
    span = info["disparity_px"]
    disparity = "no valid disparity" if span is None else f"disparity {span[0]:.1f}–{span[1]:.1f} px"
    print(
        f"scene seed {args.seed} ({args.rig}): {scene.calib.width}×{scene.calib.height}, {disparity}, "
        f"{info['valid_disparity_fraction']:.1%} of pixels with ground truth"
    )
    for path in paths.values():
        print(path)
    return 0
