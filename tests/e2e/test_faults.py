"""Lost, paused and slow workers on the real stack (Redis, API and Celery workers as processes).

A worker's main process renews the lease of the job it runs at every heartbeat; a lease that
lapses gets the job requeued by another worker's reaper (services/worker/reaper.py).  Here the
lease is 3 s and the heartbeat 1 s (tests/e2e/failover.py), so a lost worker's job resumes within
seconds; ``make reliability`` measures how many over ten kills.
"""

import os
import signal
import time

import httpx
import psutil
import pytest

from shared.schemas import JobStatus
from tests.e2e.failover import (
    LEASE_ENV,
    kill_main,
    log_lines,
    pool_children,
    record,
    resumed_after,
    runner,
    stamp,
    wait_log,
    wait_record,
)
from tests.e2e.helpers import download_mesh, submit, wait_final

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

#: Kill-to-resume bound the configuration guarantees: a 3 s lease, a reaper every 1 s beat and an
#: idle worker polling its queue resume a job in about 5 s; the rest is room for a busy machine.
RESUME_BOUND_S = 60.0
#: Big enough that several stage boundaries lie ahead when a fault strikes.
BIG = {"width": 640, "height": 480}


@pytest.fixture(scope="module")
def stack_env() -> dict[str, str]:
    return dict(LEASE_ENV)


@pytest.fixture(scope="module")
def stack_redis_args() -> list[str]:
    """Every write on disk before Redis answers it: the broker restart below loses nothing."""
    return ["--appendonly", "yes", "--appendfsync", "always"]


@pytest.fixture
def workerless(bare_stack):
    """The stack with every worker stopped before and after the test."""
    for name in [n for n in bare_stack.procs if n != "api"]:
        bare_stack.kill(name, signal.SIGTERM)
    yield bare_stack
    for name in [n for n in bare_stack.procs if n != "api"]:
        bare_stack.kill(name, signal.SIGKILL)


def two_workers(stack):
    names = ["alpha", "beta"]
    for name in names:
        stack.start_worker(name)
    return names


def running(stack, job_id):
    return wait_record(stack, job_id, lambda r: r.status is JobStatus.running and r.stage is not None)


def big_job_on_two_workers(stack, seed):
    """Two workers and a BIG job, once one of them runs it: (job, its runner, the other worker)."""
    names = two_workers(stack)
    job = submit(stack.base_url, seed=seed, **BIG)
    victim = runner(stack, running(stack, job["id"]), names)
    return job, victim, next(n for n in names if n != victim)


def assert_only_the_winner_published(stack, final):
    # The winner records its artifacts after writing them: a later write came from the loser.
    finished = stamp(final["finished_at"])
    for name in (stack.artifact_dir / final["id"]).iterdir():
        assert name.stat().st_mtime <= finished, (name, name.stat().st_mtime, finished)


def test_worker_main_process_sigkilled_mid_job_resumes_on_another_worker(workerless):
    stack = workerless
    job, victim, rescuer = big_job_on_two_workers(stack, seed=11)
    orphans = pool_children(stack, victim)
    killed_at = kill_main(stack, victim)
    final = wait_final(stack.base_url, job["id"], timeout_s=180)
    assert final["status"] == "succeeded", (final, stack.log(rescuer))
    assert final["attempts"] == 2
    rec = record(stack, job["id"])
    assert rec.worker.startswith(f"{rescuer}@") and rec.dispatch == 2
    assert resumed_after(rec, killed_at) <= RESUME_BOUND_S
    assert download_mesh(stack.base_url, job["id"]).is_watertight
    # The pool child dies with its main process (Celery's prefork sets PR_SET_PDEATHSIG; where
    # that is missing, the child stops at its next stage boundary): it publishes nothing.
    _, alive = psutil.wait_procs(orphans, timeout=60)
    assert not alive, alive
    assert not log_lines(stack, victim, f"job {job['id']}: succeeded")
    assert_only_the_winner_published(stack, final)


def test_paused_worker_comes_back_to_a_superseded_job_and_publishes_nothing(workerless):
    stack = workerless
    job, victim, rescuer = big_job_on_two_workers(stack, seed=12)
    group = stack.procs[victim].pid
    os.killpg(group, signal.SIGSTOP)  # main process and pool child: a partitioned host
    try:
        wait_record(stack, job["id"], lambda r: r.attempts >= 2, timeout_s=120)
    finally:
        os.killpg(group, signal.SIGCONT)
    final = wait_final(stack.base_url, job["id"], timeout_s=180)
    assert final["status"] == "succeeded" and final["attempts"] == 2, final
    assert record(stack, job["id"]).worker.startswith(f"{rescuer}@")
    wait_log(stack, victim, f"job {job['id']}: attempt 1 superseded")
    assert not log_lines(stack, victim, f"job {job['id']}: succeeded")
    assert_only_the_winner_published(stack, final)
    assert download_mesh(stack.base_url, job["id"]).is_watertight
    # The paused worker serves on: its next job runs there or on the other, once.
    assert stack.procs[victim].poll() is None
    assert wait_final(stack.base_url, submit(stack.base_url, seed=13)["id"])["attempts"] == 1


def test_a_job_longer_than_the_visibility_timeout_runs_once(workerless):
    # A 2-hour job against a 1-hour visibility timeout, scaled down: the broker redelivers the
    # message after 5 s while the job runs on.  Its pool child is stopped meanwhile, standing
    # for a native call holding the GIL (no thread of the child runs at all): the lease lives
    # because the main process renews it.
    stack = workerless
    env = {"MARSPRINT_VISIBILITY_TIMEOUT_S": "5", "MARSPRINT_JOB_TIME_LIMIT_S": "600"}
    stack.start_worker("slow", env=env)
    job = submit(stack.base_url, seed=14, **BIG)
    running(stack, job["id"])
    [child] = pool_children(stack, "slow")
    child.suspend()
    try:
        stack.start_worker("idle", env=env)
        # The redelivered message reaches the idle worker, which sees a live lease and drops it.
        wait_log(stack, "idle", f"job {job['id']}: message of dispatch 1 dropped (leased)", timeout_s=150)
        assert record(stack, job["id"]).status is JobStatus.running
    finally:
        child.resume()
    final = wait_final(stack.base_url, job["id"], timeout_s=180)
    assert final["status"] == "succeeded" and final["attempts"] == 1, final
    assert not log_lines(stack, "idle", f"job {job['id']}: attempt")


def test_broker_restart_with_jobs_queued_loses_none(workerless):
    stack = workerless
    assert stack.redis is not None
    stack.start_worker("solo")
    ids = [submit(stack.base_url, seed=30 + i)["id"] for i in range(4)]
    running(stack, ids[0])
    stack.redis.stop(signal.SIGKILL)  # the broker (and store) crashes with three jobs queued
    time.sleep(2.0)
    stack.redis.start()
    ids.append(submit(stack.base_url, seed=35)["id"])
    finals = [wait_final(stack.base_url, i, timeout_s=240) for i in ids]
    assert [f["status"] for f in finals] == ["succeeded"] * len(ids), finals
    # One worker renews before it reaps, so its own running job was never taken for lost.
    assert [f["attempts"] for f in finals] == [1] * len(ids)
    assert stack.procs["solo"].poll() is None


def test_two_workers_share_a_batch_with_none_lost_or_duplicated(workerless):
    stack = workerless
    stack.start_worker("alpha")
    stack.start_worker("beta")
    ready = httpx.get(f"{stack.base_url}/readyz").json()
    assert ready["workers"] == 2
    jobs = [submit(stack.base_url, seed=20 + i) for i in range(6)]
    finals = [wait_final(stack.base_url, j["id"], timeout_s=240) for j in jobs]
    assert [f["status"] for f in finals] == ["succeeded"] * len(jobs)
    # Each job ran exactly once, and both workers took part.
    assert [f["attempts"] for f in finals] == [1] * len(jobs)
    assert len({f["id"] for f in finals}) == len(jobs)
    workers = {
        line.split(" on ")[-1].strip()
        for name in ("alpha", "beta")
        for line in stack.log(name).splitlines()
        if ": attempt 1 on " in line
    }
    assert {w.split("@")[0] for w in workers} == {"alpha", "beta"}
    for f in finals:
        assert {"printable.stl", "metrics.json"} <= {a["name"] for a in f["artifacts"]}
