"""``marsprint complete``: a depth map with holes to a completed surface mesh and its metrics."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from services.worker.cli.common import load_float_map, output_dir, stderr_progress, write_json
from services.worker.pipeline import export
from services.worker.pipeline.completion import complete_surface
from services.worker.pipeline.metrics.completion import completion_metrics, topology_metrics
from services.worker.pipeline.params import DEFAULT_PARAMS
from services.worker.prepare import load_calibration
from shared.schemas import CompletionMethod


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``complete`` command."""
    p = sub.add_parser(
        "complete",
        help="complete a depth map with holes into a surface mesh",
        description="Depth map (metres, NaN = unknown) → cleaned visible cloud → completed surface. Writes "
        "visible_points.ply, completed.ply (red = observed, blue-grey = inferred) and metrics.json "
        "(fidelity against the visible cloud, topology, timings).",
    )
    p.add_argument("--depth", required=True, type=Path, help="depth map .npy, (H, W) metres, NaN = unknown")
    p.add_argument("--calibration", required=True, type=Path, help="calibration JSON of the depth map's pixel grid")
    p.add_argument(
        "--completion",
        choices=[m.value for m in CompletionMethod],
        default=CompletionMethod.default.value,
        help="completion method; 'default' is ours, terrain (default: %(default)s)",
    )
    p.add_argument("-o", "--out", required=True, type=Path, help="output directory")
    p.set_defaults(func=_run)


def load_depth(path: Path) -> npt.NDArray[np.float32]:
    """Read a ``.npy`` depth map in metres as (H, W) float32 (see :func:`load_float_map`)."""
    return load_float_map(path, "depth map in metres")


def _run(args: argparse.Namespace) -> int:
    progress = stderr_progress()
    depth = load_depth(args.depth)
    calib = load_calibration(args.calibration)
    height, width = depth.shape
    if (calib.width, calib.height) != (width, height):
        calib = calib.rescaled(width, height)
        print(f"marsprint: calibration rescaled to the depth map's {width}x{height}", file=sys.stderr)
    out = output_dir(args.out)
    method = CompletionMethod(args.completion)
    progress(f"completion ({method.resolved().value})", 0.0)
    params = DEFAULT_PARAMS
    result = complete_surface(depth, calib, method, params.completion, params.cloud)
    progress("writing", 0.9)
    export.write_ply_points(out / "visible_points.ply", result.visible_points)
    export.write_ply_mesh(out / "completed.ply", result.mesh)
    m = params.metrics
    report: dict[str, Any] = {
        "input": {"width": width, "height": height, "valid_depth_fraction": float(np.isfinite(depth).mean())},
        "cloud": {"visible_points": int(result.visible_points.shape[0])},
        "completion": {
            **result.info,
            **completion_metrics(
                result.mesh.vertices,
                result.mesh.faces,
                result.visible_points,
                samples=m.samples,
                tau_fraction=m.tau_fraction,
                seed=m.seed,
            ),
            **topology_metrics(result.mesh.vertices, result.mesh.faces),
            "inferred_vertex_fraction": result.mesh.inferred_fraction,
        },
        "timings": result.timings,
        "artifacts": ["visible_points.ply", "completed.ply", "metrics.json"],
    }
    write_json(out / "metrics.json", report)
    progress("done", 1.0)
    return 0
