"""Section 6 of docs/BENCHMARKS.md: speed and scale — the job against the study's, stages, memory, scaling."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common.tables import format_cell
from benchmarks.report.helpers import md_table, opening, pyplot, save_figure, times_ratio

__all__ = ["speed_section"]


def speed_section(data: dict[str, Any] | None, img_dir: Path) -> list[str]:
    out = opening("## 6. Speed and scale", data, "speed")
    if data is None:
        return out
    study = data["study"]
    stage_names: list[str] = []
    for job in data["jobs"]:
        for row in job["rows"]:
            stage_names += [s for s in row["stages"] if s not in stage_names]
    # Pipeline order, the study way's clean-up + Poisson beside our completion.
    order = [
        "inputs",
        "stereo",
        "depth",
        "cleanup",
        "poisson",
        "completion",
        "printable",
        "export",
        "metrics",
        "preview",
    ]
    stage_names.sort(key=lambda s: order.index(s) if s in order else len(order))
    rows = []
    figures = {
        "synthetic": (study["job_synthetic_s"], study["job_synthetic_printable_s"]),
        "Mars": (study["job_mars2020_s"], study["job_mars2020_printable_s"]),
    }
    for job in data["jobs"]:
        case = job["rows"][0]["case"]
        total, printable = figures["synthetic" if case.startswith("synthetic") else "Mars"]
        rows.append(
            [
                case,
                "study code (paper-notes, this machine kind)",
                f"{total:.1f}",
                *(f"{printable:.1f}" if s == "printable" else "" for s in stage_names),
                f"{study['peak_rss_gb'][0] * 1024:.0f}–{study['peak_rss_gb'][1] * 1024:.0f}",
                "",
                "",
            ]
        )
        for r in job["rows"]:
            label = f"**{r['way']}**" if r["way"] == "ours, the same job" else r["way"]
            if r.get("config"):
                label += f" ({r['config']})"
            rows.append(
                [
                    case,
                    label,
                    f"{r['total_seconds']:.2f}",
                    *(format_cell(r["stages"].get(s), ".2f") for s in stage_names),
                    f"{r['peak_rss_mb']:.0f}",
                    f"{r['printable_faces']:,}",
                    "yes" if r["watertight"] else "no",
                ]
            )
    out += [
        "One 640×480 job: the study's way vs ours running the same job (SGBM-WLS → Poisson → voxel printable at "
        "220; ours also writes disparity/depth/PLY files and renders the preview), and ours with the default "
        "configuration (sgbm-refined → terrain → solid, STL+OBJ+3MF). Seconds per stage; the study way's "
        "`cleanup` + `poisson` correspond to our `completion`.",
        "",
    ]
    out += md_table(["case", "way", "total s", *stage_names, "peak RSS MB", "print faces", "watertight"], rows)
    verdict = []
    for job in data["jobs"]:
        case = job["rows"][0]["case"]
        ours = job["rows"][1]["total_seconds"]
        total = figures["synthetic" if case.startswith("synthetic") else "Mars"][0]
        verdict.append(
            f"{case}: ours {ours:.2f} s for the same job — {times_ratio(total, ours)} faster than the study "
            f"code's {total:.1f} s, {job['ratio_same_job']:.2f}× faster than our re-implementation of its "
            f"steps measured in the same run; target ≤ {study['target_job_s']:.0f} s "
            + ("**met**" if ours <= study["target_job_s"] else "**missed**")
            + "."
        )
    out += [" ".join(verdict), ""]
    out += _rss_table(data, stage_names)
    out += ["The steps marsprint replaced, timed on identical inputs in the same run:", ""]
    out += md_table(
        ["step", "study's way", "ours", "study s", "ours s", "speed-up", "study output", "our output"],
        [
            [
                s["step"],
                s["study"],
                s["ours"],
                f"{s['study_seconds']:.3f}",
                f"{s['ours_seconds']:.3f}",
                f"{s['ratio']:.1f}×",
                s["study_out"],
                s["ours_out"],
            ]
            for s in data["steps"]
        ],
    )
    out += [f"![Speed breakdown]({_plot_speed(data, stage_names, img_dir)})", ""]
    large = data.get("large_job")
    if large:
        names = list(large["rows"][0]["stages"])
        out += [
            f"Large job: {large['rows'][0]['case']}, rendered in {large['render_seconds']:.1f} s; matching runs at "
            "the work size below:",
            "",
        ]
        out += md_table(
            ["way", "work size", "total s", *names, "peak RSS MB", "print faces"],
            [
                [
                    r["way"],
                    "×".join(map(str, r["work_size"])),
                    f"{r['total_seconds']:.2f}",
                    *(format_cell(r["stages"].get(s), ".2f") for s in names),
                    f"{r['peak_rss_mb']:.0f}",
                    f"{r['printable_faces']:,}",
                ]
                for r in large["rows"]
            ],
        )
    abl = data.get("ablation")
    if abl:
        all_runs = (
            f"; all {abl['all_methods_runs']} runs (5 methods) {abl['all_methods_wall_seconds']:.1f} s"
            if abl.get("all_methods_wall_seconds")
            else ""
        )
        out += [
            f"**Ablation**: the study's {abl['runs']} runs (its 3 methods × 12 cases) took "
            f"{abl['wall_seconds']:.1f} s wall in {abl['processes']} processes ({abl['cpu_seconds_in_methods']:.1f} s "
            f"inside the completion methods){all_runs}; the study's code: {abl['study_code_seconds']:.0f} s "
            f"({times_ratio(abl['study_code_seconds'], abl['wall_seconds'])} faster); target ≤ "
            f"{study['target_ablation_s']:.0f} s "
            + ("**met**" if abl["wall_seconds"] <= study["target_ablation_s"] else "**missed**")
            + ".",
            "",
        ]
    tp = data.get("throughput")
    if tp:
        out += [
            "Throughput of the service (Redis, API and Celery workers started as processes from the compose "
            "file's commands, `scripts/bench_workers.py`; a batch of 640×480 jobs submitted at once, timed to the "
            "last final state):",
            "",
        ]
        out += md_table(
            ["workers", "jobs", "succeeded", "wall s", "jobs / min"],
            [
                [
                    str(r["workers"]),
                    str(r["jobs"]),
                    str(r["succeeded"]),
                    f"{r['wall_s']:.1f}",
                    f"{r['jobs_per_min']:.1f}",
                ]
                for r in tp
            ],
        )
    out += _scaling_tables(data, img_dir)
    return out


def _rss_table(data: dict[str, Any], stage_names: list[str]) -> list[str]:
    """Peak resident memory (MB) of the process during each stage, every job of the speed table."""
    jobs = [r for job in data["jobs"] for r in job["rows"]] + list((data.get("large_job") or {}).get("rows", []))
    rows = [
        [r["case"], r["way"], *(format_cell(r.get("stages_rss_mb", {}).get(s), ".0f") for s in stage_names)]
        for r in jobs
        if r.get("stages_rss_mb")
    ]
    if not rows:
        return []
    return ["Peak resident memory of the process during each stage, MB (sampled every 20 ms):", ""] + md_table(
        ["case", "way", *stage_names], rows
    )


def _scaling_tables(data: dict[str, Any], img_dir: Path) -> list[str]:
    out: list[str] = []
    sizes = data.get("size_scaling")
    if sizes:
        names = list(sizes["rows"][0]["stages"])
        out += [
            f"Default job against image size (one synthetic scene rendered at the largest size in "
            f"{sizes['render_seconds']:.0f} s, area-downsampled; matching is capped at 1.4 MP work size; peak RSS is "
            "the process's, which also holds the rendered scene):",
            "",
        ]
        out += md_table(
            ["MP", "size", "work size", "points", "total s", *names, "peak RSS MB"],
            [
                [
                    f"{r['megapixels']:g}",
                    "×".join(map(str, r["size"])),
                    "×".join(map(str, r["work_size"])),
                    f"{r['visible_points']:,}",
                    f"{r['total_seconds']:.2f}",
                    *(format_cell(r["stages"].get(s), ".2f") for s in names),
                    f"{r['peak_rss_mb']:.0f}",
                ]
                for r in sizes["rows"]
            ],
        )
    points = data.get("point_scaling")
    if points:
        names = list(points[0]["seconds"])
        out += ["Point-count scaling (the scene's true depth back-projected at stride 1, subsampled; seconds):", ""]
        out += md_table(
            ["points", *names, "Poisson faces", "peak RSS MB"],
            [
                [
                    f"{r['points']:,}",
                    *(f"{r['seconds'][s]:.3f}" for s in names),
                    f"{r['poisson_faces']:,}",
                    f"{r['peak_rss_mb']:.0f}",
                ]
                for r in points
            ],
        )
    if sizes or points:
        out += [f"![Scaling]({_plot_scaling(sizes, points, img_dir)})", ""]
    return out


def _plot_speed(data: dict[str, Any], stage_names: list[str], img_dir: Path) -> str:
    plt = pyplot()
    bars = [(f"{job['rows'][0]['case'][:28]}\n{r['way']}", r["stages"]) for job in data["jobs"] for r in job["rows"]]
    fig, ax = plt.subplots(figsize=(9, 0.45 * len(bars) + 1.6))
    cmap = plt.get_cmap("tab10")
    left = np.zeros(len(bars))
    for k, stage in enumerate(stage_names):
        vals = np.array([stages.get(stage, 0.0) for _, stages in bars])
        ax.barh(np.arange(len(bars)), vals, left=left, color=cmap(k % 10), label=stage)
        left += vals
    ax.set_yticks(np.arange(len(bars)), [b[0] for b in bars], fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel("seconds")
    ax.axvline(data["study"]["target_job_s"], color="k", ls="--", lw=0.8)
    ax.legend(fontsize=7, ncol=len(stage_names), loc="upper center", bbox_to_anchor=(0.5, -0.18), frameon=False)
    study = data["study"]
    ax.set_title(
        f"One 640×480 job, per stage (dashed: {study['target_job_s']:.0f} s target; the study's code, off scale: "
        f"{study['job_synthetic_s']} s synthetic, {study['job_mars2020_s']:.0f} s Mars 2020)",
        fontsize=9,
    )
    return save_figure(fig, img_dir, "speed_breakdown.png")


def _plot_scaling(sizes: dict[str, Any] | None, points: list[dict[str, Any]] | None, img_dir: Path) -> str:
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4))
    if sizes:
        mp = [r["megapixels"] for r in sizes["rows"]]
        axes[0].plot(mp, [r["total_seconds"] for r in sizes["rows"]], "o-k", label="total")
        for stage in sizes["rows"][0]["stages"]:
            axes[0].plot(mp, [r["stages"].get(stage, np.nan) for r in sizes["rows"]], ".--", label=stage, lw=0.8)
        axes[0].set_xlabel("image megapixels")
        axes[0].set_ylabel("seconds")
        axes[0].set_title("default job vs image size", fontsize=9)
        axes[0].legend(fontsize=6, ncol=2)
    if points:
        n = [r["points"] for r in points]
        for stage in points[0]["seconds"]:
            axes[1].loglog(n, [r["seconds"][stage] for r in points], "o-", label=stage)
        axes[1].set_xlabel("points")
        axes[1].set_ylabel("seconds")
        axes[1].set_title("steps vs point count", fontsize=9)
        axes[1].legend(fontsize=7)
    return save_figure(fig, img_dir, "scaling.png")
