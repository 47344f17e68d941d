"""Table 3: fidelity and topology of every completion method on the real rover pairs' clouds.

    python -m benchmarks.completion_real [--data-dir ../shared/data/curiosity] [--quick] [--out JSON]

Two clouds per pair: the study's (raw frames at 640 × 480, its fixed calibration, its SGBM with
96 disparities) and ours (rectified with the pair's camera models, 640 px wide, ``sgbm-refined``).
Each cloud goes through the five completion methods; every mesh is scored against the visible
cloud with the study's protocol (5 000 samples, τ = 1 % of the diagonal: Chamfer, coverage,
novelty) and its topology (vertices, faces, components, LCC) — the study's Curiosity table.
Against the visible cloud, novelty is what a method invents beyond the measurements: low for a
faithful mesh, but a completion that fills holes must invent something.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import ablation, common
from services.worker.pipeline.completion import complete_surface, depth_from_disparity
from services.worker.pipeline.geometry.raster import rasterize_top
from services.worker.pipeline.metrics.completion import completion_metrics, topology_metrics
from services.worker.pipeline.params import DEFAULT_PARAMS
from services.worker.pipeline.types import Mesh
from shared.errors import PipelineError
from shared.schemas import Calibration, CompletionMethod, StereoMethod

#: Every completion method, in the ablation's order (the study's four, then ours).
METHODS = ablation.METHODS
KEYS = ("chamfer", "coverage", "novelty", "vertices", "faces", "components", "lcc", "inferred_fraction", "seconds")
COLUMNS = [
    ("cloud", "cloud", ""),
    ("method", "completion", ""),
    ("n", "n", "d"),
    ("chamfer", "Chamfer", ".4f"),
    ("coverage", "cover", ".3f"),
    ("novelty", "novel", ".3f"),
    ("vertices", "verts", ".0f"),
    ("faces", "tris", ".0f"),
    ("components", "CC", ".1f"),
    ("lcc", "LCC", ".3f"),
    ("inferred_fraction", "inferred", ".3f"),
    ("seconds", "s", ".2f"),
]
#: The two clouds: (label, stereo method, rectified?); the label's prefix names whose configuration it is.
CLOUDS = (
    ("study: raw 640x480, fixed calibration, sgbm", StereoMethod.sgbm, False),
    ("marsprint: rectified, own camera models, sgbm-refined", StereoMethod.sgbm_refined, True),
)


def pair_depths(pair: common.Pair) -> list[tuple[str, np.ndarray, Calibration]]:
    """The two depth maps of a pair: the study's cloud and ours (see the module docstring).

    Returns
    -------
    list of (label, depth (H, W) float32 metres NaN unknown, calibration)
    """
    out = []
    for label, method, rectified in CLOUDS:
        if rectified:
            rect = common.rectified_pair(pair)
            left, right, calib = rect.left, rect.right, rect.calib
        else:
            left, right, calib = common.study_raw_pair(pair)
        disp, _, status = common.match(left, right, method, calib, study_range=not rectified)
        if disp is None:
            raise RuntimeError(f"{method.value} cannot run: {status}")
        out.append((label, depth_in_range(disp, calib), calib))
    return out


def depth_in_range(disparity: np.ndarray, calib: Calibration) -> np.ndarray:
    """Depth of a disparity map with the pipeline's range applied (NaN outside), metres."""
    depth = depth_from_disparity(disparity, calib)
    with np.errstate(invalid="ignore"):
        keep = (depth > common.DEPTH_RANGE[0]) & (depth < common.DEPTH_RANGE[1])
    return np.where(keep, depth, np.nan).astype(np.float32)


def complete_and_score(depth: np.ndarray, calib: Calibration, method: CompletionMethod) -> tuple[dict[str, Any], Any]:
    """Complete one depth map and score the mesh against its visible cloud.

    Returns
    -------
    row : dict
        Fidelity, topology, ``inferred_fraction`` (vertices), ``seconds``; or ``status`` with
        the error code when the method fails on this cloud.
    result : CompletionResult or None
    """
    m = DEFAULT_PARAMS.metrics
    start = time.perf_counter()
    try:
        result = complete_surface(depth, calib, method, DEFAULT_PARAMS.completion, DEFAULT_PARAMS.cloud)
    except PipelineError as exc:
        return {"status": exc.code, "detail": exc.detail}, None
    seconds = time.perf_counter() - start
    mesh = result.mesh
    row = {
        "status": "ok",
        "seconds": seconds,
        "visible_points": int(result.visible_points.shape[0]),
        **completion_metrics(
            mesh.vertices,
            mesh.faces,
            result.visible_points,
            samples=m.samples,
            tau_fraction=m.tau_fraction,
            seed=m.seed,
        ),
        **topology_metrics(mesh.vertices, mesh.faces),
        "inferred_fraction": mesh.inferred_fraction,
    }
    return row, result


def camera_view(mesh: Mesh, calib: Calibration, width: int = 96) -> dict[str, Any]:
    """Render a completed mesh from the left camera: nearest depth and inferred flag per pixel.

    Parameters
    ----------
    mesh : Mesh
        Completed surface, camera frame (x right, y up, z forward), metres.
    calib : Calibration
    width : int
        Output width, pixels.

    Returns
    -------
    dict
        ``depth`` and ``inferred`` as nested lists (``width`` columns, None where no surface).
    """
    scale = width / calib.width
    height = max(1, round(calib.height * scale))
    v = mesh.vertices
    with np.errstate(divide="ignore", invalid="ignore"):
        u = (calib.cx + calib.fx * v[:, 0] / v[:, 2]) * scale
        row = (calib.cy - calib.fy * v[:, 1] / v[:, 2]) * scale
    front = np.isfinite(u) & (v[:, 2] > 0)
    faces = mesh.faces[front[mesh.faces].all(axis=1)]
    # The rasteriser keeps the largest "height": the negated depth makes the nearest surface win.
    screen = np.column_stack([np.nan_to_num(u), np.nan_to_num(row), -v[:, 2]])
    depth, face_at, _ = rasterize_top(screen, faces, np.zeros(2), 1.0, (height, width))
    inferred = np.full(depth.shape, np.nan)
    hit = face_at >= 0
    inferred[hit] = 1.0 - mesh.observed[faces[face_at[hit]]].mean(axis=1)
    return {"depth": common.downsample(-depth, width, 1), "inferred": common.downsample(inferred, width, 1)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-dir", type=Path, default=None, help="rover pairs (default ../shared/data/curiosity)")
    parser.add_argument("--pairs", default="", help="comma-separated pair names (default: all)")
    parser.add_argument("--quick", action="store_true", help="2 pairs")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    started = time.perf_counter()

    folder = common.data_folder(args.data_dir, "curiosity")
    if folder is None:
        pairs = common.synthetic_pairs(1 if args.quick else 3)
        source = "synthetic Navcam scenes (no data folder)"
    else:
        pairs = common.rover_pairs(folder, [p for p in args.pairs.split(",") if p] or None, 2 if args.quick else None)
        source = str(folder)

    rows: list[dict[str, Any]] = []
    example: dict[str, Any] = {}
    for pair in pairs:
        t0 = time.perf_counter()
        for label, depth, calib in pair_depths(pair):
            want_example = not example.get(label) or pair.name == common.EXAMPLE_PAIR
            panels: dict[str, Any] = {}
            if want_example:
                panels["input"] = {"depth": common.downsample(depth, 96, 1)}
            for method in METHODS:
                row, result = complete_and_score(depth, calib, method)
                rows.append({"pair": pair.name, "cloud": label, "method": method.value, **row})
                if want_example and result is not None:
                    panels[method.value] = camera_view(result.mesh, calib)
            if want_example:
                example[label] = {"pair": pair.name, "panels": panels}
        print(f"{pair.name}: {time.perf_counter() - t0:.1f} s", flush=True)

    ok = [r for r in rows if r["status"] == "ok"]
    summary = common.mean_rows(ok, ("cloud", "method"), KEYS)
    failures = [{k: r[k] for k in ("pair", "cloud", "method", "status", "detail")} for r in rows if r["status"] != "ok"]
    print(common.format_table(summary, COLUMNS))
    if failures:
        print(f"{len(failures)} completions failed: {failures}")
    payload = {
        "source": source,
        "study": common.STUDY["completion"],
        "tables": {"summary": summary, "pairs": rows, "failures": failures},
        "figures": {"examples": example},
    }
    common.write_results("completion_real", payload, quick=args.quick, started=started, out=args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
