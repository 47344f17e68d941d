"""Write docs/BENCHMARKS.md and its plots from benchmarks/results/*.json.

    python -m benchmarks.report [--results-dir benchmarks/results] [--doc docs/BENCHMARKS.md] [--img-dir docs/img]

Every table puts the study's figure (its paper, and its code run here where measured), our
reproduction of the study's configuration and our best configuration side by side.  Nothing
is measured here: a table whose results file is missing says so.  The figures are drawn from
the downsampled maps the benchmarks store in their JSON.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import common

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
COMPLETION_COLS = [
    ("chamfer", "Chamfer", ".4f"),
    ("coverage", "coverage", ".3f"),
    ("novelty", "novelty", ".3f"),
    ("vertices", "verts", ",.0f"),
    ("faces", "tris", ",.0f"),
    ("components", "CC", ".1f"),
    ("lcc", "LCC", ".3f"),
    ("inferred_fraction", "inferred", ".3f"),
    ("seconds", "s", ".2f"),
]
ABLATION_COLS = [
    ("chamfer", "Chamfer", ".4f"),
    ("coverage", "coverage", ".3f"),
    ("novelty", "novelty", ".3f"),
    ("components", "CC", ".1f"),
    ("lcc", "LCC", ".3f"),
    ("seconds", "s/run", ".2f"),
]
E2E_COLS = [
    ("disp_valid", "disp. valid", ".3f"),
    ("disp_mae", "disp. MAE px", ".3f"),
    ("disp_bad_1", "Bad-1", ".3f"),
    ("disp_bad_4", "Bad-4", ".3f"),
    ("chamfer", "Chamfer", ".4f"),
    ("coverage", "coverage", ".3f"),
    ("novelty", "novelty", ".3f"),
    ("inferred_fraction", "inferred (print top)", ".3f"),
    ("watertight", "watertight", ".2f"),
    ("seconds", "job s", ".2f"),
]
PRINT_COLS = [
    ("vertices", "verts", ",.0f"),
    ("faces", "faces", ",.0f"),
    ("components", "CC", ".2f"),
    ("lcc", "LCC", ".3f"),
    ("watertight", "watertight", ".2f"),
    ("volume_mm3", "volume mm³", ",.0f"),
    ("inferred_fraction", "inferred", ".3f"),
    ("seconds", "build s", ".2f"),
]
METHOD_COLOURS = {
    "sgbm": "#9a9a9a",
    "sgbm-wls": "#6f6f6f",
    "sgbm-refined": "#c8553d",
    "mccnn": "#3d7cc8",
    "psmnet": "#6a4cad",
    "raft": "#2e9e6b",
    "alpha": "#9a9a9a",
    "poisson": "#6f6f6f",
    "hybrid": "#b0a070",
    "diffusion": "#3d7cc8",
    "terrain": "#c8553d",
}


# --------------------------------------------------------------------------- helpers


def md_table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    """Markdown table lines."""
    out = ["| " + " | ".join(headers) + " |", "| " + " | ".join("---" for _ in headers) + " |"]
    out += ["| " + " | ".join(row) + " |" for row in rows]
    return out + [""]


def cells(values: dict[str, Any] | None, cols: Sequence[tuple[str, str, str]]) -> list[str]:
    """Format one row's metric cells (– where missing)."""
    values = values or {}
    return [common.format_cell(values.get(key), fmt) for key, _, fmt in cols]


def load_note(data: dict[str, Any] | None) -> str:
    """One line saying when, how loaded and how long a benchmark ran."""
    if not data or "meta" not in data:
        return ""
    m = data["meta"]
    loaded = " — **machine loaded**: absolute times are pessimistic, ratios within the run hold" if m["loaded"] else ""
    quick = " (quick variant)" if m.get("quick") else ""
    return (
        f"_Measured {m['finished']}{quick}, commit {m['commit']}, {m['cpus']} cores, load average "
        f"{m['loadavg_1m']} (1 min) at the end, {m['wall_seconds']:.0f} s wall{loaded}._\n"
    )


def missing(name: str) -> list[str]:
    return [f"_Not run: `benchmarks/results/{name}.json` is missing (run `make bench`)._", ""]


def _colour(method: str) -> str:
    return METHOD_COLOURS.get(method, "#444444")


def _grid(values: Any) -> np.ndarray:
    return np.array([[np.nan if v is None else v for v in row] for row in values], dtype=np.float64)


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    return plt


def _save(fig: Any, img_dir: Path, name: str) -> str:
    img_dir.mkdir(parents=True, exist_ok=True)
    fig.savefig(img_dir / name, dpi=110, bbox_inches="tight")
    _plt().close(fig)
    return f"img/{name}"


def _cloud(row: dict[str, Any]) -> tuple[bool, str]:
    """(is it our configuration, the cloud's description) from a ``"<whose>: <description>"`` label."""
    whose, _, text = str(row["cloud"]).partition(": ")
    return whose == "marsprint", text


def _pct(a: float | None, b: float | None) -> str:
    if a is None or b is None or not b:
        return "–"
    return f"{a / b:.1f}×"


# --------------------------------------------------------------------------- 1 Middlebury


def middlebury_section(data: dict[str, Any] | None, img_dir: Path) -> list[str]:
    out = ["## 1. Middlebury (real scenes with ground truth)", ""]
    if data is None:
        return out + missing("middlebury")
    study = common.STUDY["middlebury"]
    means = {m["method"]: m for m in data["means"]}
    n_scenes = len({r["scene"] for r in data["rows"]})
    out += [
        load_note(data),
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
    plt = _plt()
    methods = [k for k in fig_data if k not in ("scene", "gt")]
    fig, axes = plt.subplots(1, len(methods) + 1, figsize=(2.6 * (len(methods) + 1), 2.4))
    gt = _grid(fig_data["gt"])
    axes[0].imshow(gt, cmap="viridis")
    axes[0].set_title(f"{fig_data['scene']}: GT disparity", fontsize=8)
    for ax, method in zip(axes[1:], methods, strict=True):
        im = ax.imshow(np.clip(_grid(fig_data[method]), 0, 4), cmap="magma", vmin=0, vmax=4)
        ax.set_title(f"{method}: |error|", fontsize=8)
    for ax in axes:
        ax.axis("off")
    fig.colorbar(im, ax=axes, fraction=0.015, label="|error| px (clipped at 4; white: no prediction)")
    return _save(fig, img_dir, "middlebury_error_maps.png")


def _plot_per_scene(data: dict[str, Any], img_dir: Path) -> str:
    plt = _plt()
    methods = [m["method"] for m in data["means"]]
    scenes = sorted({r["scene"] for r in data["rows"]})
    by = {(r["scene"], r["method"]): r for r in data["rows"]}
    fig, axes = plt.subplots(2, 1, figsize=(max(6.0, 0.75 * len(scenes) * len(methods) / 3), 5.5), sharex=True)
    width = 0.8 / len(methods)
    x = np.arange(len(scenes))
    for k, method in enumerate(methods):
        for ax, key in zip(axes, ("mae_both_valid", "bad_4"), strict=True):
            vals = [by[(s, method)][key] if (s, method) in by else np.nan for s in scenes]
            ax.bar(x + (k - len(methods) / 2 + 0.5) * width, vals, width, label=method, color=_colour(method))
    axes[0].set_ylabel("MAE px (both valid)")
    axes[1].set_ylabel("Bad-4")
    axes[1].set_xticks(x, scenes, rotation=45, ha="right", fontsize=8)
    axes[0].legend(fontsize=7, ncol=len(methods))
    axes[0].set_title("Middlebury per scene")
    return _save(fig, img_dir, "middlebury_per_scene.png")


# --------------------------------------------------------------------------- 2 Mars


def mars_section(data: dict[str, Any] | None, rect: Any, img_dir: Path) -> list[str]:
    out = ["## 2. Mars rover pairs: the study's proxy metrics, before and after rectification", ""]
    if data is None:
        return out + missing("mars")
    study = common.STUDY["mars"]
    out += [
        load_note(data),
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
    study = common.STUDY["mars"]["raw_misalignment_px"]
    rows = []
    for r in rect:
        rows.append(
            [
                r["pair"],
                r["model"],
                common.format_cell(r["raw"].get("median_abs_dy_px"), ".2f"),
                common.format_cell(r["model_only"].get("median_abs_dy_px"), ".3f"),
                common.format_cell(r["rectified"].get("median_abs_dy_px"), ".3f"),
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
    plt = _plt()
    stages = list(fig_data["left"])
    methods = sorted(
        {k.split("/", 1)[1] for k in fig_data["disparity"]},
        key=lambda m: list(METHOD_COLOURS).index(m) if m in METHOD_COLOURS else 99,
    )
    # One colour scale for every map: the rectified maps' 99th percentile (raw maps can be wild).
    rectified = [_grid(v) for k, v in fig_data["disparity"].items() if not k.startswith("raw")]
    finite = np.concatenate([m[np.isfinite(m)] for m in rectified]) if rectified else np.zeros(0)
    top = float(np.percentile(finite, 99)) if finite.size else 100.0
    fig, axes = plt.subplots(
        len(stages), len(methods) + 1, figsize=(2.3 * (len(methods) + 1), 2.0 * len(stages)), squeeze=False
    )
    for i, stage in enumerate(stages):
        axes[i, 0].imshow(_grid(fig_data["left"][stage]), cmap="gray")
        axes[i, 0].set_title(f"{stage}: left", fontsize=8)
        for j, method in enumerate(methods, start=1):
            key = f"{stage}/{method}"
            if key in fig_data["disparity"]:
                axes[i, j].imshow(_grid(fig_data["disparity"][key]), cmap="turbo", vmin=0, vmax=top)
            axes[i, j].set_title(f"{stage}: {method}", fontsize=8)
    for ax in axes.ravel():
        ax.axis("off")
    fig.suptitle(f"{fig_data['pair']}: disparity, 0–{top:.0f} px (white = invalid)", fontsize=9)
    return _save(fig, img_dir, "mars_disparity.png")


def _plot_mars_pairs(data: dict[str, Any], img_dir: Path) -> str:
    plt = _plt()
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
            color=_colour(method),
            alpha=0.45 if stage == "raw" else 1.0,
            label=f"{method}, {stage}",
        )
    ax.set_xticks(
        x, [p.replace("_ncam", "").replace("_sclk", " ")[:22] for p in pairs], rotation=60, ha="right", fontsize=7
    )
    ax.set_ylabel("valid disparity fraction")
    ax.legend(fontsize=7, ncol=4)
    ax.set_title("Mars pairs: valid disparity, raw (study's way) vs rectified")
    return _save(fig, img_dir, "mars_per_pair.png")


# --------------------------------------------------------------------------- 3 completion on real clouds


def completion_section(data: dict[str, Any] | None, img_dir: Path) -> list[str]:
    out = ["## 3. Completion on the real rover clouds", ""]
    if data is None:
        return out + missing("completion_real")
    study = common.STUDY["completion"]
    keys = study["keys"]
    out += [
        load_note(data),
        f"Source: {data['source']}. Each mesh is scored against the visible cloud it was built "
        "from (the study's protocol: 5 000 samples, τ = 1 % of the diagonal), so coverage rewards reaching every "
        "measured point and novelty counts what a method adds beyond the measurements — which a hole-filling "
        "completion must do; *inferred* is the vertex fraction flagged inferred. `n` = pairs where the method "
        "produced a mesh (failures listed below).",
        "",
    ]
    rows = []
    for stereo, table in study["paper"].items():
        for method, values in table.items():
            rows.append(
                [
                    f"study paper ({stereo.upper()})",
                    method,
                    "",
                    *cells(dict(zip(keys, values, strict=True)), COMPLETION_COLS),
                ]
            )
    for r in data["tables"]["summary"]:
        ours, cloud = _cloud(r)
        who = ("**marsprint best**" if r["method"] == "terrain" else "marsprint") if ours else "reproduction"
        rows.append([f"{who}: {cloud}", r["method"], str(r["n"]), *cells(r, COMPLETION_COLS)])
    out += md_table(["source: cloud", "completion", "n", *(c[1] for c in COMPLETION_COLS)], rows)
    failures = data["tables"].get("failures") or []
    if failures:
        counts: dict[tuple[str, str], int] = {}
        for f in failures:
            counts[(f["cloud"], f["status"])] = counts.get((f["cloud"], f["status"]), 0) + 1
        out += [
            "Failures (typed pipeline errors): "
            + "; ".join(f"{c}: {n} × `{s}`" for (c, s), n in counts.items())
            + " — e.g. a pair whose calibrated terrain lies wholly beyond 10 m leaves no cloud.",
            "",
        ]
    examples = data.get("figures", {}).get("examples")
    if examples:
        out += [f"![Completion examples]({_plot_completion(examples, img_dir)})", ""]
    return out


def _plot_completion(examples: dict[str, Any], img_dir: Path) -> str:
    plt = _plt()
    clouds = list(examples)
    panels = list(next(iter(examples.values()))["panels"])
    fig, axes = plt.subplots(len(clouds), len(panels), figsize=(2.3 * len(panels), 2.0 * len(clouds)), squeeze=False)
    for i, cloud in enumerate(clouds):
        ex = examples[cloud]["panels"]
        depths = [_grid(p["depth"]) for p in ex.values()]
        finite = np.concatenate([d[np.isfinite(d)] for d in depths if np.isfinite(d).any()])
        lo, hi = np.percentile(finite, [2, 98]) if finite.size else (0.0, 1.0)
        for j, name in enumerate(panels):
            ax = axes[i, j]
            if name in ex:
                depth = _grid(ex[name]["depth"])
                ax.imshow(depth, cmap="copper", vmin=lo, vmax=hi)
                if "inferred" in ex[name]:
                    inferred = _grid(ex[name]["inferred"]) > 0.5
                    overlay = np.zeros((*inferred.shape, 4))
                    overlay[inferred] = (0.25, 0.55, 1.0, 0.6)
                    ax.imshow(overlay)
            ax.set_title(f"{name}" + (" (visible depth)" if name == "input" else ""), fontsize=8)
            ax.axis("off")
        axes[i, 0].text(
            -0.05,
            0.5,
            cloud.split(":")[0],
            transform=axes[i, 0].transAxes,
            rotation=90,
            va="center",
            ha="right",
            fontsize=8,
        )
    fig.suptitle(
        "Completed surfaces seen from the left camera (depth: dark near, light far; blue = inferred)", fontsize=9
    )
    return _save(fig, img_dir, "completion_examples.png")


# --------------------------------------------------------------------------- 4 ablation + end to end


def ablation_section(data: dict[str, Any] | None, e2e: dict[str, Any] | None, img_dir: Path) -> list[str]:
    out = ["## 4. Synthetic ablation (the study's 4 terrains × 3 masks)", ""]
    if data is None:
        out += missing("ablation")
    else:
        study = common.STUDY["ablation"]
        keys = study["keys"]
        summary = data["summary"]
        n_runs = sum(1 for r in data["cases"] if r["method"] != "truth")
        out += [
            f"{n_runs} runs, {data['jobs']} processes, {data['wall_seconds']:.1f} s wall "
            "(`benchmarks/ablation.py`). Metrics against points on the true surface.",
            "",
        ]
        rows = []
        for method, values in study["paper"].items():
            rows.append(["study paper", method, *cells(dict(zip(keys, values, strict=True)), ABLATION_COLS)])
        for method, values in study["code"].items():
            rows.append(["study code, here", method, *cells(dict(zip(keys, values, strict=True)), ABLATION_COLS)])
        rows.append(
            [
                "study: protocol floor",
                "true surface",
                *cells(dict(zip(keys, study["truth"], strict=True)), ABLATION_COLS),
            ]
        )
        for method, values in summary.items():
            who = (
                "ours: protocol floor"
                if method == "truth"
                else "**marsprint best**"
                if method == "terrain"
                else "reproduction"
            )
            rows.append([who, "true surface" if method == "truth" else method, *cells(values, ABLATION_COLS)])
        out += md_table(["source", "completion", *(c[1] for c in ABLATION_COLS)], rows)
        if "terrain" in summary and "diffusion" in summary:
            t, d = summary["terrain"], summary["diffusion"]
            wins = [t["chamfer"] < d["chamfer"], t["coverage"] > d["coverage"], t["novelty"] < d["novelty"]]
            out += [
                f"`default` (= terrain) vs the study's diffusion fill: Chamfer {t['chamfer']:.4f} vs "
                f"{d['chamfer']:.4f}, coverage {t['coverage']:.3f} vs {d['coverage']:.3f}, novelty "
                f"{t['novelty']:.3f} vs {d['novelty']:.3f} — "
                + ("**beats it on all three**." if all(wins) else f"wins {sum(wins)} of 3."),
                "",
            ]
        out += _ablation_family(data)
        out += [f"![Ablation per case]({_plot_ablation(data, img_dir)})", ""]
    out += ["### 4b. Synthetic Mars scenes end to end (stereo → completion → printable)", ""]
    if e2e is None:
        return out + missing("endtoend")
    out += [
        load_note(e2e),
        f"{e2e['scenes']} scenes from `synth.make_scene` (rig: {e2e['rig']}) through "
        "`run.reconstruct` exactly as a job runs (files, preview), scored against the known geometry: disparity "
        "against the true disparity, the completed surface against points sampled on the true surface — the "
        "validation the study says it lacked. *inferred* is the inferred area fraction of the print's top.",
        "",
    ]
    rows = []
    for r in e2e["tables"]["summary"]:
        who = (
            "**marsprint best**"
            if r["config"].startswith("marsprint: sgbm-refined")
            else ("reproduction" if r["config"].startswith("study") else "marsprint")
        )
        rows.append([who, r["config"].split(": ", 1)[1], str(r["n"]), *cells(r, E2E_COLS)])
    out += md_table(["source", "configuration", "n", *(c[1] for c in E2E_COLS)], rows)
    return out


def _ablation_family(data: dict[str, Any]) -> list[str]:
    """The reproduction check and the randomised family's distributions (benchmarks/ablation.py)."""
    out: list[str] = []
    repro = data.get("reproduction")
    if repro:
        off = [f"{m} {k} {v['ours']:.4g} vs {v['study']:.4g}" for m, r in repro.items() for k, v in r.items()
               if not v["within"]]
        out += [
            "The study's own methods on these cases, within 10 % of its table on every metric: "
            + ("**yes**." if not off else "**no** — off: " + "; ".join(off) + "."),
            "",
        ]
    family = data.get("family")
    if not family:
        return out
    out += [
        f"**Randomised family**: {family['cases_count']} cases (6 terrain kinds × 4 mask kinds × "
        f"{family['seeds']} seeds, `benchmarks/ablation_cases.py`), {family['wall_seconds']:.1f} s wall; "
        "mean / median / worst per method.",
        "",
    ]
    rows = []
    for method, d in family["distribution"].items():
        rows.append(
            [
                "true surface" if method == "truth" else method,
                *(f"{d[k]['mean']:.4f} / {d[k]['median']:.4f} / {d[k]['worst']:.4f}" for k in ("chamfer",)),
                *(f"{d[k]['mean']:.3f} / {d[k]['median']:.3f} / {d[k]['worst']:.3f}" for k in ("coverage", "novelty")),
                f"{d['components']['worst']:.0f}",
            ]
        )
    out += md_table(["completion", "Chamfer", "coverage", "novelty", "CC worst"], rows)
    checks = family.get("checks", {})
    if checks:
        out += [
            "`default` on the family: "
            + "; ".join(
                f"{k.replace('_', ' ')} {c['value']:.4g} (bound {c['bound']}: {'met' if c['met'] else '**missed**'})"
                for k, c in checks.items()
            )
            + ".",
            "",
        ]
    return out


def _plot_ablation(data: dict[str, Any], img_dir: Path) -> str:
    plt = _plt()
    methods = [m for m in data["summary"] if m != "truth"]
    cases = sorted({r["case"] for r in data["cases"]})
    by = {(r["case"], r["method"]): r for r in data["cases"]}
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.2))
    width = 0.8 / len(methods)
    x = np.arange(len(cases))
    for k, method in enumerate(methods):
        for ax, key in zip(axes, ("chamfer", "coverage"), strict=True):
            vals = [by[(c, method)][key] if (c, method) in by else np.nan for c in cases]
            ax.bar(x + (k - len(methods) / 2 + 0.5) * width, vals, width, label=method, color=_colour(method))
    for ax, key in zip(axes, ("Chamfer (lower is better)", "coverage (higher is better)"), strict=True):
        ax.set_xticks(x, cases, rotation=60, ha="right", fontsize=7)
        ax.set_title(key, fontsize=9)
    axes[0].set_yscale("log")
    axes[0].legend(fontsize=7)
    return _save(fig, img_dir, "ablation_per_case.png")


# --------------------------------------------------------------------------- 5 printable


def printable_section(data: dict[str, Any] | None) -> list[str]:
    out = ["## 5. Printable solids per completion method × print mode", ""]
    if data is None:
        return out + missing("printable")
    study = common.STUDY["printable"]
    out += [
        load_note(data),
        f"Pairs: {', '.join(data['pairs'])}. `voxel` is the study's route (longest side / 220, "
        "fill, marching cubes, largest component); `solid` is ours (height grid, walls, flat base, oriented by the "
        "rover frame's up where the camera model gives it). *inferred* = inferred area fraction of the terrain top "
        "(voxel route: flags carried from the nearest source vertex).",
        "",
    ]
    rows = [
        [f"study paper ({study['note']})", method, "voxel", "", *cells(values, PRINT_COLS)]
        for method, values in study["paper"].items()
    ]
    for r in data["tables"]["summary"]:
        ours, cloud = _cloud(r)
        best = ours and r["method"] == "terrain" and r["mode"] == "solid"
        who = ("**marsprint best**" if best else "marsprint") if ours else "reproduction"
        rows.append([f"{who}: {cloud}", r["method"], r["mode"], str(r["n"]), *cells(r, PRINT_COLS)])
    out += md_table(["source: cloud", "completion", "mode", "n", *(c[1] for c in PRINT_COLS)], rows)
    failures = data["tables"].get("failures") or []
    if failures:
        out += [
            f"{len(failures)} builds failed with typed errors: "
            + "; ".join(sorted({f"{f['cloud']} {f['method']}/{f['mode']}: `{f['status']}`" for f in failures})),
            "",
        ]
    return out


# --------------------------------------------------------------------------- 6 speed


def speed_section(data: dict[str, Any] | None, img_dir: Path) -> list[str]:
    out = ["## 6. Speed and scale", ""]
    if data is None:
        return out + missing("speed")
    study = data["study"]
    out += [load_note(data)]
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
                    *(common.format_cell(r["stages"].get(s), ".2f") for s in stage_names),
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
            f"{case}: ours {ours:.2f} s for the same job — {_pct(total, ours)} faster than the study "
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
                    *(common.format_cell(r["stages"].get(s), ".2f") for s in names),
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
            f"({_pct(abl['study_code_seconds'], abl['wall_seconds'])} faster); target ≤ "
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
        [r["case"], r["way"], *(common.format_cell(r.get("stages_rss_mb", {}).get(s), ".0f") for s in stage_names)]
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
                    *(common.format_cell(r["stages"].get(s), ".2f") for s in names),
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
    plt = _plt()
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
    return _save(fig, img_dir, "speed_breakdown.png")


def _plot_scaling(sizes: dict[str, Any] | None, points: list[dict[str, Any]] | None, img_dir: Path) -> str:
    plt = _plt()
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
    return _save(fig, img_dir, "scaling.png")


# --------------------------------------------------------------------------- document


HEADER = """# Benchmarks

Generated by `python -m benchmarks.report` from `benchmarks/results/*.json` (written by `make bench`;
each table has its own target, e.g. `make bench-mars`). Every table shows the study's figure
(`../shared/paper-notes.md`: its paper, and its published code run on our shared data on this
machine kind), our reproduction of the study's configuration, and our best configuration — all of
ours measured in the same run. This machine has 2 cores shared with other work: each section
states the load it was measured under; ratios measured within one run are robust to that load.
"""


NOTES = """## Notes and limits

- **The study's code vs our re-implementation of its steps.** The study's published code took 14.9 s
  (synthetic) and 35 s (Mars 2020) per job here; `benchmarks/study_way.py` follows its notes step by
  step and runs in 3–5 s, mostly trimesh's subdivision voxeliser. Ratios are given against both; the
  one measured in the same run is the robust one.
- **Learned matchers on CPU** cost 5–40 s per pair here, so on the Mars pairs they run on a few pairs
  spread over the sols (`n` column); on Middlebury they run on every scene. RAFT-Stereo rows appear
  only when `MARSPRINT_RAFT_WEIGHTS` names a checkpoint (none is bundled).
- **Depth range.** Every cloud keeps the study's 0.05–10 m. With the true calibration much of a
  Navcam frame lies beyond 10 m (the MSL pair entirely), so calibrated clouds are smaller than the
  study's fixed-calibration ones, whose depths are not metric.
- **Throughput on 2 cores**: a second worker cannot add CPU, so 1 and 2 workers give about the same
  jobs per minute here; the figure scales with cores (docs/SCALING.md).
"""


def build(results_dir: Path, img_dir: Path) -> str:
    """Assemble the whole document from the results folder (plots written to ``img_dir``)."""
    load: Callable[[str], Any] = lambda name: common.load_results(name, results_dir)  # noqa: E731
    run_all = load("run_all")
    lines = [HEADER]
    if run_all:
        steps = ", ".join(f"{s['benchmark']} {s['seconds']:.0f} s" for s in run_all["steps"])
        kind = "`make bench-quick`" if run_all["quick"] else "`make bench`"
        again = run_all.get("rerun_separately") or []
        note = f"; re-run separately since: {', '.join(again)}" if again else ""
        lines += [f"Last {kind} run: {run_all['total_seconds'] / 60:.1f} min of benchmarks ({steps}{note}).", ""]
    lines += middlebury_section(load("middlebury"), img_dir)
    lines += mars_section(load("mars"), load("rectification"), img_dir)
    lines += completion_section(load("completion_real"), img_dir)
    lines += ablation_section(load("ablation"), load("endtoend"), img_dir)
    lines += printable_section(load("printable"))
    lines += speed_section(load("speed"), img_dir)
    lines += [NOTES]
    return "\n".join(lines).rstrip() + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results-dir", type=Path, default=common.RESULTS_DIR)
    parser.add_argument("--doc", type=Path, default=common.ROOT / "docs" / "BENCHMARKS.md")
    parser.add_argument("--img-dir", type=Path, default=None, help="default: img/ beside the document")
    args = parser.parse_args(argv)
    img_dir = args.img_dir or args.doc.parent / "img"
    text = build(args.results_dir, img_dir)
    args.doc.parent.mkdir(parents=True, exist_ok=True)
    args.doc.write_text(text, encoding="utf-8")
    print(f"wrote {args.doc} and plots in {img_dir}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
