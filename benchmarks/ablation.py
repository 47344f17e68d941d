"""The synthetic ablation: the study's 12 cases first, then a randomised family.

Run with ``make bench-ablation`` (``python -m benchmarks.ablation [--jobs N] [--quick]``).

1. **The study's protocol** (``ablation_cases.study_cases``: 4 terrains × 3 masks, its camera at
   640×480, its 5 000-sample metric at τ = 1 %): every method's mean Chamfer / coverage /
   novelty / components / largest-component share (LCC) beside the study's table, and whether
   its own three methods (alpha, Poisson, diffusion) land within 10 % of it on all five — the
   check that the protocol is the study's before it judges anything.  Meshes are scored
   against 30 000 points sampled on the true surface; components are counted through shared
   edges (the study's count).  These are the figures the README quotes.
2. **The family** (``ablation_cases.family_cases``: 6 terrain kinds × 4 mask kinds × seeds):
   mean, median and worst per method and metric, and the issue's bounds on ``default``
   (= terrain): mean Chamfer ≤ 0.009, coverage ≥ 0.92, novelty ≤ 0.04, one component on every
   case, and on no case a Chamfer more than 5 % worse than diffusion's.

Cases run in ``--jobs`` processes; every case is deterministic (fixed seeds), so the result does
not depend on the process count.  Writes ``benchmarks/results/ablation.json``.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import ablation_cases
from benchmarks.ablation_cases import Spec
from services.worker.pipeline.completion import complete_surface
from services.worker.pipeline.metrics.completion import completion_metrics, topology_metrics
from services.worker.pipeline.params import DEFAULT_PARAMS
from shared.schemas import CompletionMethod

METHODS = [
    CompletionMethod.alpha,
    CompletionMethod.poisson,
    CompletionMethod.hybrid,
    CompletionMethod.diffusion,
    CompletionMethod.terrain,
]
STUDY_METHODS = ("alpha", "poisson", "diffusion")
#: The study's table (paper-notes: synthetic ground-truth ablation): Chamfer, coverage, novelty, CC, LCC.
STUDY = {
    "alpha": (0.0579, 0.304, 0.000, 779.6, 0.013),
    "poisson": (0.0370, 0.755, 0.324, 1.0, 1.000),
    "diffusion": (0.0117, 0.840, 0.110, 1.0, 1.000),
    "truth": (0.0067, 0.966, 0.000, 1.0, 1.000),
}
KEYS = ("chamfer", "coverage", "novelty", "components", "lcc")
#: A reproduction is faithful when every metric is within 10 % of the study's value; a value the
#: study prints as 0.000 must round to it (< 0.0005).
REPRODUCTION_TOLERANCE = 0.10
ZERO_TOLERANCE = 0.0005
#: The issue's bounds on ``default`` over the family.
FAMILY_BOUNDS = {"chamfer": 0.009, "coverage": 0.92, "novelty": 0.04, "components": 1, "vs_diffusion": 1.05}
#: Seeds of the family: the full run and ``--quick``.
FAMILY_SEEDS = 3
QUICK_SEEDS = 1
RESULTS = Path(__file__).parent / "results" / "ablation.json"


def _score(vertices: np.ndarray, faces: np.ndarray, reference: np.ndarray) -> dict[str, Any]:
    m = DEFAULT_PARAMS.metrics
    return {
        **completion_metrics(
            vertices, faces, reference, samples=m.samples, tau_fraction=m.tau_fraction, seed=m.seed
        ),
        **topology_metrics(vertices, faces),
    }


def run_case(
    name: str, terrain: Spec, mask: Spec, methods: Sequence[CompletionMethod] = tuple(METHODS)
) -> list[dict[str, Any]]:
    """Score the true surface and every method on one case; one row per method."""
    case = ablation_cases.make_case(terrain, mask, name=name)
    common = {"case": name, "terrain": terrain.as_dict(), "mask": mask.as_dict(),
              "hidden_fraction": float(case.mask.mean())}
    rows = [{**common, "method": "truth", "seconds": 0.0,
             **_score(case.surface_vertices, case.surface_faces, case.reference)}]
    for method in methods:
        start = time.perf_counter()
        result = complete_surface(
            case.depth, case.calib, method, DEFAULT_PARAMS.completion, DEFAULT_PARAMS.cloud
        )
        seconds = time.perf_counter() - start
        row = {**common, "method": method.value, "seconds": seconds,
               **_score(result.mesh.vertices, result.mesh.faces, case.reference)}
        if result.sigma is not None:
            inferred = ~result.mesh.observed
            row["sigma_inferred_m"] = float(np.median(result.sigma[inferred])) if inferred.any() else 0.0
        rows.append(row)
    return rows


def _run(cases: list[tuple[str, Spec, Spec]], methods: Sequence[CompletionMethod], jobs: int) -> list[dict[str, Any]]:
    names, terrains, masks = zip(*cases, strict=True)
    run = partial(run_case, methods=tuple(methods))
    if jobs <= 1:
        per_case = list(map(run, names, terrains, masks))
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            per_case = list(pool.map(run, names, terrains, masks))
    return [r for case_rows in per_case for r in case_rows]


def run_cases(methods: Sequence[CompletionMethod], jobs: int) -> tuple[list[dict[str, Any]], float]:
    """Run the study's 12 cases with ``methods`` in ``jobs`` processes; return the rows and the wall time (s)."""
    start = time.perf_counter()
    rows = _run(ablation_cases.study_cases(), methods, jobs)
    return rows, time.perf_counter() - start


def run_family(
    methods: Sequence[CompletionMethod], jobs: int, seeds: int, first_seed: int = 0
) -> tuple[list[dict[str, Any]], float]:
    """Run the family for seeds ``first_seed … first_seed + seeds − 1``; return the rows and the wall time (s)."""
    start = time.perf_counter()
    rows = _run(ablation_cases.family_cases(range(first_seed, first_seed + seeds)), methods, jobs)
    return rows, time.perf_counter() - start


def means(rows: list[dict[str, Any]], order: Sequence[str]) -> dict[str, dict[str, float]]:
    """Mean of every metric (and seconds) per method."""
    return {
        name: {k: float(np.mean([r[k] for r in rows if r["method"] == name])) for k in (*KEYS, "seconds")}
        for name in order
    }


def distribution(rows: list[dict[str, Any]], order: Sequence[str]) -> dict[str, dict[str, dict[str, float]]]:
    """Mean, median and worst (highest Chamfer, novelty, components; lowest coverage) per method."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for name in order:
        mine = [r for r in rows if r["method"] == name]
        out[name] = {}
        for key in ("chamfer", "coverage", "novelty", "components"):
            values = np.array([r[key] for r in mine], dtype=np.float64)
            worst = values.min() if key == "coverage" else values.max()
            out[name][key] = {"mean": float(values.mean()), "median": float(np.median(values)), "worst": float(worst)}
    return out


def reproduction_check(summary: dict[str, dict[str, float]]) -> dict[str, dict[str, Any]]:
    """Each of the study's methods × metric: ours, the study's, and whether within tolerance."""
    out: dict[str, dict[str, Any]] = {}
    for method in STUDY_METHODS:
        if method not in summary:
            continue
        out[method] = {}
        for key, target in zip(KEYS, STUDY[method], strict=True):
            ours = summary[method][key]
            ok = ours < ZERO_TOLERANCE if target == 0 else abs(ours - target) <= REPRODUCTION_TOLERANCE * target
            out[method][key] = {"ours": ours, "study": target, "within": bool(ok)}
    return out


def family_check(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The issue's bounds on ``terrain`` over the family (needs the terrain and diffusion rows)."""
    mine = {r["case"]: r for r in rows if r["method"] == "terrain"}
    diffusion = {r["case"]: r for r in rows if r["method"] == "diffusion"}
    if not mine or not diffusion:
        return {}
    ratio = {c: mine[c]["chamfer"] / diffusion[c]["chamfer"] for c in mine if c in diffusion}
    worst_case = max(ratio, key=ratio.__getitem__)
    b = FAMILY_BOUNDS
    mean = {k: float(np.mean([r[k] for r in mine.values()])) for k in ("chamfer", "coverage", "novelty")}
    checks = {
        "mean_chamfer": {"value": mean["chamfer"], "bound": b["chamfer"], "met": mean["chamfer"] <= b["chamfer"]},
        "mean_coverage": {"value": mean["coverage"], "bound": b["coverage"], "met": mean["coverage"] >= b["coverage"]},
        "mean_novelty": {"value": mean["novelty"], "bound": b["novelty"], "met": mean["novelty"] <= b["novelty"]},
        "components": {
            "value": max(r["components"] for r in mine.values()),
            "bound": b["components"],
            "met": all(r["components"] == 1 for r in mine.values()),
        },
        "vs_diffusion": {
            "value": ratio[worst_case],
            "bound": b["vs_diffusion"],
            "met": ratio[worst_case] <= b["vs_diffusion"],
            "worst_case": worst_case,
            "cases_over": sorted(c for c, v in ratio.items() if v > b["vs_diffusion"]),
        },
    }
    return {k: {**v, "met": bool(v["met"])} for k, v in checks.items()}


def _print_means(title: str, summary: dict[str, dict[str, float]]) -> None:
    print(title)
    print(f"{'method':10s} {'Chamfer':>8s} {'cover':>6s} {'novel':>6s} {'CC':>7s} {'LCC':>6s} {'s/run':>6s}"
          f"   | study: {'Chamfer':>8s} {'cover':>6s} {'novel':>6s} {'CC':>7s} {'LCC':>6s}")
    for name, s in summary.items():
        line = (f"{name:10s} {s['chamfer']:8.4f} {s['coverage']:6.3f} {s['novelty']:6.3f} "
                f"{s['components']:7.1f} {s['lcc']:6.3f} {s['seconds']:6.2f}")
        if name in STUDY:
            c, cov, nov, cc, lcc = STUDY[name]
            line += f"   |        {c:8.4f} {cov:6.3f} {nov:6.3f} {cc:7.1f} {lcc:6.3f}"
        print(line)


def _print_distribution(dist: dict[str, dict[str, dict[str, float]]]) -> None:
    print(f"{'method':10s} {'Chamfer mean/median/worst':>27s} {'coverage mean/median/worst':>27s} "
          f"{'novelty mean/median/worst':>27s} {'CC worst':>8s}")
    for name, d in dist.items():
        cells = [f"{d[k]['mean']:.4f} {d[k]['median']:.4f} {d[k]['worst']:.4f}" for k in ("chamfer",)]
        cells += [f"{d[k]['mean']:.3f}  {d[k]['median']:.3f}  {d[k]['worst']:.3f}" for k in ("coverage", "novelty")]
        print(f"{name:10s} {cells[0]:>27s} {cells[1]:>27s} {cells[2]:>27s} {d['components']['worst']:8.0f}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=2, help="worker processes (cases run in parallel)")
    parser.add_argument("--out", type=Path, default=RESULTS, help="JSON results file")
    parser.add_argument("--methods", default=",".join(m.value for m in METHODS), help="completion methods")
    parser.add_argument("--seeds", type=int, default=None, help=f"family seeds (default {FAMILY_SEEDS})")
    parser.add_argument("--first-seed", type=int, default=0, help="first family seed (held-out checks: others)")
    parser.add_argument("--quick", action="store_true", help=f"family on {QUICK_SEEDS} seed only")
    parser.add_argument("--no-family", action="store_true", help="the study's 12 cases only")
    args = parser.parse_args(argv)

    methods = [CompletionMethod(m) for m in args.methods.split(",") if m]
    order = ["truth"] + [m.value for m in methods]
    rows, wall = run_cases(methods, args.jobs)
    summary = means(rows, order)
    repro = reproduction_check(summary)
    _print_means(f"1. The study's protocol: 12 cases x {len(methods)} methods, 640x480, study camera", summary)
    for method, metrics in repro.items():
        flags = ", ".join(f"{k} {v['ours']:.4g} vs {v['study']:.4g} {'ok' if v['within'] else 'OFF'}"
                          for k, v in metrics.items())
        print(f"  reproduction {method}: {flags}")
    print(f"wall time {wall:.1f} s ({args.jobs} processes; the study's code: 612 s for its 36 runs)")

    payload: dict[str, Any] = {
        "wall_seconds": wall, "jobs": args.jobs, "summary": summary,
        "study": {k: dict(zip(KEYS, v, strict=True)) for k, v in STUDY.items()},
        "reproduction": repro,
        "reproduced": bool(repro) and all(v["within"] for m in repro.values() for v in m.values()),
        "study_cases": {name: {"terrain": t.as_dict(), "mask": m.as_dict()}
                        for name, t, m in ablation_cases.study_cases()},
        "cases": rows,
    }
    if not args.no_family:
        seeds = args.seeds if args.seeds is not None else (QUICK_SEEDS if args.quick else FAMILY_SEEDS)
        family_rows, family_wall = run_family(methods, args.jobs, seeds, args.first_seed)
        n_cases = len(family_rows) // len(order)
        dist = distribution(family_rows, order)
        check = family_check(family_rows)
        print(f"\n2. Family: {n_cases} cases ({len(ablation_cases.FAMILY_TERRAINS)} terrains x "
              f"{len(ablation_cases.FAMILY_MASKS)} masks x {seeds} seeds from {args.first_seed}), "
              f"{family_wall:.1f} s wall")
        _print_distribution(dist)
        for key, c in check.items():
            extra = f" (worst {c['worst_case']}; over: {len(c['cases_over'])})" if key == "vs_diffusion" else ""
            print(f"  default {key}: {c['value']:.4g} vs bound {c['bound']} {'met' if c['met'] else 'MISSED'}{extra}")
        payload["family"] = {"seeds": seeds, "first_seed": args.first_seed, "cases_count": n_cases,
                             "wall_seconds": family_wall,
                             "distribution": dist, "checks": check, "cases": family_rows}

    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(payload, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
