"""``make reliability``: the bad-input corpus, the fuzzing, the faults and the load run, in one table.

    python -m benchmarks.reliability [--quick] [--failover-only] [--out JSON] [--doc MD]

Runs the reliability suite (tests/reliability, plus the lost-worker faults of
tests/e2e/test_faults.py) with ``MARSPRINT_RELIABILITY_FIGURES`` set, so the tests write what they
saw; then the lost-worker measurement (benchmarks/failover.py: ten main-process kills and three
pauses under the shipped lease, time to resume and duplicates, beside RabbitMQ's redelivery);
then the load run (benchmarks/load.py: 200 jobs at once, 2 workers, 50 polling clients;
``--quick``: 20 jobs).  Prints one table, writes ``benchmarks/results/reliability.json`` and
``docs/RELIABILITY.md``.  ``--failover-only`` re-runs only the lost-worker tests and measurement
and takes every other figure from the previous results file (the document says so).
Exits non-zero when a test failed, any response was a 5xx, or a job was lost or run twice.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

from benchmarks import common
from benchmarks.failover import run_gil_probe, run_leases, run_rabbitmq
from benchmarks.load import percentiles_ms, run_load
from benchmarks.reliability_doc import COLUMNS, resume_figures, write_doc

FAULTS = "tests/e2e/test_faults.py"
SUITE = ["tests/reliability", FAULTS]
#: The lost-worker fault tests: (test name, table label, jobs the test submits).
LOST_WORKER_TESTS = [
    ("test_worker_main_process_sigkilled_mid_job", "worker main process SIGKILLed mid-job (lease 3 s)", 1),
    ("test_paused_worker_comes_back", "worker paused past its lease, then resumed", 2),
    ("test_a_job_longer_than_the_visibility_timeout", "job outlasting the visibility timeout (5 s)", 1),
    ("test_broker_restart_with_jobs_queued", "broker SIGKILLed with 3 jobs queued, restarted", 5),
    ("test_two_workers_share_a_batch", "2 workers share 6 jobs", 6),
]
#: The load test inside the suite is the short one; this script runs the full load itself.
SKIP = ["--deselect", "tests/reliability/test_load.py"]
FIGURES_ENV = "MARSPRINT_RELIABILITY_FIGURES"
DOC = common.ROOT / "docs" / "RELIABILITY.md"


def run_suite(workdir: Path, suite: list[str] = SUITE) -> tuple[dict[str, Any], dict[str, str]]:
    """Run the suite; return the figures it wrote and each test's outcome (``passed``/``failed``/...)."""
    figures, junit = workdir / "figures.json", workdir / "junit.xml"
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", f"--junitxml={junit}", *suite, *SKIP]
    subprocess.run(cmd, cwd=common.ROOT, env={**os.environ, FIGURES_ENV: str(figures)}, check=False)
    outcomes: dict[str, str] = {}
    if junit.exists():
        for case in ET.parse(junit).iter("testcase"):
            kinds = {child.tag for child in case}
            outcome = next((k for k in ("failure", "error", "skipped") if k in kinds), "passed")
            outcomes[f"{case.get('classname')}::{case.get('name')}"] = outcome
    data = json.loads(figures.read_text()) if figures.exists() else {"statuses": {}, "latencies_s": {}, "cases": []}
    return data, outcomes


def _count(statuses: dict[str, int], low: int, high: int) -> int:
    return sum(v for k, v in statuses.items() if low <= int(k) < high)


def _passed(outcomes: dict[str, str], fragment: str) -> bool:
    hits = [v for k, v in outcomes.items() if fragment in k]
    return bool(hits) and all(v == "passed" for v in hits)


def rows(
    figures: dict[str, Any], outcomes: dict[str, str], load: dict[str, Any], failover: dict[str, Any]
) -> list[dict[str, Any]]:
    """The table: one row per part of the suite and per fault."""
    out: list[dict[str, Any]] = []
    statuses, latencies = figures.get("statuses", {}), figures.get("latencies_s", {})
    cases = figures.get("cases", [])
    corpus = statuses.get("corpus", {})
    accepted = [c for c in cases if c.get("status") == 202]
    out.append(
        {
            "part": "bad-input corpus (real API + worker)",
            "cases": len(cases),
            "4xx": _count(corpus, 400, 500),
            "failed_cleanly": sum(c.get("final") == "failed" for c in accepted),
            "5xx": _count(corpus, 500, 600),
            "jobs": len(accepted),
            "succeeded": sum(c.get("final") == "succeeded" for c in accepted),
            "lost": sum(c.get("final") is None for c in accepted),
            **percentiles_ms(latencies.get("corpus", [])),
            "ok": _passed(outcomes, "test_corpus"),
        }
    )
    for part, label in (("fuzz", "API fuzzing (schemathesis, in-process)"), ("security", "keys on every route")):
        seen = statuses.get(part, {})
        out.append(
            {
                "part": label,
                "cases": sum(seen.values()),
                "4xx": _count(seen, 400, 500),
                "5xx": _count(seen, 500, 600),
                "jobs": seen.get("202"),
                **percentiles_ms(latencies.get(part, [])),
                "ok": _passed(outcomes, f"test_{part}"),
            }
        )
    for test, label, jobs in LOST_WORKER_TESTS:
        passed = _passed(outcomes, test)
        out.append(
            {
                "part": label,
                "jobs": jobs,
                "succeeded": jobs if passed else None,
                "lost": 0 if passed else None,
                "ok": passed,
            }
        )
    leases = failover["leases"]
    trials = leases["trials"]
    worst = leases["kills"].get("worst_s")
    out.append(
        {
            "part": f"lost worker, shipped lease {leases['lease_s']:.0f} s: {leases['kills']['n']} main-process kills",
            "jobs": sum(t["fault"] == "kill" for t in trials),
            "succeeded": sum(t["fault"] == "kill" and t["status"] == "succeeded" for t in trials),
            "lost": sum(t["fault"] == "kill" and t["status"] != "succeeded" for t in trials)
            + sum(t["fault"] == "kill" for t in trials if _duplicated(t)),
            "resume": resume_figures(leases["kills"]),
            "ok": worst is not None and worst <= RESUME_TARGET_S and not any(_duplicated(t) for t in trials),
        }
    )
    out.append(
        {
            "part": f"worker paused past the shipped lease, then resumed: {leases['pauses']['n']} times",
            "jobs": sum(t["fault"] == "pause" for t in trials),
            "succeeded": sum(t["fault"] == "pause" and t["status"] == "succeeded" for t in trials),
            "lost": sum(t["fault"] == "pause" and (t["status"] != "succeeded" or _duplicated(t)) for t in trials),
            "resume": resume_figures(leases["pauses"]),
            "ok": not any(t["fault"] == "pause" and _duplicated(t) for t in trials),
        }
    )
    for fault in figures.get("faults", []):
        out.append(
            {
                "part": fault["fault"],
                "jobs": fault["submitted"],
                "succeeded": fault["succeeded"],
                "failed_cleanly": fault["failed_cleanly"],
                "lost": fault["lost"],
                "ok": _passed(outcomes, "test_faults") and fault["lost"] == 0,
            }
        )
    rss = load["rss_mb"].values()
    out.append(
        {
            "part": f"load: {load['jobs']} jobs at once, {load['workers']} workers, {load['pollers']} pollers",
            "cases": load["poll_requests"],
            "5xx": None,
            "jobs": load["accepted"],
            "succeeded": load["succeeded"],
            "lost": load["lost"] + load["duplicated"],
            "p50_ms": load["poll_p50_ms"],
            "p99_ms": load["poll_p99_ms"],
            "rss": ", ".join(f"{v['warm']:.0f}→{v['end']:.0f}" for v in rss),
            "ok": load["succeeded"] == load["jobs"] and load["lost"] == 0 and load["duplicated"] == 0,
        }
    )
    return out


#: The issue's bound on the time from a worker's death to its job's resumption.
RESUME_TARGET_S = 60.0


def _duplicated(trial: dict[str, Any]) -> bool:
    """A trial whose job was published by other than exactly one attempt, or not run exactly twice."""
    return (
        trial["published_by"] != 1
        or bool(trial["late_writes"])
        or trial["attempts"] != 2
        or trial["status"] != "succeeded"
        or not trial["stopped_superseded"]
    )


def main() -> int:
    """Run everything, print the table, write the JSON and the document."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a 20-job load run instead of 200")
    parser.add_argument(
        "--failover-only",
        action="store_true",
        help="re-run only the lost-worker tests and measurement; take the rest from the previous results",
    )
    parser.add_argument("--out", type=Path, default=None, help="results JSON (default benchmarks/results/)")
    parser.add_argument("--doc", type=Path, default=DOC)
    args = parser.parse_args()
    started = time.perf_counter()
    reused = None
    with tempfile.TemporaryDirectory(prefix="marsprint-reliability-") as tmp:
        if args.failover_only:
            previous = json.loads((args.out or common.RESULTS_DIR / "reliability.json").read_text())
            meta = previous["meta"]
            reused = f"the run of {meta['finished']} (commit {meta['commit']})"
            _, fresh = run_suite(Path(tmp), [FAULTS])
            figures, load = previous["figures"], previous["load"]
            outcomes = {k: v for k, v in previous["tests"].items() if "test_e2e" not in k and "e2e." not in k}
            outcomes.update(fresh)
        else:
            figures, outcomes = run_suite(Path(tmp))
    failover = {"leases": run_leases(10, 3), "rabbitmq": run_rabbitmq(10), "gil": run_gil_probe()}
    if not args.failover_only:
        load = run_load(20 if args.quick else 200, 2, 50)
    table = rows(figures, outcomes, load, failover)
    print(common.format_table(table, COLUMNS))
    common.write_results(
        "reliability",
        {"table": table, "tests": outcomes, "failover": failover, "figures": figures, "load": load},
        quick=args.quick,
        started=started,
        out=args.out,
    )
    write_doc(args.doc, table, figures, load, failover, reused)
    print(f"wrote {args.doc}")
    broken = [r["part"] for r in table if not r["ok"] or (r.get("5xx") or 0) > 0 or (r.get("lost") or 0) > 0]
    failed = [name for name, outcome in outcomes.items() if outcome in ("failure", "error")]
    for name in failed:
        print(f"FAILED {name}", file=sys.stderr)
    return 1 if broken or failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
