"""Steps of the lost-worker faults, shared by tests/e2e/test_faults.py and benchmarks/reliability.py.

A job's record is read straight from the stack's Redis (the public view hides which worker runs
it); workers are addressed by the name the stack started them under.
"""

from __future__ import annotations

import os
import signal
import time
from datetime import datetime

import psutil
import redis

from shared.jobs import JobRecord, JobStore
from tests.e2e.conftest import Stack
from tests.e2e.helpers import poll

#: Lease knobs of the fault stacks: a worker silent for 3 s is lost (heartbeat every 1 s).
LEASE_ENV = {"MARSPRINT_WORKER_HEARTBEAT_S": "1", "MARSPRINT_JOB_LEASE_S": "3"}


def store(stack: Stack) -> JobStore:
    """The stack's job store."""
    client = redis.Redis.from_url(stack.redis_url, decode_responses=True)
    return JobStore(client, retention_s=3600, prefix=stack.prefix)


def record(stack: Stack, job_id: str) -> JobRecord:
    """The job's full record (worker, lease, dispatch number included)."""
    rec = store(stack).get(job_id)
    assert rec is not None, job_id
    return rec


def wait_record(stack: Stack, job_id: str, predicate, timeout_s: float = 120, poll_s: float = 0.05) -> JobRecord:
    """Poll the record until ``predicate(record)`` holds; fail with the record after ``timeout_s``."""
    return poll(lambda: record(stack, job_id), predicate, f"job {job_id}", timeout_s, poll_s)


def runner(stack: Stack, rec: JobRecord, names: list[str]) -> str:
    """Which of ``names`` runs the job now (node names are ``<name>@<host>``)."""
    assert rec.worker is not None, rec
    owner = rec.worker.split("@", 1)[0]
    assert owner in names, (owner, names)
    return owner


def pool_children(stack: Stack, name: str) -> list[psutil.Process]:
    """The worker's pool processes."""
    return psutil.Process(stack.procs[name].pid).children()


def kill_main(stack: Stack, name: str) -> float:
    """SIGKILL only the worker's main process (its pool child is left orphaned); return when, epoch s."""
    when = time.time()
    os.kill(stack.procs[name].pid, signal.SIGKILL)
    return when


def resumed_after(rec: JobRecord, since: float) -> float:
    """Seconds from ``since`` (epoch) to the start of the record's current attempt."""
    assert rec.started_at is not None, rec
    return rec.started_at - since


def log_lines(stack: Stack, name: str, needle: str) -> list[str]:
    """Lines of a process's whole log that contain ``needle``."""
    path = stack.root / "logs" / f"{name}.log"
    if not path.exists():
        return []
    return [line for line in path.read_text(errors="replace").splitlines() if needle in line]


def wait_log(stack: Stack, name: str, needle: str, timeout_s: float = 90) -> list[str]:
    """Wait until the log of ``name`` contains ``needle``; return the matching lines."""
    deadline = time.monotonic() + timeout_s
    while not (lines := log_lines(stack, name, needle)):
        if time.monotonic() > deadline:
            raise AssertionError(f"{needle!r} never logged by {name}:\n{stack.log(name)}")
        time.sleep(0.2)
    return lines


def stamp(iso: str) -> float:
    """Epoch seconds of an API timestamp."""
    return datetime.fromisoformat(iso.replace("Z", "+00:00")).timestamp()
