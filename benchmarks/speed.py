"""Table 6: speed and scale — one job the study's way and ours, per stage, plus throughput and scaling.

    python -m benchmarks.speed [--data-dir ../shared/data/curiosity] [--quick] [--skip-service] [--out JSON]

1. **One 640 × 480 job**, on a synthetic Mars scene and on a Mars 2020 pair (raw, resized, the
   study's fixed calibration): the study's way (``benchmarks/study_way.py``), ours running the
   same job (SGBM-WLS → Poisson → voxel printable at 220, OBJ; plus our exports and preview)
   and ours with the default configuration, each with its stage breakdown and peak RSS, in the
   same warm process (as a worker runs jobs) and the same run (ratios are robust to load).
2. **The replaced steps** on identical inputs: clean-up (open3d vs vectorised numpy), the
   voxel printable (trimesh's subdivision voxeliser vs ours) and the fidelity metrics (a
   per-point Python KD-tree loop vs one batched query per direction).
3. **A 1024 × 1024 job** (synthetic Navcam rig), per stage.
4. **The study's 36-run ablation** (its three methods × 12 cases) wall time with 2 processes.
5. **Jobs per minute** with 1 and 2 Celery workers: Redis, the API and the workers started as
   processes from the compose file's commands (``scripts/bench_workers.py``), 640 × 480 jobs.
6. **Scaling** of a default job with image size (0.25, 0.5, 1, 2 MP: one synthetic scene
   rendered at 2 MP and area-downsampled) and of clean-up, Poisson and metrics with point count.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import common, study_way
from services.worker.pipeline import run, synth
from services.worker.pipeline.completion import backproject, clean_cloud
from services.worker.pipeline.completion.pointset import poisson_mesh
from services.worker.pipeline.metrics.completion import completion_metrics
from services.worker.pipeline.params import DEFAULT_PARAMS
from services.worker.pipeline.printable import make_printable
from services.worker.pipeline.resources import StageClock
from services.worker.pipeline.types import Mesh
from shared.config import get_settings
from shared.schemas import STUDY_CALIBRATION, CompletionMethod, JobOptions, PrintMode

#: Our run of the study's job: same matcher, completion, route and resolution, OBJ output.
STUDY_JOB = common.study_options()
#: The Mars 2020 pair of the speed table: the raw pair with the most points the study's way.
MARS_PAIR = "m20_ncam_sol1700_sclk0817856923_t01"
SIZES_MP = (0.25, 0.5, 1.0, 2.0)
POINT_COUNTS = (10_000, 30_000, 100_000, 300_000)


def _job(left: np.ndarray, right: np.ndarray, calib: Any, options: JobOptions, out: Path, up: Any) -> dict[str, Any]:
    # One job as a worker runs it: the deployment's work-size limit, the report as metrics.json holds it.
    ctx = run.RunContext(options, out, max_work_pixels=get_settings().max_work_pixels)
    return run.reconstruct(run.RunInput(left, right, calib, up=up), ctx).to_json()


def _stage_rss(resources: dict[str, Any]) -> dict[str, float]:
    return {k: float(v["peak_rss_mb"]) for k, v in resources["stages"].items()}


def _stage_seconds(resources: dict[str, Any]) -> dict[str, float]:
    return {k: float(v["seconds"]) for k, v in resources["stages"].items()}


def warm_up(scene: synth.SyntheticScene, tmp: Path) -> None:
    """Run both ways once, untimed, on a quarter-size copy of the scene.

    A worker serves many jobs per process, so the figures are for a warm process: imports
    (open3d, trimesh, matplotlib, pymeshlab) and first-call initialisation are not a job's cost.
    """
    import cv2

    calib = scene.calib.rescaled(scene.calib.width // 2, scene.calib.height // 2)
    size = (calib.width, calib.height)
    left, right = (cv2.resize(img, size, interpolation=cv2.INTER_AREA) for img in (scene.left, scene.right))
    study_way.study_job(left, right, tmp / "warm-study", calib=calib)
    for k, options in enumerate((STUDY_JOB, JobOptions())):
        _job(left, right, calib, options, tmp / f"warm-{k}", scene.up)


def job_comparison(case: str, left: np.ndarray, right: np.ndarray, calib: Any, up: Any, tmp: Path) -> dict[str, Any]:
    """The same 640 × 480 job the study's way and ours, and ours with the default configuration.

    Parameters
    ----------
    case : str
        Label of the input.
    left, right : (480, 640) or (480, 640, 3) uint8
        The pair at the study's size.
    calib : Calibration or None
        Given to our runs (None = the study's fixed camera, as the study).
    up : (3,) float64 or None
        Gravity up for our solid print.

    Returns
    -------
    dict
        ``rows`` (one per way: total, stages, peak RSS, output sizes), ``ratio_same_job`` (study
        total / ours) and the study way's ``arrays`` (for the step comparison).
    """
    study = study_way.study_job(left, right, tmp / f"{case}-study")
    arrays = study.pop("arrays")
    rows = [
        {
            "case": case,
            "way": "study way (re-implemented)",
            "total_seconds": study["total_seconds"],
            "stages": _stage_seconds(study),
            "stages_rss_mb": _stage_rss(study),
            "peak_rss_mb": study["peak_rss_mb"],
            "printable_faces": study["output"]["printable"]["faces"],
            "watertight": study["output"]["printable"]["watertight"],
        }
    ]
    for way, options in (("ours, the same job", STUDY_JOB), ("ours, default", JobOptions())):
        report = _job(left, right, calib, options, tmp / f"{case}-{len(rows)}", up)
        rows.append(
            {
                "case": case,
                "way": way,
                "total_seconds": report["resources"]["total_seconds"],
                "stages": _stage_seconds(report["resources"]),
                "stages_rss_mb": _stage_rss(report["resources"]),
                "peak_rss_mb": report["resources"]["peak_rss_mb"],
                "printable_faces": report["printable"]["faces"],
                "watertight": report["printable"]["watertight"],
                "config": " + ".join(
                    (options.stereo.value, options.completion.resolved().value, options.print_mode.value)
                ),
            }
        )
    return {"rows": rows, "ratio_same_job": rows[0]["total_seconds"] / rows[1]["total_seconds"], "arrays": arrays}


def step_comparison(arrays: dict[str, np.ndarray], tmp: Path) -> list[dict[str, Any]]:
    """Time each step marsprint replaced against the study's version on identical inputs.

    Parameters
    ----------
    arrays : dict
        The study way's raw ``points`` (clean-up input), cleaned ``cloud`` and Poisson
        ``vertices``/``faces`` (see :func:`study_way.study_job`).

    Returns
    -------
    list of dict
        ``step``, ``study_seconds``, ``ours_seconds``, ``ratio`` and both outputs' key figures.
    """
    points, cloud, vertices, faces = (arrays[k] for k in ("points", "cloud", "vertices", "faces"))
    m = DEFAULT_PARAMS.metrics
    study_clean, t_study_clean = common.timed(lambda: study_way.study_cleanup(points))
    ours_clean, t_ours_clean = common.timed(lambda: clean_cloud(points, DEFAULT_PARAMS.cloud))
    study_print, t_study_print = common.timed(lambda: study_way.study_printable(vertices, faces, tmp / "step.obj"))
    surface = Mesh(vertices, faces, np.ones(vertices.shape[0], dtype=bool))
    ours_print, t_ours_print = common.timed(
        lambda: make_printable(surface, PrintMode.voxel, DEFAULT_PARAMS.printing, voxel_resolution=220)
    )
    study_fid, t_study_fid = common.timed(lambda: study_way.study_chamfer_loop(vertices, faces, cloud))
    ours_fid, t_ours_fid = common.timed(
        lambda: completion_metrics(vertices, faces, cloud, samples=m.samples, tau_fraction=m.tau_fraction, seed=m.seed)
    )
    return [
        {
            "step": "cloud clean-up",
            "study": "open3d voxel + statistical outliers",
            "ours": "numpy voxel + cKDTree",
            "study_seconds": t_study_clean,
            "ours_seconds": t_ours_clean,
            "study_out": f"{study_clean.shape[0]} points",
            "ours_out": f"{ours_clean.shape[0]} points",
        },
        {
            "step": "voxel printable (220)",
            "study": "trimesh voxelized (subdivision) + fill + marching cubes",
            "ours": "barycentric voxeliser + closing + marching cubes",
            "study_seconds": t_study_print,
            "ours_seconds": t_ours_print,
            "study_out": f"{study_print['faces']} faces, closed={study_print['watertight']}",
            "ours_out": f"{ours_print.mesh.n_faces} faces, closed={ours_print.report['watertight']}",
        },
        {
            "step": "fidelity metrics",
            "study": "per-point Python KD-tree loop",
            "ours": "batched cKDTree queries",
            "study_seconds": t_study_fid,
            "ours_seconds": t_ours_fid,
            "study_out": f"Chamfer {study_fid['chamfer']:.4f}",
            "ours_out": f"Chamfer {ours_fid['chamfer']:.4f}",
        },
    ]


def mars_case(data_dir: Path | None) -> tuple[np.ndarray, np.ndarray] | None:
    """The Mars 2020 pair at the study's 640 × 480 (raw, as decoded: uint8 RGB), or None without data."""
    import cv2

    if data_dir is None or not (data_dir / MARS_PAIR).is_dir():
        return None
    pair = common.rover_pairs(data_dir, [MARS_PAIR])[0]
    left, right = common.load_raw(pair)
    size = (STUDY_CALIBRATION.width, STUDY_CALIBRATION.height)
    return cv2.resize(left, size), cv2.resize(right, size)


def large_job(tmp: Path, quick: bool, size: int = 1024) -> dict[str, Any]:
    """One default job (and, unless ``quick``, the study's configuration) on a synthetic square Navcam-rig scene."""
    calib = synth.NAVCAM_CALIBRATION.rescaled(size, size)
    scene, render_s = common.timed(lambda: synth.make_scene(0, rig="navcam", calib=calib))
    rows: list[dict[str, Any]] = []
    ways = [("ours, default", JobOptions())] + ([] if quick else [("ours, the study's configuration", STUDY_JOB)])
    for way, options in ways:
        report = _job(scene.left, scene.right, scene.calib, options, tmp / f"large-{len(rows)}", scene.up)
        res = report["resources"]
        rows.append(
            {
                "case": f"synthetic {size}x{size} (Navcam rig)",
                "way": way,
                "total_seconds": res["total_seconds"],
                "stages": _stage_seconds(res),
                "stages_rss_mb": _stage_rss(res),
                "peak_rss_mb": res["peak_rss_mb"],
                "work_size": [report["input"]["work_width"], report["input"]["work_height"]],
                "printable_faces": report["printable"]["faces"],
            }
        )
    return {"render_seconds": render_s, "rows": rows}


def ablation_timing(results_dir: Path, rerun: bool) -> dict[str, Any] | None:
    """Wall time of the study's 36 ablation runs (its 3 methods × 12 cases) in 2 processes.

    Parameters
    ----------
    results_dir : Path
        Where this run's ``ablation.json`` (the ablation table, all its methods) is.
    rerun : bool
        Time the study's 36 runs here; otherwise report the ablation table's own run.

    Returns
    -------
    dict or None
        ``runs``, ``wall_seconds``, ``cpu_seconds_in_methods``, ``processes``, the table run's
        ``all_methods_runs`` / ``all_methods_wall_seconds`` and the study code's figure; None
        when neither a re-run nor the table's file is available.
    """
    from benchmarks import ablation

    full = common.load_results("ablation", results_dir)
    if rerun:
        study_methods = [CompletionMethod.alpha, CompletionMethod.poisson, CompletionMethod.diffusion]
        rows, wall = ablation.run_cases(study_methods, jobs=2)
        processes = 2
    elif full is not None:
        rows, wall, processes = full["cases"], full["wall_seconds"], full["jobs"]
    else:
        return None
    runs = [r for r in rows if r["method"] != "truth"]
    return {
        "runs": len(runs),
        "wall_seconds": wall,
        "cpu_seconds_in_methods": float(sum(r["seconds"] for r in runs)),
        "processes": processes,
        "all_methods_wall_seconds": None if full is None else full.get("wall_seconds"),
        "all_methods_runs": None if full is None else sum(1 for r in full.get("cases", []) if r["method"] != "truth"),
        "study_code_seconds": common.STUDY["speed"]["ablation_36_runs_s"],
    }


def throughput(jobs: int) -> list[dict[str, Any]]:
    """Jobs per minute through the real service (Redis, API, Celery) with 1 and 2 workers."""
    from scripts.bench_workers import run_batch

    out = []
    for workers in (1, 2):
        with tempfile.TemporaryDirectory(prefix="marsprint-bench-") as root:
            result = run_batch(workers, jobs, 640, 480, Path(root))
        print(
            f"  {workers} worker(s): {result['jobs_per_min']:.1f} jobs/min ({result['succeeded']}/{jobs} ok)",
            flush=True,
        )
        out.append(result)
    return out


def _size_for(megapixels: float) -> tuple[int, int]:
    width = round(math.sqrt(megapixels * 1e6 * 4 / 3))
    return width, round(width * 3 / 4)


def size_scaling(sizes: tuple[float, ...], tmp: Path) -> dict[str, Any]:
    """Default-job time and memory against image size (one scene rendered at the largest size).

    Returns
    -------
    dict
        ``render_seconds``, ``rows`` (megapixels, size, work size, total, stages, peak RSS) and
        the scene's true depth at the largest size (for :func:`point_scaling`) under ``depth``.
    """
    import cv2

    big_w, big_h = _size_for(max(sizes))
    big_calib = STUDY_CALIBRATION.rescaled(big_w, big_h)
    scene, render_s = common.timed(lambda: synth.make_scene(0, calib=big_calib))
    rows = []
    for mp in sizes:
        w, h = _size_for(mp)
        if (w, h) == (big_w, big_h):
            left, right = scene.left, scene.right
        else:
            left, right = (cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA) for img in (scene.left, scene.right))
        report = _job(left, right, big_calib.rescaled(w, h), JobOptions(), tmp / f"mp{mp}", scene.up)
        res = report["resources"]
        rows.append(
            {
                "megapixels": mp,
                "size": [w, h],
                "work_size": [report["input"]["work_width"], report["input"]["work_height"]],
                "total_seconds": res["total_seconds"],
                "stages": _stage_seconds(res),
                "stages_rss_mb": _stage_rss(res),
                "peak_rss_mb": res["peak_rss_mb"],
                "visible_points": report["cloud"]["visible_points"],
            }
        )
        print(f"  {mp} MP ({w}x{h}): {res['total_seconds']:.2f} s", flush=True)
    return {"render_seconds": render_s, "rows": rows, "depth": (scene.depth_gt, big_calib)}


def point_scaling(depth: np.ndarray, calib: Any, counts: tuple[int, ...]) -> list[dict[str, Any]]:
    """Clean-up (ours and the study's), Poisson and fidelity-metric time against the number of points.

    The true depth of the largest scene is back-projected at stride 1 and ``n`` of its points
    drawn at random (fixed seed); a 1e-4 × diagonal voxel then keeps nearly all of them, so only
    the count varies.
    """
    raw, _ = backproject(depth, calib, stride=1, depth_range_m=common.DEPTH_RANGE)
    m = DEFAULT_PARAMS.metrics
    rng = np.random.default_rng(0)
    rows = []
    for n in counts:
        if n > raw.shape[0]:
            continue
        points = raw[np.sort(rng.choice(raw.shape[0], n, replace=False))]
        params = DEFAULT_PARAMS.cloud.model_copy(update={"max_points": n, "voxel_fraction": 1e-4})
        clock = StageClock()
        with clock.stage("clean-up (ours)"):
            cloud = clean_cloud(points, params)
        with clock.stage("clean-up (study, open3d)"):
            study_way.study_cleanup(points, params)
        with clock.stage("poisson"):
            vertices, faces = poisson_mesh(cloud, DEFAULT_PARAMS.completion)
        with clock.stage("metrics (ours)"):
            completion_metrics(vertices, faces, cloud, samples=m.samples, tau_fraction=m.tau_fraction, seed=m.seed)
        with clock.stage("metrics (study loop)"):
            study_way.study_chamfer_loop(vertices, faces, cloud)
        stages = clock.report()["stages"]
        rows.append(
            {
                "points": int(cloud.shape[0]),
                "seconds": {k: v["seconds"] for k, v in stages.items()},
                "peak_rss_mb": max(v["peak_rss_mb"] for v in stages.values()),
                "poisson_faces": int(faces.shape[0]),
            }
        )
        print(f"  {cloud.shape[0]} points: {rows[-1]['seconds']}", flush=True)
    return rows


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(v) for v in text.split(",") if v.strip())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-dir", type=Path, default=None, help="rover pairs (default ../shared/data/curiosity)")
    parser.add_argument(
        "--quick", action="store_true", help="smaller sweeps; no service throughput; the ablation table's own timing"
    )
    parser.add_argument("--service-jobs", type=int, default=8, help="jobs per throughput batch")
    parser.add_argument("--skip-service", action="store_true", help="leave out the Celery throughput measurement")
    parser.add_argument("--skip-ablation", action="store_true", help="leave out the 36-run ablation timing")
    parser.add_argument("--large-size", type=int, default=1024, help="side of the large job's square images")
    parser.add_argument("--sizes", default="", help="comma-separated megapixels of the size sweep (default 0.25..2)")
    parser.add_argument("--points", default="", help="comma-separated point counts of the point sweep")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    started = time.perf_counter()
    payload: dict[str, Any] = {"study": common.STUDY["speed"]}

    with tempfile.TemporaryDirectory(prefix="marsprint-speed-") as tmp_name:
        tmp = Path(tmp_name)
        scene = synth.make_scene(0)
        warm_up(scene, tmp)
        jobs = [job_comparison("synthetic Mars scene 640x480", scene.left, scene.right, scene.calib, scene.up, tmp)]
        mars = mars_case(common.data_folder(args.data_dir, "curiosity"))
        if mars is not None:
            jobs.append(job_comparison(f"Mars 2020 {MARS_PAIR} (raw, 640x480)", mars[0], mars[1], None, None, tmp))
        for job in jobs:
            print(
                common.format_table(
                    job["rows"],
                    [
                        ("case", "case", ""),
                        ("way", "way", ""),
                        ("total_seconds", "s", ".2f"),
                        ("peak_rss_mb", "RSS MB", ".0f"),
                    ],
                )
            )
            print(
                f"  study way / ours (same job): {job['ratio_same_job']:.2f}x; stages ours: {job['rows'][1]['stages']}"
            )
        steps = step_comparison(jobs[0].pop("arrays"), tmp)
        for job in jobs[1:]:
            job.pop("arrays")
        for step in steps:
            step["ratio"] = step["study_seconds"] / step["ours_seconds"]
            print(
                f"  {step['step']}: study {step['study_seconds']:.3f} s, ours {step['ours_seconds']:.3f} s, "
                f"{step['ratio']:.1f}x"
            )
        payload["jobs"] = jobs
        payload["steps"] = steps
        payload["large_job"] = large_job(tmp, args.quick, args.large_size)
        print(f"large job: {[(r['way'], r['total_seconds']) for r in payload['large_job']['rows']]}", flush=True)

        sizes = _floats(args.sizes) or (SIZES_MP[:2] if args.quick else SIZES_MP)
        scaling = size_scaling(sizes, tmp)
        depth, calib = scaling.pop("depth")
        payload["size_scaling"] = scaling
        counts = tuple(int(n) for n in _floats(args.points)) or (POINT_COUNTS[:2] if args.quick else POINT_COUNTS)
        payload["point_scaling"] = point_scaling(depth, calib, counts)

    if not args.skip_ablation:
        timing = ablation_timing(args.out.parent if args.out else common.RESULTS_DIR, rerun=not args.quick)
        if timing is not None:
            payload["ablation"] = timing
            print(f"ablation, {timing['runs']} runs: {timing['wall_seconds']:.1f} s wall", flush=True)
    if not (args.skip_service or args.quick):
        payload["throughput"] = throughput(args.service_jobs)
    common.write_results("speed", payload, quick=args.quick, started=started, out=args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
