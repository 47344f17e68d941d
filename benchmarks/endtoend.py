"""Table 4b: synthetic Mars scenes end to end (stereo → completion → printable) against the truth.

    python -m benchmarks.endtoend [--scenes N] [--learned-scenes N] [--quick] [--out JSON]

The validation the study says it lacked: every scene from ``synth.make_scene`` (procedural
Mars terrain with craters, rocks and ripples, ray-cast through the study's rig at 640 × 480)
runs through ``run.reconstruct`` exactly as a job does — files written, preview rendered — and
is scored against its known geometry: disparity against the true disparity (valid, MAE, Bad-τ)
and the completed surface against points sampled on the true surface (Chamfer, coverage,
novelty), plus whether the print is a closed solid.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import Any

from benchmarks import common
from services.worker.pipeline import run, synth
from shared.schemas import CompletionMethod, JobOptions, StereoMethod

#: (label, options, learned?): the study's pipeline, its best completion, ours, ours with a learned matcher.
CONFIGS: list[tuple[str, JobOptions, bool]] = [
    ("study: sgbm-wls + poisson + voxel", common.study_options(CompletionMethod.poisson), False),
    ("study: sgbm-wls + diffusion + voxel", common.study_options(CompletionMethod.diffusion), False),
    ("marsprint: sgbm-refined + terrain + solid", JobOptions(), False),
    ("marsprint: mccnn + terrain + solid", JobOptions(stereo=StereoMethod.mccnn), True),
]
KEYS = (
    "disp_valid",
    "disp_mae",
    "disp_bad_1",
    "disp_bad_4",
    "chamfer",
    "coverage",
    "novelty",
    "inferred_fraction",
    "watertight",
    "components",
    "seconds",
)
COLUMNS = [
    ("config", "config", ""),
    ("n", "n", "d"),
    ("disp_valid", "valid", ".3f"),
    ("disp_mae", "MAE px", ".3f"),
    ("disp_bad_1", "Bad-1", ".3f"),
    ("disp_bad_4", "Bad-4", ".3f"),
    ("chamfer", "Chamfer", ".4f"),
    ("coverage", "cover", ".3f"),
    ("novelty", "novel", ".3f"),
    ("inferred_fraction", "inferred", ".3f"),
    ("watertight", "closed", ".2f"),
    ("seconds", "s", ".2f"),
]


def run_scene(scene: synth.SyntheticScene, label: str, options: JobOptions, out_dir: Path) -> dict[str, Any]:
    """Reconstruct one scene with one configuration and flatten its ground-truth scores.

    Returns
    -------
    dict
        Disparity scores (``disp_*``, against the true disparity, all GT pixels for MAE-all),
        surface scores (against the true surface), printability and stage timings.
    """
    truth = run.GroundTruth(scene.disparity_gt, scene.surface_vertices, scene.surface_faces)
    job = run.RunInput(scene.left, scene.right, scene.calib, up=scene.up, ground_truth=truth)
    start = time.perf_counter()
    report = run.reconstruct(job, run.RunContext(options, out_dir)).to_json()
    seconds = time.perf_counter() - start
    gt = report["ground_truth"]
    disp, surface, printed = gt["disparity"], gt["surface"], report["printable"]
    return {
        "config": label,
        "seed": scene.info["seed"],
        "disp_valid": disp["valid"],
        "disp_mae": disp["mae_both_valid"],
        "disp_mae_all_gt": disp["mae_all_gt"],
        "disp_bad_1": disp["bad_1"],
        "disp_bad_4": disp["bad_4"],
        "chamfer": surface["chamfer"],
        "accuracy": surface["accuracy"],
        "completeness": surface["completeness"],
        "coverage": surface["coverage"],
        "novelty": surface["novelty"],
        "inferred_fraction": printed["inferred_fraction"],
        "watertight": printed["watertight"],
        "components": printed["components"],
        "volume_mm3": printed["volume_mm3"],
        "seconds": seconds,
        "stages": {k: v["seconds"] for k, v in report["resources"]["stages"].items()},
        "peak_rss_mb": report["resources"]["peak_rss_mb"],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=6, help="synthetic scenes (seeds 0..N-1)")
    parser.add_argument("--learned-scenes", type=int, default=2, help="scenes the learned configuration runs on")
    parser.add_argument("--quick", action="store_true", help="1 scene, no learned configuration")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    started = time.perf_counter()
    n_scenes = 1 if args.quick else args.scenes
    n_learned = 0 if args.quick else args.learned_scenes

    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="marsprint-e2e-") as tmp:
        for seed in range(n_scenes):
            start = time.perf_counter()
            scene = synth.make_scene(seed)
            render_s = time.perf_counter() - start
            for k, (label, options, learned) in enumerate(CONFIGS):
                if learned and (seed >= n_learned or common.learned_status(options.stereo)):
                    continue
                rows.append(run_scene(scene, label, options, Path(tmp) / f"{seed}-{k}"))
            print(f"scene {seed}: rendered in {render_s:.1f} s, {len(CONFIGS)} configurations", flush=True)

    summary = common.mean_rows(rows, ("config",), KEYS)
    print(common.format_table(summary, COLUMNS))
    payload = {
        "scenes": n_scenes,
        "rig": "study (640x480, 1.5 m mast)",
        "tables": {"summary": summary, "scenes": rows},
    }
    common.write_results("endtoend", payload, quick=args.quick, started=started, out=args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
