"""The lease keeper of a worker's heartbeat thread, against a private Redis."""

import time
import uuid

from services.worker import reaper
from shared.jobs import JobRecord
from shared.schemas import JobKind, JobOptions, JobStatus, TaskInputs, TaskPayload


def new_job(jobs):
    rec = JobRecord(
        id=str(uuid.uuid4()),
        kind=JobKind.upload,
        inputs=TaskInputs(left="left.png", right="right.png"),
        options=JobOptions(formats=["stl"]),
        queue="cpu",
    )
    jobs.create(rec)
    return rec


class Outbox:
    def __init__(self, fail=False):
        self.sent, self.fail = [], fail

    def __call__(self, payload, queue, job_id, dispatch):
        if self.fail:
            raise ConnectionError("broker away")
        self.sent.append((payload, queue, job_id, dispatch))


def keeper(jobs, holder, active=(), send=None, lease_s=0.3, period_s=0.1):
    return reaper.LeaseKeeper(jobs, holder, lease_s, period_s, send or Outbox(), active=lambda: list(active))


def test_a_live_workers_lease_is_renewed_and_a_dead_ones_job_resent(jobs):
    alive, dead = new_job(jobs), new_job(jobs)
    jobs.claim(alive.id, worker="a", holder="A", dispatch=1, lease_s=0.3)
    jobs.claim(dead.id, worker="b", holder="B", dispatch=1, lease_s=0.3)
    outbox = Outbox()
    a = keeper(jobs, "A", active=[alive.id], send=outbox)
    deadline = time.monotonic() + 5
    while not outbox.sent and time.monotonic() < deadline:
        a.tick()
        time.sleep(0.1)
    [(payload, queue, job_id, dispatch)] = outbox.sent
    assert (job_id, dispatch, queue) == (dead.id, 2, "cpu")
    TaskPayload.model_validate(payload)  # what the API would have sent
    assert jobs.get(alive.id).status is JobStatus.running and jobs.get(alive.id).lease == "A"
    assert jobs.get(dead.id).status is JobStatus.queued and jobs.undispatched(0.0) == []


def test_no_reaping_before_a_full_lease_of_reaching_redis(jobs):
    rec = new_job(jobs)
    jobs.claim(rec.id, worker="b", holder="B", dispatch=1, lease_s=0.01)
    time.sleep(0.05)
    outbox = Outbox()
    fresh = keeper(jobs, "A", send=outbox, lease_s=30.0)
    assert fresh.tick() == [] and outbox.sent == []
    assert jobs.get(rec.id).status is JobStatus.running


def test_an_unsent_requeue_is_sent_by_a_later_beat(jobs):
    rec = new_job(jobs)
    jobs.claim(rec.id, worker="b", holder="B", dispatch=1, lease_s=0.01)
    broken = keeper(jobs, "A", send=Outbox(fail=True), lease_s=0.2, period_s=0.05)
    deadline = time.monotonic() + 5
    while not broken.tick() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert jobs.get(rec.id).status is JobStatus.queued
    outbox = Outbox()
    other = keeper(jobs, "C", send=outbox, lease_s=0.2, period_s=0.05)
    deadline = time.monotonic() + 5
    while not outbox.sent and time.monotonic() < deadline:
        other.tick()
        time.sleep(0.05)
    assert [(job_id, dispatch) for _, _, job_id, dispatch in outbox.sent] == [(rec.id, 2)]
