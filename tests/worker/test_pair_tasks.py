"""The pair records and their leases on the worker side, against a private Redis (no Celery worker).

The chord itself runs on real workers in tests/e2e/test_pairs.py; here: a lapsed pair is
requeued and re-sent into its chord, stale and superseded messages are dropped uncounted, and
the code a job fails with when every pair failed.
"""

from __future__ import annotations

import time
import uuid

import pytest
from celery.exceptions import Ignore

from services.worker import pair_tasks, reaper
from shared.config import Settings
from shared.errors import AllPairsFailedError, NoTextureError
from shared.jobs import JobRecord, JobStore
from shared.pairs import PairStore, pair_store
from shared.schemas import ErrorResponse, JobKind, JobOptions, JobStatus, PairTaskPayload, RoverPairsSource
from shared.storage import LocalArtifactStore


def planned_job(jobs: JobStore, n: int = 2) -> tuple[str, PairStore, list[PairTaskPayload]]:
    job_id = str(uuid.uuid4())
    source = RoverPairsSource(mission="m2020", sol=395, sclks=[str(702014201 + 90 * k) for k in range(n)])
    jobs.create(JobRecord(id=job_id, kind=JobKind.rover, source=source, pair_count=n, queue="cpu"))
    payloads = [
        PairTaskPayload(job_id=uuid.UUID(job_id), index=k, options=JobOptions(), source=source.pair(c))
        for k, c in enumerate(source.sclks or [])
    ]
    pairs = pair_store(jobs)
    pairs.plan(job_id, payloads)
    return job_id, pairs, payloads


def test_a_lapsed_pair_is_requeued_and_resent_into_its_chord(jobs):
    job_id, pairs, _ = planned_job(jobs)
    outcome, attempt = pairs.claim(job_id, 1, worker="dead@h", holder="dead", dispatch=1, lease_s=0.05)
    assert (outcome, attempt) == ("claimed", 1)
    chord = {"chord": {"task": "marsprint.fuse"}, "group_id": "g-1", "group_index": 1}
    pairs.remember_chord(job_id, 1, chord)
    resent = []
    keeper = reaper.LeaseKeeper(
        jobs, "alive", 0.05, 0.05, send=lambda *a: None, active=lambda: [], send_pair=lambda s, q: resent.append((s, q))
    )
    keeper.tick()  # the first beat only starts the reachability clock
    time.sleep(0.1)
    keeper.tick()
    ((state, queue),) = resent
    assert queue == "cpu" and state.payload.index == 1 and state.dispatch == 2 and state.chord == chord
    assert pairs.states(job_id)[1].progress.status is JobStatus.queued
    # The lost attempt can no longer record anything, nor can its late redelivery claim the pair.
    assert not pairs.finish(job_id, 1, JobStatus.succeeded, attempt=attempt)
    assert pairs.claim(job_id, 1, worker="w", holder="h", dispatch=1, lease_s=5)[0] == "stale"
    assert pairs.claim(job_id, 1, worker="w", holder="h", dispatch=2, lease_s=5) == ("claimed", 2)
    keeper.tick()
    assert len(resent) == 1  # confirmed sent: never sent twice


def test_a_live_workers_pair_lease_is_renewed_not_reaped(jobs):
    job_id, pairs, _ = planned_job(jobs)
    pairs.claim(job_id, 0, worker="w@h", holder="me", dispatch=1, lease_s=0.2)
    resent = []
    keeper = reaper.LeaseKeeper(
        jobs, "me", 0.2, 0.05, send=lambda *a: None, active=lambda: [PairStore.member(job_id, 0)],
        send_pair=lambda s, q: resent.append(s),
    )  # fmt: skip
    for _ in range(6):
        keeper.tick()
        time.sleep(0.08)
    assert resent == [] and pairs.states(job_id)[0].progress.status is JobStatus.running


def test_messages_that_must_not_count_in_the_chord_are_ignored(jobs, tmp_path):
    job_id, pairs, payloads = planned_job(jobs)
    settings = Settings(_env_file=None, job_lease_s=30, worker_heartbeat_s=5)
    store = LocalArtifactStore(tmp_path)
    pairs.claim(job_id, 0, worker="w@h", holder="other", dispatch=1, lease_s=30)
    message = payloads[0].model_dump(mode="json")
    with pytest.raises(Ignore):  # a live worker holds the pair: a duplicate delivery
        pair_tasks.run_pair(message, worker="me", dispatch=1, settings=settings, jobs=jobs, store=store)
    pairs.finish(job_id, 0, JobStatus.succeeded, attempt=1)
    with pytest.raises(Ignore):  # already final: counted once already
        pair_tasks.run_pair(message, worker="me", dispatch=1, settings=settings, jobs=jobs, store=store)


def test_a_cancelled_job_ends_its_queued_pairs_cancelled_and_counted(jobs, tmp_path):
    job_id, pairs, payloads = planned_job(jobs)
    jobs.request_cancel(job_id)  # still queued: cancelled at once
    settings = Settings(_env_file=None)
    out = pair_tasks.run_pair(
        payloads[1].model_dump(mode="json"), worker="me", dispatch=1, settings=settings, jobs=jobs,
        store=LocalArtifactStore(tmp_path),
    )  # fmt: skip
    assert out["status"] == "cancelled" and pairs.states(job_id)[1].progress.error.code == "cancelled"


def test_the_code_a_job_fails_with_when_every_pair_failed(jobs):
    job_id, pairs, _ = planned_job(jobs, 3)
    for k in range(3):
        _, attempt = pairs.claim(job_id, k, worker="w", holder="h", dispatch=1, lease_s=30)
        error = ErrorResponse(code=NoTextureError.code, detail=f"flat {k}")
        pairs.finish(job_id, k, JobStatus.failed, error=error, attempt=attempt)
    same = pair_tasks._all_failed(pairs.states(job_id))
    assert isinstance(same, NoTextureError) and "every pair failed" in same.detail and "flat 2" in same.detail
    _, attempt = pairs.claim(job_id, 0, worker="w", holder="h", dispatch=1, lease_s=30)
    mixed = pairs.states(job_id)
    mixed[0] = type(mixed[0])(
        progress=mixed[0].progress.model_copy(update={"error": ErrorResponse(code="invalid_image", detail="x")}),
        payload=mixed[0].payload, dispatch=1, chord=None,
    )  # fmt: skip
    assert isinstance(pair_tasks._all_failed(mixed), AllPairsFailedError)
