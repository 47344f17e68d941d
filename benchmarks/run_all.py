"""Run every benchmark, then write docs/BENCHMARKS.md (``make bench`` / ``make bench-quick``).

    python -m benchmarks.run_all [--quick] [--only NAME,NAME] [--data-root ../shared/data]

Each benchmark runs in its own process (fresh memory, its own peak RSS, a crash stops only
that table) in the order below, so the speed table can reuse the ablation's wall time.  The
full run writes ``benchmarks/results/*.json`` and ``docs/BENCHMARKS.md`` + ``docs/img/``;
``--quick`` writes to ``out/bench-quick/`` instead, so a quick look never overwrites the
committed figures.  Every data folder falls back to self-contained data when absent.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from benchmarks import common

QUICK_DIR = common.ROOT / "out" / "bench-quick"
#: Middlebury scenes of the quick run, and the scene whose error maps the report draws.
QUICK_SCENES = "Adirondack,Motorcycle,Teddy"
FIGURE_SCENE = "Teddy"
ALL_STEREO = "sgbm,sgbm-wls,sgbm-refined,mccnn,psmnet,raft"


def plan(quick: bool, results: Path, data_root: Path) -> list[tuple[str, list[str]]]:
    """The benchmark commands, in order: (name, ``python -m`` arguments).

    Parameters
    ----------
    quick : bool
        The reduced variant (fewer scenes and pairs, learned matchers on one of each).
    results : Path
        Folder receiving ``<name>.json``.
    data_root : Path
        Folder holding ``middlebury/`` and ``curiosity/``.
    """
    middlebury, curiosity = data_root / "middlebury", data_root / "curiosity"
    q = ["--quick"] if quick else []
    mb = ["--methods", ALL_STEREO, "--data-dir", str(middlebury), "--json", str(results / "middlebury.json")]
    if middlebury.is_dir():
        mb += ["--figure-scene", FIGURE_SCENE]
        if quick:
            mb += ["--scenes", QUICK_SCENES, "--learned-scenes", FIGURE_SCENE]
    else:
        mb += ["--skimage", "--figure-scene", "Motorcycle (skimage)"]
    steps: list[tuple[str, list[str]]] = [("middlebury", ["benchmarks.middlebury", *mb, *q])]
    if curiosity.is_dir():
        rect = ["--data-dir", str(curiosity), "--json", str(results / "rectification.json")]
        if quick:
            rect += ["--pairs", "m20_ncam_sol0060_sclk0672265209_t00,msl_ncam_sol1431_sclk524534514"]
        steps.append(("rectification", ["benchmarks.rectification", *rect]))
    rover = ["--data-dir", str(curiosity)]
    ablation_methods = "alpha,poisson,diffusion,terrain" if quick else "alpha,poisson,hybrid,diffusion,terrain"
    steps += [
        ("mars", ["benchmarks.mars", *rover, "--out", str(results / "mars.json"), *q]),
        ("completion_real", ["benchmarks.completion_real", *rover, "--out", str(results / "completion_real.json"), *q]),
        (
            "ablation",
            ["benchmarks.ablation", "--methods", ablation_methods, "--out", str(results / "ablation.json"), *q],
        ),
        ("endtoend", ["benchmarks.endtoend", "--out", str(results / "endtoend.json"), *q]),
        ("printable", ["benchmarks.printable", *rover, "--out", str(results / "printable.json"), *q]),
        ("speed", ["benchmarks.speed", *rover, "--out", str(results / "speed.json"), *q]),
        (
            "mosaic",
            [
                "benchmarks.mosaic",
                *rover,
                "--out",
                str(results / "mosaic.json"),
                *q,
                *(["--preview-dir", str(results.parent / "img")] if quick else []),
            ],
        ),
    ]
    return steps


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the < 5 min variant, written to out/bench-quick/")
    parser.add_argument("--only", default="", help="comma-separated benchmark names (default: all)")
    parser.add_argument("--data-root", type=Path, default=common.SHARED_DATA, help="shared data folder")
    parser.add_argument("--no-report", action="store_true", help="skip writing BENCHMARKS.md")
    args = parser.parse_args(argv)

    results = QUICK_DIR / "results" if args.quick else common.RESULTS_DIR
    results.mkdir(parents=True, exist_ok=True)
    wanted = {n for n in args.only.split(",") if n}
    log: list[dict[str, Any]] = []
    started = time.perf_counter()
    for name, module_args in plan(args.quick, results, args.data_root):
        if wanted and name not in wanted:
            continue
        print(f"\n=== {name}: python -m {' '.join(module_args)}", flush=True)
        t0 = time.perf_counter()
        rc = subprocess.run([sys.executable, "-m", *module_args], cwd=common.ROOT, check=False).returncode
        log.append({"benchmark": name, "returncode": rc, "seconds": round(time.perf_counter() - t0, 1)})
        print(f"=== {name}: exit {rc} after {log[-1]['seconds']} s", flush=True)
    total = time.perf_counter() - started
    log_path = results / "run_all.json"
    steps = log
    reruns: list[str] = []
    if wanted and log_path.is_file():
        # A partial re-run replaces its steps in the last full run's log; the total is their sum.
        previous = json.loads(log_path.read_text(encoding="utf-8"))["steps"]
        rerun = {step["benchmark"] for step in log}
        steps = [step for step in previous if step["benchmark"] not in rerun] + log
        reruns = sorted(rerun)
        order = [name for name, _ in plan(args.quick, results, args.data_root)]
        steps.sort(key=lambda step: order.index(step["benchmark"]) if step["benchmark"] in order else len(order))
    summary = {
        "quick": args.quick,
        "total_seconds": round(sum(float(step["seconds"]) for step in steps), 1),
        "steps": steps,
        "rerun_separately": reruns,
        "machine": common.machine_facts(),
    }
    log_path.write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
    if not args.no_report:
        doc = QUICK_DIR / "BENCHMARKS.md" if args.quick else common.ROOT / "docs" / "BENCHMARKS.md"
        img = QUICK_DIR / "img" if args.quick else common.ROOT / "docs" / "img"
        report_args = ["--results-dir", str(results), "--doc", str(doc), "--img-dir", str(img)]
        log.append(
            {
                "benchmark": "report",
                "returncode": subprocess.run(
                    [sys.executable, "-m", "benchmarks.report", *report_args], cwd=common.ROOT, check=False
                ).returncode,
            }
        )
    failed = [str(step["benchmark"]) for step in log if step["returncode"] != 0]
    print(f"\nbenchmarks done in {total / 60:.1f} min" + (f"; FAILED: {', '.join(failed)}" if failed else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
