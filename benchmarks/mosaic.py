"""Multi-view terrain against known geometry: synthetic Navcam panoramas fused and printed, and sol 395.

    python -m benchmarks.mosaic [--data-dir ../shared/data/curiosity] [--quick] [--seeds 0,1,2]
        [--pairs 1,2,4,8] [--out JSON] [--preview-dir docs/img]

For each seed a synthetic Perseverance Navcam panorama (``synth.navcam``: the sol-395 CAHVORE
models panned by 42° steps over a procedural terrain, raw 1288 × 968 frames, its true DEM) is
measured pair by pair (``mosaic.pair_points``, the per-pair task), then the first N pairs are
fused (``mosaic.fuse``) and printed with ``footprint=measured`` (``printable.print_dem``); the
printed top, mapped back to metres, is compared with the true DEM over the top within 10 m of
the rover: height error (median, 95th percentile), measured share, roughness (RMS discrete
Laplacian over the truth's on the same grid) and how often the truth lies within 2 σ.  The
baseline is today's single-pair print (``run.reconstruct`` on the first pair: its completed
surface carried into the rover frame).  Timing: fresh processes run whole ``reconstruct_mosaic``
jobs of 1, 4 and 8 pairs (wall, CPU, peak RSS).  Real case: the two sol-395 pairs through
``marsprint mosaic`` (overlap disagreement, measured share, watertight) beside ``marsprint
reconstruct`` of the first, whose previews the README shows.  Frames are cached in
``out/bench-cache/navcam``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import common
from benchmarks.common.dem_truth import PrintTop, mesh_top, printed_top, top_metrics
from benchmarks.common.navcam_cache import cached_panorama, run_inputs
from services.worker.pipeline.geometry.dem import Dem, FramePoints

#: The issue's targets.
TARGETS = {
    "error_median_m": 0.02,
    "error_p95_m": 0.06,
    "measured_fraction": 0.90,
    "roughness_ratio": 1.3,
    "within_2sigma": 0.85,
    "time_ratio_4": 4.5,
    "peak_rss_mb_8": 2048.0,
    "real_overlap_median_m": 0.05,
    "real_measured_fraction": 0.85,
}
REAL_PAIRS = ("m20_ncam_sol0395_sclk0702014201_t01", "m20_ncam_sol0395_sclk0702014384_t01")
RADIUS_M = 10.0
COLUMNS = [
    ("what", "what", ""),
    ("n_pairs", "N", "d"),
    ("seeds", "seeds", "d"),
    ("error_median_m", "err med m", ".4f"),
    ("error_p95_m", "err p95 m", ".4f"),
    ("measured_fraction", "measured", ".3f"),
    ("roughness_ratio", "rough", ".2f"),
    ("within_2sigma", "≤2σ", ".3f"),
    ("cells", "cells", ".0f"),
    ("area_m2", "area m²", ".1f"),
]
METRIC_KEYS = ("error_median_m", "error_p95_m", "measured_fraction", "roughness_ratio", "within_2sigma", "cells",
               "area_m2", "error_median_measured_m", "bias_m", "sigma_median_m")  # fmt: skip


def job_context(out_dir: Path) -> Any:
    """A run context with the default options (``footprint=measured``), as a worker would run a job."""
    from services.worker.pipeline.run import RunContext
    from shared.schemas import JobOptions

    return RunContext(options=JobOptions(), out_dir=out_dir)


def fused_rows(seed: int, pair_counts: list[int], binning: int) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Measure every pair of one panorama once, then fuse and print the first N for each N."""
    from services.worker.pipeline import mosaic, printable

    pano = cached_panorama(seed, max(pair_counts), binning)
    truth: Dem = pano["dem"]
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        ctx = job_context(Path(tmp))
        points: list[FramePoints] = []
        pair_seconds = []
        for job in run_inputs(pano):
            t0 = time.perf_counter()
            points.append(mosaic.pair_points(job, ctx, pair_id=str(job.source["pair_id"])))
            pair_seconds.append(time.perf_counter() - t0)
        opts = ctx.options
        figure: dict[str, Any] = {}
        for n in pair_counts:
            t0 = time.perf_counter()
            dem = mosaic.fuse(points[:n], ctx.params.mosaic, print_size_mm=opts.print_size_mm)
            printed = printable.print_dem(
                dem, ctx.params.printing, footprint=opts.footprint, print_size_mm=opts.print_size_mm,
                base_thickness_mm=opts.base_thickness_mm, vertical_exaggeration=opts.vertical_exaggeration,
            )  # fmt: skip
            seconds = time.perf_counter() - t0
            cell = float(printed.report.get("dem_cell_m", dem.cell_m))
            top = printed_top(printed.mesh, printed.transform, cell)
            row = {"what": "fused", "seed": seed, "n_pairs": n, "fuse_print_seconds": seconds}
            row.update(_metrics(top, truth))
            section = mosaic.mosaic_section(points[:n], dem, ctx)
            row.update(
                watertight=bool(printed.report.get("watertight")),
                overlap_median_m=section.overlap_disagreement_median_m,
                overlap_p95_m=section.overlap_disagreement_p95_m,
                report_measured_fraction=section.measured_fraction_top,
                dem_cell_m=dem.cell_m,
                print_cell_m=cell,
            )
            rows.append(row)
            if n == max(pair_counts):
                figure = _figure(top, truth)
            print(f"seed {seed} N={n}: {_brief(row)}", flush=True)
        base = baseline_row(seed, pano, Path(tmp) / "baseline", cell_m=rows[0]["print_cell_m"])
        base["pair_seconds_median"] = float(np.median(pair_seconds))
        rows.append(base)
        print(f"seed {seed} baseline: {_brief(base)}", flush=True)
    return rows, figure


def baseline_row(seed: int, pano: dict[str, Any], out_dir: Path, cell_m: float) -> dict[str, Any]:
    """Today's single-pair print (``run.reconstruct`` on the first pair) against the truth."""
    from services.worker.pipeline.mosaic.frames import camera_to_rover_enu
    from services.worker.pipeline.run import reconstruct

    job = run_inputs(pano)[0]
    ctx = job_context(out_dir)
    t0 = time.perf_counter()
    report = reconstruct(job, ctx)
    seconds = time.perf_counter() - t0
    rect = report.model_dump(mode="json").get("rectification") or {}
    vertices, faces, observed = _read_ply_mesh(out_dir / "completed.ply")
    enu = camera_to_rover_enu(
        vertices, np.asarray(rect["rotation_cam_to_rover"]), np.asarray(rect["translation_cam_to_rover_m"])
    )
    lo, hi = enu[:, :2].min(axis=0), enu[:, :2].max(axis=0)
    top = mesh_top(enu, faces, observed, cell_m, (lo[0], lo[1], hi[0], hi[1]))
    row = {"what": "single-pair print (today)", "seed": seed, "n_pairs": 1, "job_seconds": seconds}
    row.update(_metrics(top, pano["dem"]))
    row["watertight"] = bool((report.model_dump(mode="json").get("printable") or {}).get("watertight"))
    return row


def _metrics(top: PrintTop, truth: Dem) -> dict[str, Any]:
    m = top_metrics(top, truth, radius_m=RADIUS_M)
    m["area_m2"] = m["cells"] * top.cell_m**2
    return m


def _read_ply_mesh(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertices, faces and observed flags of a PLY written by ``export.write_ply_mesh``."""
    from services.worker.pipeline.export import OBSERVED_RGB

    raw = path.read_bytes()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    header = raw[:end].decode("ascii").splitlines()
    n_v = int(next(line for line in header if line.startswith("element vertex")).split()[-1])
    n_f = int(next(line for line in header if line.startswith("element face")).split()[-1])
    vdt = np.dtype([("xyz", "<f4", 3), ("rgb", "u1", 3)])
    fdt = np.dtype([("n", "u1"), ("idx", "<i4", 3)])
    v = np.frombuffer(raw, vdt, n_v, end)
    f = np.frombuffer(raw, fdt, n_f, end + n_v * vdt.itemsize)
    observed = np.all(v["rgb"] == np.array(OBSERVED_RGB, dtype=np.uint8), axis=1)
    return v["xyz"].astype(np.float64), f["idx"].astype(np.int64), observed


def _figure(top: PrintTop, truth: Dem) -> dict[str, Any]:
    """Downsampled printed-top error map (metres) and measured mask, for the report's figure."""
    from benchmarks.common.dem_truth import resample

    ee, nn = top.centres()
    err = np.where(top.inside, top.height - resample(truth, ee, nn), np.nan)
    step = max(1, max(err.shape) // 160)
    return {
        "error_m": np.round(err[::step, ::step], 4).tolist(),
        "measured": top.measured[::step, ::step].astype(int).tolist(),
        "extent_m": [float(top.origin[0]), float(ee[0, -1]), float(top.origin[1]), float(nn[-1, 0])],
    }


def _brief(row: dict[str, Any]) -> str:
    keys = ("error_median_m", "error_p95_m", "measured_fraction", "roughness_ratio", "within_2sigma", "cells")
    return ", ".join(f"{k}={row.get(k)!s:.6}" for k in keys)


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Mean figures per (what, N) over the seeds."""
    out = []
    for what in dict.fromkeys(r["what"] for r in rows):
        for n in sorted({r["n_pairs"] for r in rows if r["what"] == what}):
            group = [r for r in rows if r["what"] == what and r["n_pairs"] == n]
            mean: dict[str, Any] = {"what": what, "n_pairs": n, "seeds": len(group)}
            for key in METRIC_KEYS:
                vals = [r[key] for r in group if r.get(key) is not None]
                mean[key] = float(np.mean(vals)) if vals else None
            mean["worst_error_p95_m"] = max((r["error_p95_m"] for r in group if r.get("error_p95_m") is not None),
                                            default=None)  # fmt: skip
            out.append(mean)
    return out


#: A whole-job timing measured within this many seconds (same frames, same code) is reused: on a
#: shared 2-core machine the 8-pair job alone takes ~10 min, so a run may time its jobs beside the
#: accuracy part (``--time-job N`` started by hand) and pick the figures up here.
TIMING_REUSE_S = 3600.0


def _timing_cache(seed: int, n_pairs: int, binning: int) -> Path:
    from benchmarks.common.navcam_cache import _code_hash

    return common.CACHE_DIR / "navcam" / f"timing-seed{seed}-n{n_pairs}-bin{binning}-{_code_hash()}.json"


def time_job(seed: int, n_pairs: int, binning: int) -> dict[str, Any]:
    """One whole ``reconstruct_mosaic`` job of the first ``n_pairs`` pairs, in this (fresh) process."""
    from services.worker.pipeline import mosaic

    cache = _timing_cache(seed, n_pairs, binning)
    if cache.is_file() and time.time() - cache.stat().st_mtime < TIMING_REUSE_S:
        return {**json.loads(cache.read_text()), "reused": True}

    pano = cached_panorama(seed, n_pairs, binning, render=False)
    jobs = run_inputs(pano)[:n_pairs]
    with tempfile.TemporaryDirectory() as tmp:
        t0, c0 = time.perf_counter(), time.process_time()
        report = mosaic.reconstruct_mosaic(jobs, job_context(Path(tmp)))
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    out = {"n_pairs": n_pairs, "seconds": wall, "cpu_seconds": cpu, "peak_rss_mb": peak,
           "watertight": bool((report.model_dump(mode="json").get("printable") or {}).get("watertight")),
           "measured_at": time.strftime("%Y-%m-%d %H:%M:%S"), "loadavg_1m": os.getloadavg()[0]}  # fmt: skip
    cache.parent.mkdir(parents=True, exist_ok=True)
    cache.write_text(json.dumps(out))
    return out


def timing_rows(seed: int, counts: list[int], binning: int) -> list[dict[str, Any]]:
    """Whole jobs of ``counts`` pairs, each in a fresh interpreter (its own peak RSS)."""
    rows = []
    for n in counts:
        cmd = [sys.executable, "-m", "benchmarks.mosaic", "--time-job", str(n), "--seeds", str(seed),
               "--binning", str(binning)]  # fmt: skip
        out = subprocess.run(cmd, cwd=common.ROOT, capture_output=True, text=True, check=False)
        if out.returncode != 0:
            rows.append({"n_pairs": n, "error": out.stderr[-2000:]})
            continue
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
        print(f"job of {n} pair(s): {rows[-1]}", flush=True)
    return rows


def real_case(folder: Path, preview_dir: Path | None) -> dict[str, Any]:
    """The two sol-395 pairs through ``marsprint mosaic``, and ``marsprint reconstruct`` of the first."""
    dirs = [folder / name for name in REAL_PAIRS]
    if not all(d.is_dir() for d in dirs):
        return {"status": f"missing: {', '.join(d.name for d in dirs if not d.is_dir())}"}
    marsprint = [sys.executable, "-m", "services.worker.cli.main"]
    out: dict[str, Any] = {"pairs": list(REAL_PAIRS)}
    with tempfile.TemporaryDirectory() as tmp:
        fused, single = Path(tmp) / "fused", Path(tmp) / "single"
        args = [a for d in dirs for a in ("--pair-dir", str(d))]
        t0 = time.perf_counter()
        run = subprocess.run([*marsprint, "mosaic", *args, "-o", str(fused)], cwd=common.ROOT, capture_output=True,
                             text=True, check=False)  # fmt: skip
        out["fused_seconds"] = time.perf_counter() - t0
        if run.returncode != 0:
            return {**out, "status": "failed", "stderr": run.stderr[-3000:]}
        m = json.loads((fused / "metrics.json").read_text())
        section, printed = m.get("mosaic") or {}, m.get("printable") or {}
        out["fused"] = {
            "overlap_cells": section.get("overlap_cells"),
            "overlap_median_m": section.get("overlap_disagreement_median_m"),
            "overlap_p95_m": section.get("overlap_disagreement_p95_m"),
            "measured_fraction": printed.get("measured_fraction", section.get("measured_fraction_top")),
            "mosaic_measured_fraction_top": section.get("measured_fraction_top"),
            "inferred_fraction": printed.get("inferred_fraction"),
            "watertight": printed.get("watertight"),
            "sigma_top_mean_cm": section.get("sigma_top_mean_cm"),
            "frame": section.get("frame"),
            "size_mm": printed.get("size_mm") or printed.get("extent_mm"),
        }
        a = dirs[0]
        t0 = time.perf_counter()
        run = subprocess.run(
            [*marsprint, "reconstruct", "--left", str(a / "left.png"), "--right", str(a / "right.png"),
             "--left-model", str(a / "left_api_record.json"), "--right-model", str(a / "right_api_record.json"),
             "-o", str(single)], cwd=common.ROOT, capture_output=True, text=True, check=False,
        )  # fmt: skip
        out["single_seconds"] = time.perf_counter() - t0
        if run.returncode == 0:
            sp = json.loads((single / "metrics.json").read_text()).get("printable") or {}
            out["single"] = {"inferred_fraction": sp.get("inferred_fraction"), "watertight": sp.get("watertight")}
        if preview_dir is not None:
            preview_dir.mkdir(parents=True, exist_ok=True)
            for src, name in ((fused, "mosaic_sol395_fused.png"), (single, "mosaic_sol395_single.png")):
                if (src / "preview.png").is_file():
                    _small_png(src / "preview.png", preview_dir / name)
        out["status"] = "ok"
    return out


def _small_png(src: Path, dst: Path, max_side: int = 900) -> None:
    """Copy a preview, shrunk to ``max_side`` px and palette-quantised so it stays small for the README."""
    from PIL import Image

    with Image.open(src) as im:
        im = im.convert("RGB")
        im.thumbnail((max_side, max_side))
        im.quantize(colors=128).save(dst, optimize=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-dir", type=Path, default=None, help="rover pairs (default ../shared/data/curiosity)")
    parser.add_argument("--quick", action="store_true", help="one seed, N = 1 and 2, jobs of 1 and 2 pairs timed")
    parser.add_argument("--seeds", default="0,1,2", help="comma-separated panorama seeds")
    parser.add_argument("--pairs", default="1,2,4,8", help="comma-separated pair counts N")
    parser.add_argument("--binning", type=int, default=1, help="extra frame binning (1: 1288 × 968 as the records)")
    parser.add_argument("--out", type=Path, default=None, help="results JSON (default benchmarks/results/mosaic.json)")
    parser.add_argument("--preview-dir", type=Path, default=None, help="where the sol-395 previews go")
    parser.add_argument("--time-job", type=int, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",") if s]
    binning = args.binning
    if args.time_job is not None:
        print(json.dumps(time_job(seeds[0], args.time_job, binning)))
        return 0
    started = time.perf_counter()
    counts = [int(n) for n in args.pairs.split(",") if n]
    if args.quick:
        seeds, counts = seeds[:1], [n for n in counts if n <= 2]
    rows: list[dict[str, Any]] = []
    figure: dict[str, Any] = {}
    for seed in seeds:
        mine, fig = fused_rows(seed, counts, binning)
        rows += mine
        figure = figure or fig
    summary = summarise(rows)
    print(common.format_table(summary, COLUMNS))
    timing = timing_rows(seeds[0], [n for n in (1, 4, 8) if n <= max(counts)] or [1], binning)
    by_n = {r["n_pairs"]: r for r in timing if "seconds" in r}
    ratio = by_n[4]["seconds"] / by_n[1]["seconds"] if 1 in by_n and 4 in by_n else None
    folder = common.data_folder(args.data_dir, "curiosity")
    preview_dir = args.preview_dir or (None if args.quick else common.ROOT / "docs" / "img")
    real = real_case(folder, preview_dir) if folder is not None else {"status": "no data folder"}
    print(json.dumps({"time_ratio_4_over_1": ratio, "real": real}, indent=1, default=str))
    payload = {
        "binning": binning,
        "size_px": [1288 // binning, 968 // binning],
        "radius_m": RADIUS_M,
        "targets": TARGETS,
        "rows": rows,
        "summary": summary,
        "timing": timing,
        "time_ratio_4_over_1": ratio,
        "real": real,
        "figures": figure,
    }
    common.write_results("mosaic", payload, quick=args.quick, started=started, out=args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
