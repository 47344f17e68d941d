"""Lost workers, measured: how soon a killed worker's job resumes, and whether any job ran twice.

    python -m benchmarks.failover [--kills 10] [--pauses 3] [--out JSON]

Two mechanisms side by side:

* **leases** (what marsprint ships): a local stack as ``make up`` runs it (tests/e2e's ``Stack``,
  the shipped heartbeat and lease), two workers.  ``--kills`` times a job is submitted, the
  worker running it has its main process SIGKILLed mid-job, and a fresh worker replaces it;
  ``--pauses`` times the worker is SIGSTOPped past its lease and then SIGCONTed.  Reported: the
  time from the kill (or pause) to the start of the next attempt (median and worst), and the
  duplicate count: jobs whose outcome was published by more than one attempt, plus jobs that did
  not end ``succeeded`` after exactly two attempts.
* **RabbitMQ redelivery** (the broker alternative): plain AMQP consumers (kombu) on the
  RabbitMQ at 127.0.0.1:5672, one private queue: a consumer holding an unacknowledged message is
  SIGKILLed and the time until another consumer gets the message is measured; then one holder is
  SIGSTOPped (AMQP heartbeat 10 s) to see when, and whether, the broker hands the message on.
  Skipped, with the reason, when no RabbitMQ answers.

Beside them, the GIL probe: how long a sleeping thread stalls while each long native call of the
pipeline runs (OpenCV SGBM, scipy's KD-tree, Open3D's Poisson), i.e. whether a heartbeat thread
inside the pool process would keep beating.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
import uuid
from pathlib import Path
from typing import Any

from benchmarks import common
from tests.e2e.conftest import Stack
from tests.e2e.failover import kill_main, log_lines, record, runner, stamp, wait_record
from tests.e2e.helpers import submit, wait_final
from tests.utils.redis_server import RedisProcess, free_port

AMQP_URL = "amqp://guest:guest@127.0.0.1:5672//"


def _summary(seconds: list[float]) -> dict[str, Any]:
    if not seconds:
        return {"n": 0, "median_s": None, "worst_s": None, "all_s": []}
    return {
        "n": len(seconds),
        "median_s": round(statistics.median(seconds), 3),
        "worst_s": round(max(seconds), 3),
        "all_s": [round(s, 3) for s in seconds],
    }


def _published_by(stack: Stack, names: list[str], job_id: str) -> int:
    return sum(len(log_lines(stack, n, f"job {job_id}: succeeded")) for n in names)


def _late_writes(stack: Stack, final: dict[str, Any]) -> int:
    finished = stamp(final["finished_at"])
    job_dir = stack.artifact_dir / final["id"]
    return sum(1 for p in job_dir.iterdir() if p.is_file() and p.stat().st_mtime > finished)


def run_leases(kills: int, pauses: int, *, deadline_s: float = 240.0) -> dict[str, Any]:
    """Kill (and pause) the worker running a job, again and again; return the figures."""
    with tempfile.TemporaryDirectory(prefix="marsprint-failover-") as tmp:
        root = Path(tmp)
        server = RedisProcess(root / "redis", args=["--appendonly", "yes", "--appendfsync", "always"])
        server.start()
        stack = Stack(root, server.url, free_port(), f"fo{uuid.uuid4().hex[:6]}", env=common.SHIPPED_ENV, redis=server)
        seen: list[str] = []
        trials: list[dict[str, Any]] = []
        try:
            stack.start_api()
            live = ["w0", "w1"]
            for name in live:
                stack.start_worker(name)
                seen.append(name)
            # A fresh worker's reaper waits one lease before acting; let both be ready.
            time.sleep(float(common.SHIPPED_ENV["MARSPRINT_JOB_LEASE_S"]))
            for i in range(kills + pauses):
                fault = "kill" if i < kills else "pause"
                job = submit(stack.base_url, width=640, height=480, seed=100 + i)
                rec = wait_record(
                    stack, job["id"], lambda r: r.status.value == "running" and r.stage is not None, deadline_s
                )
                victim = runner(stack, rec, live)
                if fault == "kill":
                    struck = kill_main(stack, victim)
                else:
                    struck = time.time()
                    os.killpg(stack.procs[victim].pid, signal.SIGSTOP)
                try:
                    second = wait_record(stack, job["id"], lambda r: r.attempts >= 2, deadline_s)
                finally:
                    if fault == "pause":
                        os.killpg(stack.procs[victim].pid, signal.SIGCONT)
                final = wait_final(stack.base_url, job["id"], timeout_s=deadline_s)
                if fault == "kill":
                    stack.kill(victim)
                    live.remove(victim)
                    fresh = f"w{len(seen)}"
                    stack.start_worker(fresh)
                    seen.append(fresh)
                    live.append(fresh)
                else:
                    # The paused worker must come back to a superseded attempt and stop.
                    deadline = time.monotonic() + 60
                    while not log_lines(stack, victim, f"job {job['id']}: attempt 1 superseded"):
                        if time.monotonic() > deadline:
                            break
                        time.sleep(0.2)
                trials.append(
                    {
                        "fault": fault,
                        "job": job["id"],
                        "resume_s": round(second.started_at - struck, 2) if second.started_at else None,
                        "status": final["status"],
                        "attempts": final["attempts"],
                        "published_by": _published_by(stack, seen, job["id"]),
                        "late_writes": _late_writes(stack, final) if final["status"] == "succeeded" else 0,
                        "stopped_superseded": fault == "kill"
                        or bool(log_lines(stack, victim, f"job {job['id']}: attempt 1 superseded")),
                        "dispatch": record(stack, job["id"]).dispatch,
                    }
                )
                print(f"  {fault} {i + 1}: resumed after {trials[-1]['resume_s']} s, {final['status']}", flush=True)
        finally:
            stack.stop_all()
            server.stop()
    duplicates = sum(
        1
        for t in trials
        if t["published_by"] != 1
        or t["late_writes"]
        or t["attempts"] != 2
        or t["status"] != "succeeded"
        or not t["stopped_superseded"]
    )
    return {
        "heartbeat_s": float(common.SHIPPED_ENV["MARSPRINT_WORKER_HEARTBEAT_S"]),
        "lease_s": float(common.SHIPPED_ENV["MARSPRINT_JOB_LEASE_S"]),
        "kills": _summary([t["resume_s"] for t in trials if t["fault"] == "kill" and t["resume_s"] is not None]),
        "pauses": _summary([t["resume_s"] for t in trials if t["fault"] == "pause" and t["resume_s"] is not None]),
        "duplicates": duplicates,
        "trials": trials,
    }


#: One AMQP consumer, prefetch 1: prints "<tag> got <body> <epoch s>" per message; holds a first
#: delivery unacknowledged (a job in progress), acknowledges a redelivery at once (the rescue).
_CONSUMER = textwrap.dedent(
    """
    import sys, time, kombu
    url, queue, tag, heartbeat = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    with kombu.Connection(url, heartbeat=heartbeat) as conn:
        q = kombu.Queue(queue, durable=False, auto_delete=False)
        def on_message(body, message):
            text = body.decode() if isinstance(body, bytes) else str(body)
            print(tag, "got", text, repr(time.time()), flush=True)
            if message.delivery_info.get("redelivered"):
                message.ack()
        with kombu.Consumer(conn, [q], callbacks=[on_message], prefetch_count=1):
            print(tag, "ready", flush=True)
            while True:
                try:
                    conn.drain_events(timeout=1)
                except TimeoutError:
                    pass
                if heartbeat:
                    conn.heartbeat_check()
    """
)


class _Consumer:
    def __init__(self, url: str, queue: str, tag: str, log: Path, heartbeat: int = 0) -> None:
        self.tag, self.log = tag, log
        self.proc = subprocess.Popen(
            [sys.executable, "-c", _CONSUMER, url, queue, tag, str(heartbeat)],
            stdout=open(log, "w"),  # noqa: SIM115 - the child owns it
            stderr=subprocess.STDOUT,
        )

    def lines(self) -> list[str]:
        return self.log.read_text().splitlines() if self.log.exists() else []

    def got(self, body: str) -> float | None:
        for line in self.lines():
            parts = line.split()
            if len(parts) == 4 and parts[1] == "got" and parts[2] == body:
                return float(parts[3])
        return None

    def wait_ready(self, timeout_s: float = 30) -> None:
        deadline = time.monotonic() + timeout_s
        while not any(line.endswith("ready") for line in self.lines()):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"AMQP consumer did not start: {self.lines()[-5:]}")
            time.sleep(0.05)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()


def _holder(consumers: list[_Consumer], body: str, timeout_s: float = 30) -> _Consumer:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for c in consumers:
            if c.got(body) is not None:
                return c
        time.sleep(0.02)
    raise RuntimeError(f"nobody received {body}")


def _wait_other(consumers: list[_Consumer], holder: _Consumer, body: str, timeout_s: float) -> float | None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for c in consumers:
            if c is not holder and (when := c.got(body)) is not None:
                return when
        time.sleep(0.02)
    return None


def run_rabbitmq(kills: int, *, url: str = AMQP_URL, pause_heartbeat_s: int = 10) -> dict[str, Any]:
    """Kill and pause plain AMQP consumers holding a message; return the redelivery figures."""
    try:
        import kombu

        with kombu.Connection(url, connect_timeout=5) as conn:
            conn.connect()
            version = conn.connection.server_properties.get("version")
    except Exception as exc:  # noqa: BLE001 - any failure means: not measured, and why
        return {"skipped": f"no RabbitMQ at {url}: {exc}"}
    queue = f"marsprint-failover-{uuid.uuid4().hex[:8]}"
    out: dict[str, Any] = {"server": str(version), "queue": queue}
    with tempfile.TemporaryDirectory(prefix="marsprint-amqp-") as tmp, kombu.Connection(url) as conn:
        q = kombu.Queue(queue, durable=False, auto_delete=False)
        producer = conn.Producer()
        q(conn.default_channel).declare()
        consumers: list[_Consumer] = []
        try:
            made = 0

            def spawn(heartbeat: int = 0) -> _Consumer:
                nonlocal made
                made += 1
                c = _Consumer(url, queue, f"c{made}", Path(tmp) / f"c{made}.log", heartbeat)
                c.wait_ready()
                return c

            consumers = [spawn(), spawn()]
            seconds: list[float] = []
            for i in range(kills):
                body = f"kill{i}"
                producer.publish(body, routing_key=queue, serializer="raw")
                holder = _holder(consumers, body)
                struck = time.time()
                holder.proc.kill()
                holder.proc.wait()
                when = _wait_other(consumers, holder, body, 60)
                if when is not None:
                    seconds.append(when - struck)
                consumers.remove(holder)
                consumers.append(spawn())
            out["kills"] = _summary(seconds)
            for c in consumers:
                c.stop()
            consumers = [spawn(pause_heartbeat_s), spawn(pause_heartbeat_s)]
            producer.publish("pause", routing_key=queue, serializer="raw")
            holder = _holder(consumers, "pause")
            struck = time.time()
            holder.proc.send_signal(signal.SIGSTOP)
            when = _wait_other(consumers, holder, "pause", 6 * pause_heartbeat_s)
            holder.proc.send_signal(signal.SIGCONT)
            time.sleep(2.0)
            out["pause"] = {
                "heartbeat_s": pause_heartbeat_s,
                "redelivered_after_s": None if when is None else round(when - struck, 2),
                # The broker gave the message to a second consumer while the first, only
                # paused, still held it: without a fence both would run the job.
                "second_holder_while_first_alive": when is not None,
            }
        finally:
            for c in consumers:
                c.stop()
            q(conn.default_channel).delete()
    return out


def _stall(fn: Any) -> tuple[float, float]:
    """Run ``fn`` while a thread sleeps in 5 ms steps; return (call seconds, the thread's longest stall)."""
    gaps: list[float] = []
    stop = threading.Event()

    def tick() -> None:
        last = time.perf_counter()
        while not stop.is_set():
            time.sleep(0.005)
            now = time.perf_counter()
            gaps.append(now - last)
            last = now

    thread = threading.Thread(target=tick)
    thread.start()
    began = time.perf_counter()
    fn()
    took = time.perf_counter() - began
    stop.set()
    thread.join()
    return took, max(gaps, default=took)


def run_gil_probe() -> list[dict[str, Any]]:
    """Does each long native call of the pipeline release the GIL?  A thread's stall during it says.

    A heartbeat thread living beside the pipeline would stall exactly as long as the probe thread;
    the worker's heartbeat lives in the main process instead, which runs none of these calls.
    """
    import cv2
    import numpy as np
    import open3d as o3d
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(0)
    left = rng.integers(0, 255, (960, 1280), dtype=np.uint8)
    right = np.roll(left, 8, axis=1)
    sgbm = cv2.StereoSGBM_create(0, 128, 5)
    points = rng.random((400_000, 3))
    tree = cKDTree(points)
    u, v = np.meshgrid(np.linspace(0, 1, 300), np.linspace(0, 1, 300))
    surface = np.stack([u.ravel(), v.ravel(), 0.1 * np.sin(6 * u.ravel()) * np.cos(5 * v.ravel())], axis=1)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(surface))
    cloud.estimate_normals()
    calls = [
        ("OpenCV StereoSGBM.compute, 1280 x 960, three times", lambda: [sgbm.compute(left, right) for _ in range(3)]),
        ("scipy cKDTree.query, 400 000 points, k = 8", lambda: tree.query(points, k=8)),
        (
            "Open3D create_from_point_cloud_poisson, 90 000 points, depth 9",
            lambda: o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(cloud, depth=9),
        ),
    ]
    out = []
    for label, fn in calls:
        took, stall = _stall(fn)
        out.append({"call": label, "seconds": round(took, 2), "thread_stall_s": round(stall, 3)})
        print(f"  {label}: {took:.2f} s, a sleeping thread stalled up to {stall:.3f} s", flush=True)
    return out


def main() -> int:
    """Run both measurements, print them, write benchmarks/results/failover.json."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kills", type=int, default=10)
    parser.add_argument("--pauses", type=int, default=3)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    started = time.perf_counter()
    result = {
        "leases": run_leases(args.kills, args.pauses),
        "rabbitmq": run_rabbitmq(args.kills),
        "gil": run_gil_probe(),
    }
    print(result)
    common.write_results("failover", result, quick=False, started=started, out=args.out)
    return 0 if result["leases"]["duplicates"] == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
