"""Section 1 of docs/BENCHMARKS.md: Middlebury scenes with ground truth — table, verdict, per-scene figures."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common.study import STUDY
from benchmarks.report.helpers import cells, md_table, method_colour, nan_grid, opening, pyplot, save_figure

__all__ = ["middlebury_section"]

#: Stereo metric columns of the Middlebury table: (key, label, format).
MB_COLS = [
    ("valid", "valid", ".3f"),
    ("mae_both_valid", "MAE px", ".3f"),
    ("mae_all_gt", "MAE all-GT", ".3f"),
    ("rmse_both_valid", "RMSE", ".2f"),
    ("bad_1", "Bad-1", ".3f"),
    ("bad_2", "Bad-2", ".3f"),
    ("bad_4", "Bad-4", ".3f"),
    ("seconds", "s/scene", ".2f"),
]


def middlebury_section(data: dict[str, Any] | None, img_dir: Path) -> list[str]:
    out = opening("## 1. Middlebury (real scenes with ground truth)", data, "middlebury")
    if data is None:
        return out
    study = STUDY["middlebury"]
    means = {m["method"]: m for m in data["means"]}
    n_scenes = len({r["scene"] for r in data["rows"]})
    out += [
        f"{n_scenes} scenes (`../shared/data/middlebury`, quarter/third size, full GT; every GT pixel counts). "
        "MAE/RMSE are over pixels where both GT and prediction are valid (the study's way); *MAE all-GT* "
        "is over every GT pixel, a missing prediction filled with the nearest prediction on its row (see "
        "`metrics/stereo.py`). The study's matchers search its fixed 96 disparities; `sgbm-refined` and the "
        "learned matchers use each scene's calibrated `ndisp`.",
        "",
    ]
    rows = [
        ["study paper", "SGBM (its settings)", *cells(study["paper"]["sgbm"], MB_COLS)],
        ["study paper", "RAFT-Stereo (Middlebury ckpt)", *cells(study["paper"]["raft"], MB_COLS)],
        ["study code, here", "SGBM (96 disp.)", *cells(study["code"]["sgbm"], MB_COLS)],
        ["study code, here", "SGBM+WLS", *cells(study["code"]["sgbm-wls"], MB_COLS)],
    ]
    labels = {
        "sgbm": ("reproduction", "sgbm (study's settings)"),
        "sgbm-wls": ("reproduction", "sgbm-wls (study's settings)"),
        "sgbm-refined": ("**marsprint best classical**", "sgbm-refined"),
        "mccnn": ("marsprint learned", "mccnn (MC-CNN-fast, Middlebury-trained cost + SGM)"),
        "psmnet": ("marsprint learned", "psmnet (KITTI-2015 weights)"),
        "raft": ("marsprint learned", "raft (RAFT-Stereo, our implementation)"),
    }
    for method, (who, label) in labels.items():
        if method in means:
            n = int(str(means[method]["scene"]).split("(")[-1].rstrip(")"))
            rows.append([who, f"{label} [{n} scenes]", *cells(means[method], MB_COLS)])
        elif method in data.get("skipped", {}):
            rows.append([who, label, f"not run: {data['skipped'][method]}", *["" for _ in MB_COLS[1:]]])
    out += md_table(["source", "method", *(c[1] for c in MB_COLS)], rows)
    out += _middlebury_verdict(data, means, study["target"])
    out += _middlebury_per_scene(data)
    figures = data.get("figures", {}).get("error_maps")
    if figures:
        out += [f"![Middlebury error maps]({_plot_error_maps(figures, img_dir)})", ""]
    out += [f"![Middlebury per scene]({_plot_per_scene(data, img_dir)})", ""]
    return out


def _middlebury_verdict(data: dict[str, Any], means: dict[str, Any], target: dict[str, float]) -> list[str]:
    best = means.get("sgbm-refined")
    out: list[str] = []
    if best:
        checks = [
            ("valid", best["valid"], ">=", target["valid"]),
            ("both-valid MAE", best["mae_both_valid"], "<=", target["mae_both_valid"]),
            ("Bad-4", best["bad_4"], "<=", target["bad_4"]),
        ]
        parts = []
        for name, value, op, goal in checks:
            ok = value >= goal if op == ">=" else value <= goal
            parts.append(
                f"{name} {value:.3f} ({'meets' if ok else 'misses'} {op} {goal}"
                + ("" if ok else f" by {abs(value - goal):.3f}")
                + ")"
            )
        out.append(
            "**Target for our best classical** (valid ≥ 0.85, MAE ≤ 1.2 px, Bad-4 ≤ 0.06): " + "; ".join(parts) + "."
        )
    for learned in ("mccnn", "psmnet"):
        if learned not in means or not best:
            continue
        scenes = {r["scene"] for r in data["rows"] if r["method"] == learned}
        same = [r for r in data["rows"] if r["method"] == "sgbm-refined" and r["scene"] in scenes]
        classical = float(np.mean([r["mae_both_valid"] for r in same])) if same else math.nan
        mae = means[learned]["mae_both_valid"]
        verdict = "below" if mae < classical else "above"
        out.append(
            f"`{learned}` MAE {mae:.3f} px vs `sgbm-refined` {classical:.3f} px on the same {len(scenes)} "
            f"scenes: {verdict} the classical MAE (valid {means[learned]['valid']:.3f} vs "
            f"{float(np.mean([r['valid'] for r in same])):.3f})."
        )
    return out + [""] if out else out


def _middlebury_per_scene(data: dict[str, Any]) -> list[str]:
    methods = [m["method"] for m in data["means"]]
    scenes = sorted({r["scene"] for r in data["rows"]})
    by = {(r["scene"], r["method"]): r for r in data["rows"]}
    rows = []
    for scene in scenes:
        row = [scene]
        for method in methods:
            r = by.get((scene, method))
            row.append("–" if r is None else f"{r['mae_both_valid']:.2f} / {r['bad_4']:.3f} / {r['valid']:.2f}")
        rows.append(row)
    return ["Per scene — MAE px / Bad-4 / valid:", ""] + md_table(["scene", *methods], rows)


def _plot_error_maps(fig_data: dict[str, Any], img_dir: Path) -> str:
    plt = pyplot()
    methods = [k for k in fig_data if k not in ("scene", "gt")]
    fig, axes = plt.subplots(1, len(methods) + 1, figsize=(2.6 * (len(methods) + 1), 2.4))
    gt = nan_grid(fig_data["gt"])
    axes[0].imshow(gt, cmap="viridis")
    axes[0].set_title(f"{fig_data['scene']}: GT disparity", fontsize=8)
    for ax, method in zip(axes[1:], methods, strict=True):
        im = ax.imshow(np.clip(nan_grid(fig_data[method]), 0, 4), cmap="magma", vmin=0, vmax=4)
        ax.set_title(f"{method}: |error|", fontsize=8)
    for ax in axes:
        ax.axis("off")
    fig.colorbar(im, ax=axes, fraction=0.015, label="|error| px (clipped at 4; white: no prediction)")
    return save_figure(fig, img_dir, "middlebury_error_maps.png")


def _plot_per_scene(data: dict[str, Any], img_dir: Path) -> str:
    plt = pyplot()
    methods = [m["method"] for m in data["means"]]
    scenes = sorted({r["scene"] for r in data["rows"]})
    by = {(r["scene"], r["method"]): r for r in data["rows"]}
    fig, axes = plt.subplots(2, 1, figsize=(max(6.0, 0.75 * len(scenes) * len(methods) / 3), 5.5), sharex=True)
    width = 0.8 / len(methods)
    x = np.arange(len(scenes))
    for k, method in enumerate(methods):
        for ax, key in zip(axes, ("mae_both_valid", "bad_4"), strict=True):
            vals = [by[(s, method)][key] if (s, method) in by else np.nan for s in scenes]
            ax.bar(x + (k - len(methods) / 2 + 0.5) * width, vals, width, label=method, color=method_colour(method))
    axes[0].set_ylabel("MAE px (both valid)")
    axes[1].set_ylabel("Bad-4")
    axes[1].set_xticks(x, scenes, rotation=45, ha="right", fontsize=8)
    axes[0].legend(fontsize=7, ncol=len(methods))
    axes[0].set_title("Middlebury per scene")
    return save_figure(fig, img_dir, "middlebury_per_scene.png")
