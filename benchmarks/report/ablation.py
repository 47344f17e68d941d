"""Section 4 of docs/BENCHMARKS.md: the synthetic completion ablation and (4b) the end-to-end synthetic jobs."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common.study import STUDY
from benchmarks.report.helpers import cells, md_table, method_colour, missing, opening, pyplot, save_figure

__all__ = ["ablation_section"]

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


def ablation_section(data: dict[str, Any] | None, e2e: dict[str, Any] | None, img_dir: Path) -> list[str]:
    out = ["## 4. Synthetic ablation (the study's 4 terrains × 3 masks)", ""]
    if data is None:
        out += missing("ablation")
    else:
        study = STUDY["ablation"]
        keys = study["keys"]
        summary = data["summary"]
        n_runs = sum(1 for r in data["cases"] if r["method"] != "truth")
        out += [
            f"{n_runs} runs, {data['jobs']} processes, {data['wall_seconds']:.1f} s wall "
            "(`benchmarks/ablation.py`). Metrics against 30 000 points sampled on the true surface; CC counts "
            "components through shared edges (the study's count, Open3D's `cluster_connected_triangles`).",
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
    out += opening("### 4b. Synthetic Mars scenes end to end (stereo → completion → printable)", e2e, "endtoend")
    if e2e is None:
        return out
    out += [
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
        off = [
            f"{m} {k} {v['ours']:.4g} vs {v['study']:.4g}"
            for m, r in repro.items()
            for k, v in r.items()
            if not v["within"]
        ]
        out += [
            "The study's own methods on these cases, within 10 % of its table on "
            + (
                "Chamfer, coverage, novelty, CC and LCC"
                if all("lcc" in r for r in repro.values())
                else "Chamfer, coverage, novelty and components"
            )
            + ": "
            + ("**yes**." if not off else "**no** — off: " + "; ".join(off) + "."),
        ]
        out += [""]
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
    out += _held_out_lines()
    return out


#: Family runs on seeds the method was never looked at on (``--first-seed``), written beside ablation.json.
HELD_OUT = {
    "held-out": "ablation_heldout.json",
    "earlier unseen (crater/band#21, the failure the blend weight was fixed on, among them)": "ablation_unseen.json",
    "fresh (only the band and shadow cases of 30–34 were looked at, to compare blend weights)": "ablation_fresh.json",
}


def _held_out_lines() -> list[str]:
    """One line per held-out family run: its bounds on ``default`` and the worst case against diffusion."""
    results = Path(__file__).resolve().parents[1] / "results"
    lines = []
    for label, name in HELD_OUT.items():
        path = results / name
        if not path.exists():
            continue
        family = json.loads(path.read_text()).get("family") or {}
        checks = family.get("checks") or {}
        if not checks:
            continue
        first, seeds = family["first_seed"], family["seeds"]
        vs = checks["vs_diffusion"]
        by = {(r["case"], r["method"]): r["chamfer"] for r in family.get("cases", [])}
        ratios = [v / by[(c, "diffusion")] for (c, m), v in by.items() if m == "terrain" and (c, "diffusion") in by]
        mean_ratio = f", mean {np.mean(ratios):.3f}" if ratios else ""
        lines.append(
            f"- {label} seeds {first}–{first + seeds - 1} ({family['cases_count']} cases, `--first-seed {first} "
            f"--seeds {seeds}`): mean Chamfer {checks['mean_chamfer']['value']:.4f}, coverage "
            f"{checks['mean_coverage']['value']:.3f}, novelty {checks['mean_novelty']['value']:.3f}, CC worst "
            f"{checks['components']['value']}; Chamfer vs diffusion worst {vs['value']:.3f} ({vs['worst_case']})"
            f"{mean_ratio}, "
            f"{len(vs['cases_over'])} case(s) over {vs['bound']}."
        )
    return ["`default` on family seeds it was not developed on:", "", *lines, ""] if lines else []


def _plot_ablation(data: dict[str, Any], img_dir: Path) -> str:
    plt = pyplot()
    methods = [m for m in data["summary"] if m != "truth"]
    cases = sorted({r["case"] for r in data["cases"]})
    by = {(r["case"], r["method"]): r for r in data["cases"]}
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.2))
    width = 0.8 / len(methods)
    x = np.arange(len(cases))
    for k, method in enumerate(methods):
        for ax, key in zip(axes, ("chamfer", "coverage"), strict=True):
            vals = [by[(c, method)][key] if (c, method) in by else np.nan for c in cases]
            ax.bar(x + (k - len(methods) / 2 + 0.5) * width, vals, width, label=method, color=method_colour(method))
    for ax, key in zip(axes, ("Chamfer (lower is better)", "coverage (higher is better)"), strict=True):
        ax.set_xticks(x, cases, rotation=60, ha="right", fontsize=7)
        ax.set_title(key, fontsize=9)
    axes[0].set_yscale("log")
    axes[0].legend(fontsize=7)
    return save_figure(fig, img_dir, "ablation_per_case.png")
