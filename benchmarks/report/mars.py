"""Section 2 of docs/BENCHMARKS.md: Mars rover pairs — the study's proxy metrics before and after rectification."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common.study import STUDY
from benchmarks.common.tables import format_cell
from benchmarks.report.helpers import (
    METHOD_COLOURS,
    cells,
    md_table,
    method_colour,
    nan_grid,
    opening,
    pyplot,
    save_figure,
)

__all__ = ["mars_section"]

MARS_COLS = [
    ("valid_disparity_fraction", "disp. valid", ".3f"),
    ("valid_depth_fraction", "depth valid", ".3f"),
    ("reprojection_valid_fraction", "reproj. valid", ".3f"),
    ("photometric_error", "photo err", ".3f"),
    ("edge_alignment", "edge corr", ".3f"),
    ("median_disparity_px", "median disp", ".1f"),
    ("median_depth_m", "median depth m", ".2f"),
    ("disparity_gradient", "disp grad", ".3f"),
    ("seconds", "s/pair", ".2f"),
]


def mars_section(data: dict[str, Any] | None, rect: Any, img_dir: Path) -> list[str]:
    out = opening("## 2. Mars rover pairs: the study's proxy metrics, before and after rectification", data, "mars")
    if data is None:
        return out
    study = STUDY["mars"]
    out += [
        f"Source: {data['source']}. *raw* is exactly the study's way: each frame resized to "
        "640×480, no camera model, its fixed calibration (fx = 452.67 px, B = 0.2432 m), its matchers at 96 "
        "disparities. *rectified* uses each pair's own CAHVORE models (the MSL pair: nominal Navcam models), "
        "shrunk to the same 640 px width with the rectified calibration (fx·B now true, so depths are metric and "
        "much of the terrain lies beyond the 10 m range that `depth valid` counts). Fractions are over H·W "
        f"(rectified frames include no-data borders). Learned matchers ran on {len(data['learned_pairs'])} pairs "
        f"({', '.join(data['learned_pairs'])}); `n` says how many pairs each mean covers.",
        "",
    ]
    rows = [
        ["study paper (100 Curiosity pairs)", "raw", "SGBM", "", *cells(study["paper"]["sgbm"], MARS_COLS)],
        ["study paper (100 Curiosity pairs)", "raw", "RAFT-Stereo", "", *cells(study["paper"]["raft"], MARS_COLS)],
        ["study code, these pairs", "raw", "SGBM+WLS", "17", *cells(study["code"]["sgbm-wls"], MARS_COLS)],
    ]
    for r in data["tables"]["summary"]:
        if r.get("status"):
            rows.append(
                ["marsprint", r["stage"], r["method"], "0", f"not run: {r['status']}", *([""] * (len(MARS_COLS) - 1))]
            )
            continue
        who = (
            ("reproduction" if r["method"] in ("sgbm", "sgbm-wls") else "marsprint")
            if r["stage"] == "raw"
            else ("**marsprint best**" if r["method"] == "sgbm-refined" else "marsprint")
        )
        rows.append([who, r["stage"], r["method"], str(r["n"]), *cells(r, MARS_COLS)])
    out += md_table(["source", "input", "method", "n", *(c[1] for c in MARS_COLS)], rows)
    out += _mars_verdict(data["tables"]["summary"], study["code"]["sgbm-wls"])
    if isinstance(rect, list) and rect:
        out += _rectification_table(rect)
    fig = data.get("figures", {}).get("disparity")
    if fig:
        out += [f"![Mars disparity maps]({_plot_mars(fig, img_dir)})", ""]
    out += [f"![Mars per pair]({_plot_mars_pairs(data, img_dir)})", ""]
    return out


def _mars_verdict(summary: list[dict[str, Any]], code: dict[str, float]) -> list[str]:
    """Sentences: what rectification changed per matcher, and how close the reproduction is."""
    by = {(r["stage"], r["method"]): r for r in summary if not r.get("status")}
    changes = []
    for method in ("sgbm", "sgbm-wls", "sgbm-refined", "mccnn", "psmnet"):
        raw, rect = by.get(("raw", method)), by.get(("rectified", method))
        if raw and rect:
            changes.append(
                f"`{method}` {raw['valid_disparity_fraction']:.3f} → {rect['valid_disparity_fraction']:.3f} "
                f"(photometric error {raw['photometric_error']:.3f} → {rect['photometric_error']:.3f})"
            )
    out = []
    if changes:
        out.append("Valid disparity, raw → rectified: " + "; ".join(changes) + ".")
    repro = by.get(("raw", "sgbm-wls"))
    if repro:
        keys = [
            k
            for k in ("valid_disparity_fraction", "valid_depth_fraction", "photometric_error", "median_disparity_px")
            if k in code
        ]
        pairs = ", ".join(f"{k.replace('_', ' ')} {repro[k]:.3f} vs {code[k]:.3f}" for k in keys)
        out.append(f"Our raw SGBM+WLS against the study's code on the same pairs: {pairs}.")
    return out + [""] if out else out


def _rectification_table(rect: list[dict[str, Any]]) -> list[str]:
    study = STUDY["mars"]["raw_misalignment_px"]
    rows = []
    for r in rect:
        rows.append(
            [
                r["pair"],
                r["model"],
                format_cell(r["raw"].get("median_abs_dy_px"), ".2f"),
                format_cell(r["model_only"].get("median_abs_dy_px"), ".3f"),
                format_cell(r["rectified"].get("median_abs_dy_px"), ".3f"),
                str(r["rectified"].get("n_matches", "–")),
            ]
        )
    measured = [
        r
        for r in rect
        if r["raw"].get("median_abs_dy_px") is not None and r["rectified"].get("median_abs_dy_px") is not None
    ]
    groups = [("per-image models", [r for r in measured if "nominal" not in r["model"]]), ("all pairs", measured)]
    for label, group in groups:
        if not group:
            continue
        raw = [r["raw"]["median_abs_dy_px"] for r in group]
        models = [
            r["model_only"]["median_abs_dy_px"] for r in group if r["model_only"].get("median_abs_dy_px") is not None
        ]
        fixed = [r["rectified"]["median_abs_dy_px"] for r in group]
        rows.append(
            [
                f"**mean (worst), {label}: {len(group)}**",
                "",
                f"{np.mean(raw):.2f} ({np.max(raw):.2f})",
                f"{np.mean(models):.3f} ({np.max(models):.3f})" if models else "–",
                f"{np.mean(fixed):.3f} ({np.max(fixed):.3f})",
                "",
            ]
        )
    return [
        "Vertical misalignment (median |Δy| of SIFT matches, px) — what each matcher is fed "
        f"(`benchmarks/rectification.py`); the study measured {study['mean']} px mean, {study['worst']} px worst "
        "on the raw Mars 2020 pairs:",
        "",
    ] + md_table(["pair", "model", "raw", "models only", "rectified + refined", "matches"], rows)


def _plot_mars(fig_data: dict[str, Any], img_dir: Path) -> str:
    plt = pyplot()
    stages = list(fig_data["left"])
    methods = sorted(
        {k.split("/", 1)[1] for k in fig_data["disparity"]},
        key=lambda m: list(METHOD_COLOURS).index(m) if m in METHOD_COLOURS else 99,
    )
    # One colour scale for every map: the rectified maps' 99th percentile (raw maps can be wild).
    rectified = [nan_grid(v) for k, v in fig_data["disparity"].items() if not k.startswith("raw")]
    finite = np.concatenate([m[np.isfinite(m)] for m in rectified]) if rectified else np.zeros(0)
    top = float(np.percentile(finite, 99)) if finite.size else 100.0
    fig, axes = plt.subplots(
        len(stages), len(methods) + 1, figsize=(2.3 * (len(methods) + 1), 2.0 * len(stages)), squeeze=False
    )
    for i, stage in enumerate(stages):
        axes[i, 0].imshow(nan_grid(fig_data["left"][stage]), cmap="gray")
        axes[i, 0].set_title(f"{stage}: left", fontsize=8)
        for j, method in enumerate(methods, start=1):
            key = f"{stage}/{method}"
            if key in fig_data["disparity"]:
                axes[i, j].imshow(nan_grid(fig_data["disparity"][key]), cmap="turbo", vmin=0, vmax=top)
            axes[i, j].set_title(f"{stage}: {method}", fontsize=8)
    for ax in axes.ravel():
        ax.axis("off")
    fig.suptitle(f"{fig_data['pair']}: disparity, 0–{top:.0f} px (white = invalid)", fontsize=9)
    return save_figure(fig, img_dir, "mars_disparity.png")


def _plot_mars_pairs(data: dict[str, Any], img_dir: Path) -> str:
    plt = pyplot()
    rows = [r for r in data["tables"]["pairs"] if r["status"] == "ok"]
    pairs = sorted({r["pair"] for r in rows})
    series = [(s, m) for s in ("raw", "rectified") for m in ("sgbm", "sgbm-refined")]
    by = {(r["pair"], r["stage"], r["method"]): r for r in rows}
    fig, ax = plt.subplots(figsize=(max(6.0, 0.55 * len(pairs)), 3.2))
    width = 0.8 / len(series)
    x = np.arange(len(pairs))
    for k, (stage, method) in enumerate(series):
        vals = [
            by[(p, stage, method)]["valid_disparity_fraction"] if (p, stage, method) in by else np.nan for p in pairs
        ]
        ax.bar(
            x + (k - len(series) / 2 + 0.5) * width,
            vals,
            width,
            color=method_colour(method),
            alpha=0.45 if stage == "raw" else 1.0,
            label=f"{method}, {stage}",
        )
    ax.set_xticks(
        x, [p.replace("_ncam", "").replace("_sclk", " ")[:22] for p in pairs], rotation=60, ha="right", fontsize=7
    )
    ax.set_ylabel("valid disparity fraction")
    ax.legend(fontsize=7, ncol=4)
    ax.set_title("Mars pairs: valid disparity, raw (study's way) vs rectified")
    return save_figure(fig, img_dir, "mars_per_pair.png")
