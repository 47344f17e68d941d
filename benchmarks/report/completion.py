"""Section 3 of docs/BENCHMARKS.md: completion on real clouds, the study's table beside ours."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common.study import STUDY
from benchmarks.report.helpers import cells, cloud_source, md_table, nan_grid, opening, pyplot, save_figure

__all__ = ["completion_section"]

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


def completion_section(data: dict[str, Any] | None, img_dir: Path) -> list[str]:
    out = opening("## 3. Completion on the real rover clouds", data, "completion_real")
    if data is None:
        return out
    study = STUDY["completion"]
    keys = study["keys"]
    out += [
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
        ours, cloud = cloud_source(r)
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
    plt = pyplot()
    clouds = list(examples)
    panels = list(next(iter(examples.values()))["panels"])
    fig, axes = plt.subplots(len(clouds), len(panels), figsize=(2.3 * len(panels), 2.0 * len(clouds)), squeeze=False)
    for i, cloud in enumerate(clouds):
        ex = examples[cloud]["panels"]
        depths = [nan_grid(p["depth"]) for p in ex.values()]
        finite = np.concatenate([d[np.isfinite(d)] for d in depths if np.isfinite(d).any()])
        lo, hi = np.percentile(finite, [2, 98]) if finite.size else (0.0, 1.0)
        for j, name in enumerate(panels):
            ax = axes[i, j]
            if name in ex:
                depth = nan_grid(ex[name]["depth"])
                ax.imshow(depth, cmap="copper", vmin=lo, vmax=hi)
                if "inferred" in ex[name]:
                    inferred = nan_grid(ex[name]["inferred"]) > 0.5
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
    return save_figure(fig, img_dir, "completion_examples.png")
