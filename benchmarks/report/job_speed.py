"""Section 6b of docs/BENCHMARKS.md: the default job before and after, from ``results/job_speed.json``."""

from __future__ import annotations

from typing import Any

from benchmarks.report.helpers import md_table, opening, times_ratio

__all__ = ["job_speed_section"]

#: The issue's targets: the default 640 × 480 job in a warm process, and the CLI as a whole process.
TARGETS_S = {"warm_job": 0.8, "whole_process": 1.5}


def job_speed_section(data: dict[str, Any] | None) -> list[str]:
    """The default job's wall and CPU seconds, stages and peak memory: a baseline commit and this one."""
    out = opening("### 6b. The default job, before and after (`benchmarks/job_speed.py --baseline`)", data, "job_speed")
    if data is None:
        return out
    base, cur = data["baseline"], data["current"]
    out += [
        f"Both trees measured in the same run, each in fresh interpreters (baseline first): "
        f"baseline {base['commit']}, current {cur['commit']}. Warm job: the default 640×480 job on the "
        f"synthetic demo scene, {cur['warm_job']['repeats']} timed repeats after one warm-up in one process; "
        f"whole process: `marsprint reconstruct` of the same scene from files, {cur['whole_process']['repeats']} "
        "fresh interpreters (bytecode cached by one untimed run). Medians; CPU seconds (user + system) "
        "beside wall seconds, since the cores are shared and wall time moves with other processes' load.",
        "",
    ]
    rows = []
    for key, label in (("warm_job", "default job, warm process"), ("whole_process", "`marsprint reconstruct`, whole")):
        b, c = base[key], cur[key]
        target = TARGETS_S[key]
        verdict = "**met**" if c["median_seconds"] <= target else "**missed**"
        rows.append(
            [
                label,
                f"{b['median_seconds']:.2f} / {b['median_cpu_seconds']:.2f}",
                f"{c['median_seconds']:.2f} / {c['median_cpu_seconds']:.2f}",
                f"{times_ratio(b['median_seconds'], c['median_seconds'])} / "
                f"{times_ratio(b['median_cpu_seconds'], c['median_cpu_seconds'])}",
                f"{b['worst_seconds']:.2f} → {c['worst_seconds']:.2f}",
                f"{b['peak_rss_mb']:.0f} → {c['peak_rss_mb']:.0f}",
                f"≤ {target} s: {verdict}",
            ]
        )
    out += md_table(
        ["measure", "baseline wall / CPU s", "current wall / CPU s", "speed-up wall / CPU", "worst wall s",
         "peak RSS MB", "target (wall)"],
        rows,
    )  # fmt: skip
    heavy_b = ", ".join(base["whole_process"]["heavy_imports"]) or "none"
    heavy_c = ", ".join(cur["whole_process"]["heavy_imports"]) or "none"
    out += [f"Heavy modules the CLI's default path imports: baseline {heavy_b}; current {heavy_c}.", ""]
    per_stage = [tree["warm_job"]["stages_median_seconds"] for tree in (base, cur)]
    stages = list(dict.fromkeys([*per_stage[0], *per_stage[1]]))
    out += ["Median seconds per stage of the warm job (wall):", ""]
    out += md_table(
        ["tree", *stages],
        [
            [tree["commit"], *(_seconds(tree["warm_job"]["stages_median_seconds"].get(s)) for s in stages)]
            for tree in (base, cur)
        ],
    )
    return out


def _seconds(value: float | None) -> str:
    return "–" if value is None else f"{value:.3f}"
