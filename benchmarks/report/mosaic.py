"""Section 7 of docs/BENCHMARKS.md: terrain from many views, from ``results/mosaic.json``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.report.helpers import cells, md_table, nan_grid, opening, pyplot, save_figure

__all__ = ["mosaic_section"]

COLS = [
    ("error_median_m", "height error median (m)", ".4f"),
    ("error_p95_m", "p95 (m)", ".4f"),
    ("worst_error_p95_m", "worst seed p95 (m)", ".4f"),
    ("measured_fraction", "measured share", ".3f"),
    ("roughness_ratio", "roughness ratio", ".2f"),
    ("within_2sigma", "within 2σ", ".3f"),
    ("area_m2", "top within 10 m (m²)", ".1f"),
]


def _verdict(value: float | None, target: float, *, at_most: bool) -> str:
    if value is None:
        return "–"
    ok = value <= target if at_most else value >= target
    return "**met**" if ok else "**missed**"


def mosaic_section(data: dict[str, Any] | None, img_dir: Path) -> list[str]:
    """Synthetic panoramas against their true DEM, whole-job timing, and the sol-395 pair of pairs."""
    out = opening("## 7. Terrain from many views (`benchmarks/mosaic.py`, `make bench-mosaic`)", data, "mosaic")
    if data is None:
        return out
    t = data["targets"]
    summary = data["summary"]
    seeds = sorted({r["seed"] for r in data["rows"]})
    w, h = data["size_px"]
    out += [
        f"Synthetic Perseverance Navcam panoramas ({w} × {h} raw frames through the sol-395 CAHVORE models, panned "
        f"by 30° about the mast axis; seeds {', '.join(map(str, seeds))}), each pair measured by `mosaic.pair_points`, "
        "the first N fused by `mosaic.fuse` and printed with `footprint=measured`; the printed top, mapped back to "
        f"metres, is compared with the terrain's true DEM over the top within {data['radius_m']:.0f} m of the rover. "
        "Baseline: today's single-pair print (`reconstruct` on the first pair, its completed surface in the rover "
        "frame). Roughness ratio: RMS of the 5-point Laplacian of the top over the truth's on the same grid. "
        "Means over the seeds.",
        "",
    ]
    if data.get("partial"):
        out += [f"**Partial run**: {data['partial']}.", ""]
    rows = [[r["what"], str(r["n_pairs"]), str(r["seeds"]), *cells(r, COLS)] for r in summary]
    rows.append(
        ["target", "", "", f"≤ {t['error_median_m']}", f"≤ {t['error_p95_m']}", "", f"≥ {t['measured_fraction']}",
         f"≤ {t['roughness_ratio']}", f"≥ {t['within_2sigma']}", ""]
    )  # fmt: skip
    out += md_table(["print", "N", "seeds", *(c[1] for c in COLS)], rows)
    fused = [r for r in summary if r["what"] == "fused"]
    checks = [
        ("error_median_m", True, "height error median"),
        ("error_p95_m", True, "height error p95"),
        ("measured_fraction", False, "measured share of the top"),
        ("roughness_ratio", True, "roughness ratio"),
        ("within_2sigma", False, "cells within 2σ"),
    ]
    verdicts = []
    for key, at_most, label in checks:
        per_n = ", ".join(f"N={r['n_pairs']} {_verdict(r.get(key), t[key], at_most=at_most)}" for r in fused)
        verdicts.append(f"- {label}: {per_n}")
    out += ["Against the targets, per N (means over the seeds):", "", *verdicts, ""]
    out += _worst(data["rows"])
    out += _timing(data)
    out += _real(data)
    out += _figure(data, img_dir)
    return out


def _worst(rows: list[dict[str, Any]]) -> list[str]:
    """The worst seed of each N on every figure (the targets hold for each seed, not only on average)."""
    fused = [r for r in rows if r["what"] == "fused"]
    lines = []
    for n in sorted({r["n_pairs"] for r in fused}):
        group = [r for r in fused if r["n_pairs"] == n]

        def pick(key: str, worst: Any, group: list[dict[str, Any]] = group) -> str:
            vals = [(r[key], r["seed"]) for r in group if r.get(key) is not None]
            if not vals:
                return "–"
            value, seed = worst(vals)
            return f"{value:.3f} (seed {seed})"

        lines.append(
            f"- N={n}: p95 {pick('error_p95_m', max)}, measured share {pick('measured_fraction', min)}, "
            f"roughness {pick('roughness_ratio', max)}, within 2σ {pick('within_2sigma', min)}"
        )
    return ["Worst seed per N:", "", *lines, ""] if lines else []


def _timing(data: dict[str, Any]) -> list[str]:
    timing = [r for r in data.get("timing") or [] if "seconds" in r]
    if not timing:
        return []
    t = data["targets"]
    by_n = {r["n_pairs"]: r for r in timing}
    rows = [
        [str(r["n_pairs"]), f"{r['seconds']:.1f}", f"{r['cpu_seconds']:.1f}", f"{r['peak_rss_mb']:.0f}",
         str(r.get("watertight"))]
        for r in timing
    ]  # fmt: skip
    ratio = data.get("time_ratio_4_over_1")
    lines = ["Whole `reconstruct_mosaic` jobs, each in a fresh interpreter on one worker process (same run):", ""]
    lines += md_table(["pairs", "wall s", "CPU s", "peak RSS MB", "watertight"], rows)
    if ratio is not None:
        lines.append(f"- 4-pair job / 1-pair job: {ratio:.2f}× (target ≤ {t['time_ratio_4']}×: "
                     f"{_verdict(ratio, t['time_ratio_4'], at_most=True)})")  # fmt: skip
    if 8 in by_n:
        peak = by_n[8]["peak_rss_mb"]
        lines.append(f"- peak memory of the 8-pair job: {peak:.0f} MB (target ≤ {t['peak_rss_mb_8']:.0f} MB: "
                     f"{_verdict(peak, t['peak_rss_mb_8'], at_most=True)})")  # fmt: skip
    return [*lines, ""]


def _real(data: dict[str, Any]) -> list[str]:
    real = data.get("real") or {}
    if real.get("status") != "ok":
        return [f"Real case (sol 395): {real.get('status', 'not run')}.", ""]
    t, f = data["targets"], real["fused"]
    single = real.get("single") or {}
    med = f.get("overlap_median_m")
    lines = [
        "Real case: the Perseverance Navcam pairs of sol 395 (sclk 702014201 and 702014384, site 17 / drive 1064, "
        "mast azimuths 74.7° apart) through `marsprint mosaic`, beside `marsprint reconstruct` of the first:",
        "",
    ]
    lines += md_table(
        ["print", "overlap cells", "overlap disagreement median / p95 (m)", "measured share", "watertight", "wall s"],
        [
            ["fused (2 pairs)", str(f.get("overlap_cells")),
             f"{_num(med)} / {_num(f.get('overlap_p95_m'))}", _num(f.get("measured_fraction"), ".3f"),
             str(f.get("watertight")), f"{real['fused_seconds']:.0f}"],
            ["single pair (today)", "–", "–",
             _num(None if single.get("inferred_fraction") is None else 1 - single["inferred_fraction"], ".3f"),
             str(single.get("watertight")), f"{real.get('single_seconds', 0):.0f}"],
        ],
    )  # fmt: skip
    lines.append(
        f"- overlap disagreement median ≤ {t['real_overlap_median_m']} m: "
        + ("not measurable (no cell measured by both pairs)" if med is None else
           _verdict(med, t["real_overlap_median_m"], at_most=True))
        + f"; measured share ≥ {t['real_measured_fraction']}: "
        + _verdict(f.get("measured_fraction"), t["real_measured_fraction"], at_most=False)
    )  # fmt: skip
    return [*lines, ""]


def _num(value: float | None, fmt: str = ".3f") -> str:
    return "–" if value is None else format(value, fmt)


def _figure(data: dict[str, Any], img_dir: Path) -> list[str]:
    fig_data = data.get("figures") or {}
    if not fig_data.get("error_m"):
        return []
    plt = pyplot()
    err = nan_grid(fig_data["error_m"])
    measured = np.array(fig_data["measured"], dtype=float)
    e0, e1, n0, n1 = fig_data["extent_m"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.4))
    im = axes[0].imshow(err * 100, origin="lower", extent=(e0, e1, n0, n1), cmap="RdBu_r", vmin=-6, vmax=6)
    axes[0].set_title("printed top − true DEM (cm)")
    fig.colorbar(im, ax=axes[0], shrink=0.8)
    shown = np.where(np.isfinite(err), measured, np.nan)
    axes[1].imshow(shown, origin="lower", extent=(e0, e1, n0, n1), cmap="copper_r", vmin=0, vmax=1.4)
    axes[1].set_title("measured (dark) / inferred (light) top cells")
    for ax in axes:
        ax.set_xlabel("east (m)")
        ax.set_ylabel("north (m)")
        ax.set_aspect("equal")
    path = save_figure(fig, img_dir, "mosaic_error.png")
    return [f"![Error and measured cells of the largest synthetic panorama print]({path})", ""]
