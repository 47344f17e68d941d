"""Faults on the real stack: Redis crash with append-only persistence, API restart, time limits, store full.

(A worker SIGKILLed mid-job is tests/e2e/test_faults.py; ``make reliability`` runs it with these.)
Each test records the jobs it submitted and how they ended, for docs/RELIABILITY.md.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from collections.abc import Iterator
from datetime import datetime
from pathlib import Path

import httpx
import psutil
import pytest

from tests.e2e.conftest import Stack
from tests.e2e.helpers import FAST, download_mesh, get_job, submit, wait_final, wait_until
from tests.reliability.conftest import Figures
from tests.utils.stereo import pair_bytes

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

#: The time-limited worker: soft limit, then the hard kill `job_kill_grace_s` (2 s) later.
TIME_LIMIT_S = 6


@pytest.fixture(scope="module")
def stack_redis_args() -> list[str]:
    """Every write on disk before Redis answers it: a crash loses nothing."""
    return ["--appendonly", "yes", "--appendfsync", "always"]


def record(figures: Figures, fault: str, finals: list[dict], *, expected: str = "succeeded", **extra: object) -> None:
    """Count what a fault did to its jobs (a job not final by the deadline is lost)."""
    statuses = [f["status"] for f in finals]
    figures.faults.append(
        {
            "fault": fault,
            "submitted": len(finals),
            "succeeded": statuses.count("succeeded"),
            "failed_cleanly": sum(f["status"] == "failed" and f["error"]["code"] != "internal_error" for f in finals),
            "lost": sum(1 for s in statuses if s not in {"succeeded", "failed", "cancelled"}),
            "expected": expected,
            **extra,
        }
    )


def settle(stack: Stack, ids: list[str], timeout_s: float = 150) -> list[dict]:
    """Wait for every job to reach a final state; a job still unfinished at the deadline comes back as is."""
    deadline, finals = time.monotonic() + timeout_s, []
    for job_id in ids:
        try:
            finals.append(wait_final(stack.base_url, job_id, timeout_s=max(1.0, deadline - time.monotonic())))
        except AssertionError:
            finals.append(get_job(stack.base_url, job_id))
    return finals


def test_redis_crash_with_append_only_file_loses_no_job(stack: Stack, figures: Figures) -> None:
    assert stack.redis is not None
    ids = [submit(stack.base_url, seed=40 + i)["id"] for i in range(4)]
    wait_until(stack.base_url, ids[0], lambda j: j["status"] == "running")
    # SIGKILL: no shutdown save; only what the append-only file already holds survives.
    stack.redis.stop(signal.SIGKILL)
    assert httpx.get(f"{stack.base_url}/v1/jobs/{ids[1]}", timeout=10).json()["code"] == "job_store_unavailable"
    time.sleep(1.0)
    stack.redis.start()
    ids.append(submit(stack.base_url, seed=45)["id"])  # the API's producer reconnects too
    finals = settle(stack, ids)
    record(figures, "Redis SIGKILLed and restarted (AOF, fsync always)", finals)
    assert [f["status"] for f in finals] == ["succeeded"] * len(ids), [f["error"] for f in finals]
    assert stack.procs["worker"].poll() is None


def test_api_restart_keeps_status_and_artifacts(stack: Stack, figures: Figures) -> None:
    done = wait_final(stack.base_url, submit(stack.base_url, seed=50)["id"])
    running = submit(stack.base_url, seed=51)
    wait_until(stack.base_url, running["id"], lambda j: j["status"] == "running")
    stack.kill("api", signal.SIGKILL)
    stack.start_api()
    finals = settle(stack, [done["id"], running["id"]])
    record(figures, "API SIGKILLed and restarted while a job runs", finals)
    assert [f["status"] for f in finals] == ["succeeded", "succeeded"]
    assert get_job(stack.base_url, done["id"])["artifacts"] == done["artifacts"]
    for final in finals:
        assert download_mesh(stack.base_url, final["id"]).is_watertight


def _pool_child(stack: Stack, name: str) -> psutil.Process:
    children = psutil.Process(stack.procs[name].pid).children()
    assert len(children) == 1, children  # concurrency 1: one pool process
    return children[0]


def _seconds_since_start(job: dict) -> float:
    started = datetime.fromisoformat(job["started_at"].replace("Z", "+00:00"))
    return time.time() - started.timestamp()


def test_time_limits_end_jobs_failed_timeout_and_the_worker_serves_on(stack: Stack, figures: Figures) -> None:
    # A stopped pool process stands for work stuck past its limit (a native call, swapping):
    # resumed before the hard limit it meets the soft one; left stopped it is killed.
    stack.kill("worker", signal.SIGTERM)
    env = {"MARSPRINT_JOB_TIME_LIMIT_S": str(TIME_LIMIT_S)}
    worker = stack.start_worker("limited", env=env)
    try:
        # Larger pairs (a stopped job costs no CPU): the stop lands well before the job could end.
        soft = submit(stack.base_url, width=640, height=480, seed=60)
        wait_until(stack.base_url, soft["id"], lambda j: j["status"] == "running")
        child = _pool_child(stack, "limited")
        child.suspend()
        time.sleep(max(0.0, TIME_LIMIT_S + 0.5 - _seconds_since_start(get_job(stack.base_url, soft["id"]))))
        child.resume()
        soft_final = wait_final(stack.base_url, soft["id"], timeout_s=30)

        hard = submit(stack.base_url, width=640, height=480, seed=61)
        wait_until(stack.base_url, hard["id"], lambda j: j["status"] == "running")
        stuck = _pool_child(stack, "limited")
        stuck.suspend()
        hard_final = wait_final(stack.base_url, hard["id"], timeout_s=TIME_LIMIT_S + 30)
        _, alive = psutil.wait_procs([stuck], timeout=15)  # the worker kills the stuck process
        assert not alive, alive

        after = wait_final(stack.base_url, submit(stack.base_url, seed=62)["id"])
        record(figures, "job past its soft / hard time limit, then a normal job", [soft_final, hard_final, after])
        assert soft_final["status"] == "failed" and soft_final["error"]["code"] == "job_timeout", soft_final
        assert hard_final["status"] == "failed" and hard_final["error"]["code"] == "job_timeout", hard_final
        assert "hard time limit" in hard_final["error"]["detail"]
        assert after["status"] == "succeeded" and worker.poll() is None, stack.log("limited")
    finally:
        stack.kill("limited", signal.SIGTERM)
        stack.start_worker("worker")


@pytest.fixture
def small_store(stack: Stack) -> Iterator[Path]:
    """The stack's artifact directory on a 256 KiB tmpfs: room for a job's inputs, not its meshes."""
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a small tmpfs needs root (CI and the dev machines run as root)")
    target = stack.artifact_dir
    target.mkdir(parents=True, exist_ok=True)
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(target)], capture_output=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.decode(errors='replace').strip()}")
    try:
        yield target
    finally:
        subprocess.run(["umount", "-l", str(target)], check=False)


def _remount(target: Path, options: str) -> None:
    subprocess.run(["mount", "-o", f"remount,{options}", str(target)], check=True)


def test_full_or_read_only_store_fails_jobs_cleanly(stack: Stack, small_store: Path, figures: Figures) -> None:
    full = wait_final(stack.base_url, submit(stack.base_url, seed=70)["id"])
    leftovers = list(small_store.glob(f"{full['id']}/*"))
    _remount(small_store, "ro")
    left, right, calib = pair_bytes(160, 120, seed=72)
    files = {"left": ("l.png", left), "right": ("r.png", right), "calibration": ("c.json", calib)}
    refused = httpx.post(f"{stack.base_url}/v1/jobs", files=files, data=FAST, timeout=30)
    _remount(small_store, "rw,size=64m")
    after = wait_final(stack.base_url, submit(stack.base_url, seed=71)["id"])
    record(
        figures,
        "artifact store full (256 KiB tmpfs), then given space",
        [full, after],
        expected="failed, succeeded",
        read_only_submit=refused.status_code,
    )
    assert full["status"] == "failed" and full["error"]["code"] == "artifact_store_error", full
    assert "space" in full["error"]["detail"]
    assert leftovers == []  # what the failed job managed to write was removed, freeing the space
    assert after["status"] == "succeeded" and stack.procs["worker"].poll() is None
    # Read-only: the API cannot store the inputs, answers 503 with the store's code, creates no job.
    assert refused.status_code == 503 and refused.json()["code"] == "artifact_store_error", refused.text
    assert "Traceback" not in refused.text
