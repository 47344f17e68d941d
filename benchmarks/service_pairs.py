"""Multi-pair jobs through the service: one worker against two, wall times, who ran each pair, peak memory.

    python -m benchmarks.service_pairs [--pairs 4] [--seed 1] [--single] [--out JSON]

A local stack as ``make up`` runs it (tests/e2e's ``Stack``: Redis, the API, Celery workers
with the shipped heartbeat and lease), fed synthetic Navcam pairs with their camera models
(``pipeline.synth.navcam``, the sol-395 models panned about the mast, frames binned to 644 × 484).  For one worker, then
two, it submits an ``--pairs``-pair job (``marsprint.pair`` per pair, ``marsprint.fuse`` as the
chord's callback) and prints, per run: the wall time from submission to ``succeeded``, each
pair task's own seconds (claim to finish, from its pair record) and worker, the fusion's
seconds, the job's wall time over one pair task's (mean), and the peak resident memory of each
worker's process tree (sampled every 0.1 s).  ``--single`` also times today's one-pair path
(``marsprint.reconstruct`` on the first pair: rectification, matching, completion, print).
Not a timed test: the figures depend on the machine (and on what else runs on it).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import httpx
import psutil

from benchmarks.common.stack import SHIPPED_ENV
from tests.e2e.conftest import Stack
from tests.e2e.helpers import wait_final
from tests.utils.navcam import navcam_pairs, pair_parts
from tests.utils.redis_server import RedisProcess, free_port

OPTIONS = {"formats": "stl", "print_size_mm": "120"}


class PeakRss:
    """Samples the resident memory of each named process tree until stopped; keeps the peaks (bytes)."""

    def __init__(self, procs: dict[str, int], period_s: float = 0.1) -> None:
        self.procs, self.period_s, self.peak = procs, period_s, dict.fromkeys(procs, 0)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            for name, pid in self.procs.items():
                try:
                    root = psutil.Process(pid)
                    tree = [root, *root.children(recursive=True)]
                    rss = sum(p.memory_info().rss for p in tree if p.is_running())
                except psutil.Error:
                    continue
                self.peak[name] = max(self.peak[name], rss)

    def __enter__(self) -> PeakRss:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def _pair_seconds(stack: Stack, job_id: str, count: int) -> list[float]:
    import redis

    client = redis.Redis.from_url(stack.redis_url, decode_responses=True)
    out = []
    for index in range(count):
        rec: dict[str, str] = client.hgetall(f"{stack.prefix}:pair:{job_id}:{index}")  # type: ignore[assignment]
        out.append(round(float(rec["updated_at"]) - float(rec["started_at"]), 2))
    return out


def _run_job(stack: Stack, parts: list[Any], workers: list[str]) -> dict[str, Any]:
    pids = {name: stack.procs[name].pid for name in workers}
    with PeakRss(pids) as rss:
        started = time.monotonic()
        resp = httpx.post(f"{stack.base_url}/v1/jobs", files=parts, data=OPTIONS, timeout=120)
        resp.raise_for_status()
        final = wait_final(stack.base_url, resp.json()["id"], timeout_s=1800)
        wall = time.monotonic() - started
    if final["status"] != "succeeded":
        raise RuntimeError(f"job {final['id']} ended {final['status']}: {final['error']}")
    pairs = final.get("pairs") or []
    out: dict[str, Any] = {
        "wall_s": round(wall, 2),
        "pair_workers": [str(p["worker"]).split("@", 1)[0] for p in pairs],
        "peak_rss_mb": {name: round(peak / 2**20) for name, peak in rss.peak.items()},
    }
    if pairs:
        seconds = _pair_seconds(stack, final["id"], len(pairs))
        out["pair_task_s"] = seconds
        out["wall_over_one_pair"] = round(wall / (sum(seconds) / len(seconds)), 2)
    return out


def measure(n_pairs: int, seed: int, root: Path, *, single: bool = False) -> dict[str, Any]:
    """Run the n-pair job (and with ``single`` today's one-pair job) on one worker, then two."""
    pairs = navcam_pairs(seed=seed, n_pairs=n_pairs)
    one = pair_parts(pairs[:1])
    many = pair_parts(pairs)
    server = RedisProcess(root / "redis")
    server.start()
    stack = Stack(root, server.url, free_port(), f"sp{uuid.uuid4().hex[:6]}", env=SHIPPED_ENV, redis=server)
    results: dict[str, Any] = {"pairs": n_pairs, "seed": seed}
    try:
        stack.start_api()
        for key, names in (("one_worker", ["w1"]), ("two_workers", ["w1", "w2"])):
            stack.start_worker(names[-1])
            results[key] = {"pairs": _run_job(stack, many, names)}
            if single:
                results[key]["one_pair"] = _run_job(stack, one, names)
    finally:
        stack.stop_all()
        server.stop()
    return results


def _print(results: dict[str, Any]) -> None:
    n = results["pairs"]
    print(f"{n}-pair job (synthetic Navcam pairs, 644 x 484, seed {results['seed']}) through the service")
    print(f"{'workers':<8} {'job wall s':>10} {'pair tasks s':>24} {'wall/pair':>9}  pair workers      peak RSS")
    for label, key in (("1", "one_worker"), ("2", "two_workers")):
        row = results[key]["pairs"]
        tasks = " ".join(f"{t:.1f}" for t in row["pair_task_s"])
        rss = ", ".join(f"{k} {v} MB" for k, v in row["peak_rss_mb"].items())
        ran = ",".join(row["pair_workers"])
        print(f"{label:<8} {row['wall_s']:>10.1f} {tasks:>24} {row['wall_over_one_pair']:>9.2f}  {ran:<17} {rss}")
        if "one_pair" in results[key]:
            print(f"{'':<8} today's one-pair job (marsprint.reconstruct): {results[key]['one_pair']['wall_s']:.1f} s")
    one_w, two_w = results["one_worker"]["pairs"]["wall_s"], results["two_workers"]["pairs"]["wall_s"]
    both = sorted(set(results["two_workers"]["pairs"]["pair_workers"]))
    print(f"two workers: {one_w / two_w:.2f}x faster on the {n}-pair job; its pairs ran on {', '.join(both)}")


def main() -> int:
    """Parse arguments, run, print (and write ``--out``)."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pairs", type=int, default=4, help="pairs of the multi-pair job (2-8)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--single", action="store_true", help="also time today's one-pair job")
    parser.add_argument("--out", type=Path, help="also write the figures as JSON")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="marsprint-service-pairs-") as tmp:
        results = measure(args.pairs, args.seed, Path(tmp), single=args.single)
    _print(results)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
