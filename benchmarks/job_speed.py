"""One default job's cost: warm in-process time per stage, the CLI as a whole process, peak memory.

    python -m benchmarks.job_speed [--repeats 5] [--cold 3] [--out JSON]
    python -m benchmarks.job_speed --baseline /tmp/base-checkout [--repeats 5] [--cold 5]

With ``--baseline`` (a checkout of an earlier commit, e.g. ``git archive a3b0b69``) both trees
are measured in the same run, each in its own fresh interpreter, baseline first, and the pair is
written to ``benchmarks/results/job_speed.json`` (rendered in docs/BENCHMARKS.md, section 6).

1. **Warm job**: the default 640 × 480 job on the synthetic demo scene (seed 0), run
   ``--repeats`` times in one process after one untimed warm-up (a worker serves many jobs per
   process); median and worst total, median per stage, peak RSS.
2. **Whole process**: ``marsprint reconstruct`` of the same scene written to disk, as a fresh
   interpreter each time (imports, file loading and every artifact included; bytecode cached by
   one untimed run, as an installed CLI has it); median wall time, the child's peak RSS, and
   whether torch or Open3D were imported (``-X importtime``).

Figures are medians over the repeats, so one noisy run on a shared machine moves them little;
CPU seconds (user + system) are given beside wall seconds because they barely move with the
load other processes put on the machine.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HEAVY_MODULES = ("torch", "open3d")


def warm_job(repeats: int, tmp: Path) -> dict[str, Any]:
    """Median/worst total and median stage seconds of the default job in a warm process."""
    from services.worker.pipeline import synth

    scene = synth.make_scene(0)
    run_once = _job_runner(scene)
    run_once(tmp / "warm-up")
    totals: list[float] = []
    cpu: list[float] = []
    stages: dict[str, list[float]] = {}
    peak = 0.0
    for k in range(repeats):
        started = time.process_time()
        report = run_once(tmp / f"warm-{k}")
        cpu.append(time.process_time() - started)
        res = report["resources"]
        totals.append(float(res["total_seconds"]))
        peak = max(peak, float(res["peak_rss_mb"]))
        for name, entry in res["stages"].items():
            stages.setdefault(name, []).append(float(entry["seconds"]))
    return {
        "size": [scene.calib.width, scene.calib.height],
        "repeats": repeats,
        "median_seconds": round(statistics.median(totals), 3),
        "worst_seconds": round(max(totals), 3),
        "median_cpu_seconds": round(statistics.median(cpu), 3),
        "stages_median_seconds": {k: round(statistics.median(v), 4) for k, v in stages.items()},
        "peak_rss_mb": peak,
    }


def _job_runner(scene: Any) -> Any:
    # The pipeline's entry point, whichever revision of it this checkout has.
    from services.worker.pipeline import run
    from shared.schemas import JobOptions

    if hasattr(run, "RunInput"):
        from services.worker.pipeline.run import RunContext, RunInput

        def once(out: Path) -> dict[str, Any]:
            pair = RunInput(left=scene.left, right=scene.right, calibration=scene.calib, up=scene.up)
            report = run.reconstruct(pair, RunContext(options=JobOptions(), out_dir=out))
            return report.model_dump(mode="json")

        return once

    def legacy(out: Path) -> dict[str, Any]:
        report: dict[str, Any] = run.reconstruct(scene.left, scene.right, scene.calib, JobOptions(), out, up=scene.up)
        return report

    return legacy


def whole_process(repeats: int, tmp: Path) -> dict[str, Any]:
    """Median wall time and peak RSS of ``marsprint reconstruct`` on the demo scene, fresh processes."""
    from services.worker.pipeline import synth

    scene_dir = tmp / "scene"
    synth.write_scene(synth.make_scene(0), scene_dir)
    cmd = [
        sys.executable,
        "-m",
        "services.worker.cli.main",
        "reconstruct",
        "--left",
        str(scene_dir / "left.png"),
        "--right",
        str(scene_dir / "right.png"),
        "--calibration" if _has_flag("--calibration") else "--calib",
        str(scene_dir / "calib.json"),
    ]
    # Bytecode as an installed CLI has it: written once (here by an untimed run, into a private
    # cache; the worker image compiles at build), not recompiled in every timed run as it is
    # where PYTHONDONTWRITEBYTECODE is set (this project's shells): ~70 modules, ~0.05-0.1 s.
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPYCACHEPREFIX"] = str(tmp / "bytecode")
    subprocess.run([*cmd, "-o", str(tmp / "cli-untimed")], check=True, env=env, capture_output=True)
    walls: list[float] = []
    cpus: list[float] = []
    for k in range(repeats):
        start, used = time.perf_counter(), _children_cpu()
        subprocess.run([*cmd, "-o", str(tmp / f"cli-{k}")], check=True, env=env, capture_output=True)
        walls.append(time.perf_counter() - start)
        cpus.append(_children_cpu() - used)
    child_peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    trace = subprocess.run(
        [sys.executable, "-X", "importtime", *cmd[1:], "-o", str(tmp / "cli-trace")],
        check=True,
        env=env,
        capture_output=True,
        text=True,
    ).stderr
    imported = {line.rsplit("|", 1)[-1].strip() for line in trace.splitlines() if line.startswith("import time:")}
    return {
        "repeats": repeats,
        "median_seconds": round(statistics.median(walls), 3),
        "worst_seconds": round(max(walls), 3),
        "median_cpu_seconds": round(statistics.median(cpus), 3),
        "peak_rss_mb": round(child_peak_mb, 1),
        "heavy_imports": sorted(m for m in HEAVY_MODULES if m in imported),
    }


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _has_flag(flag: str) -> bool:
    from services.worker.cli.main import build_parser

    sub = build_parser()._subparsers._group_actions[0].choices["reconstruct"]  # type: ignore[union-attr]
    return any(flag in action.option_strings for action in sub._actions)


def compare(baseline: Path, repeats: int, cold: int) -> dict[str, Any]:
    """Measure a baseline checkout and this tree in the same run, each in a fresh interpreter."""
    here = Path(__file__).resolve().parents[1]
    out: dict[str, Any] = {}
    for label, tree in (("baseline", baseline.resolve()), ("current", here)):
        with tempfile.TemporaryDirectory(prefix="marsprint-jobspeed-") as name:
            target = Path(name) / "figures.json"
            env = {**os.environ, "PYTHONPATH": str(tree)}
            cmd = [sys.executable, str(Path(__file__).resolve()), "--repeats", str(repeats), "--cold", str(cold)]
            subprocess.run([*cmd, "--out", str(target)], check=True, env=env, cwd=tree, capture_output=True)
            figures = json.loads(target.read_text())
        out[label] = {"tree": str(tree), "commit": _commit(tree), **figures}
    return out


def _commit(tree: Path) -> str:
    done = subprocess.run(["git", "-C", str(tree), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    if done.returncode == 0:
        return done.stdout.strip()
    return (tree / "COMMIT").read_text().strip() if (tree / "COMMIT").exists() else tree.name


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="timed warm jobs")
    parser.add_argument("--cold", type=int, default=3, help="timed whole-process runs")
    parser.add_argument("--out", type=Path, default=None, help="write the figures as JSON here")
    parser.add_argument("--baseline", type=Path, default=None, help="an earlier checkout to measure beside this one")
    args = parser.parse_args(argv)
    if args.baseline is not None:
        from benchmarks.common.results import write_results

        started = time.perf_counter()
        pair = compare(args.baseline, args.repeats, args.cold)
        print(json.dumps(pair, indent=2))
        write_results("job_speed", pair, quick=False, started=started, out=args.out)
        return 0
    with tempfile.TemporaryDirectory(prefix="marsprint-jobspeed-") as name:
        tmp = Path(name)
        result = {"warm_job": warm_job(args.repeats, tmp), "whole_process": whole_process(args.cold, tmp)}
    print(json.dumps(result, indent=2))
    if args.out is not None:
        args.out.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
