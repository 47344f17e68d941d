import time
import uuid

import pytest
import redis

from shared.config import CPU_QUEUE, GPU_QUEUE, Settings, celery_config
from shared.jobs import JobRecord, JobStore, StoredArtifact, queue_for
from shared.schemas import ErrorResponse, JobKind, JobOptions, JobStatus, TaskInputs


def new_record(**kw):
    base = {
        "id": str(uuid.uuid4()),
        "kind": JobKind.upload,
        "inputs": TaskInputs(left="left.png", right="right.png"),
        "options": JobOptions(formats=["stl"]),
    }
    return JobRecord(**{**base, **kw})


def test_record_round_trips_through_a_hash():
    rec = new_record(cancel_requested=True, artifacts=[StoredArtifact(name="printable.stl", size_bytes=10)])
    assert JobRecord.from_hash(rec.to_hash()) == rec


def test_record_keeps_which_options_the_user_set():
    # A requeued job must still tell an unset depth_max_m (camera models: the tolerance cut) from a set one.
    back = JobRecord.from_hash(new_record().to_hash())
    assert back.options.model_fields_set == {"formats"} and back.options.stated_depth_max_m() is None
    stated = JobRecord.from_hash(new_record(options=JobOptions(depth_max_m=10.0)).to_hash())
    assert stated.options.stated_depth_max_m() == 10.0


def test_create_then_get(jobs):
    rec = new_record()
    jobs.create(rec)
    got = jobs.get(rec.id)
    assert got is not None and got.status is JobStatus.queued and got.options == rec.options
    assert jobs.get(str(uuid.uuid4())) is None


def test_record_expires_after_retention(jobs):
    rec = new_record()
    jobs.create(rec)
    ttl = jobs.redis.ttl(f"{jobs.prefix}:job:{rec.id}")
    assert 0 < ttl <= jobs.retention_s


def test_start_counts_attempts_and_allows_redelivery(jobs):
    rec = new_record()
    jobs.create(rec)
    first = jobs.start(rec.id, "w1")
    assert first is not None and first.status is JobStatus.running and first.attempts == 1
    # A redelivered message (its worker died) starts the running job again.
    second = jobs.start(rec.id, "w2")
    assert second is not None and second.attempts == 2 and second.worker == "w2"


def test_final_state_is_never_left(jobs):
    rec = new_record()
    jobs.create(rec)
    jobs.start(rec.id, "w")
    assert jobs.finish(rec.id, JobStatus.succeeded, artifacts=[StoredArtifact(name="metrics.json", size_bytes=3)])
    assert not jobs.finish(rec.id, JobStatus.failed, error=ErrorResponse(code="x", detail="y"))
    assert jobs.start(rec.id, "w") is None
    assert not jobs.progress(rec.id, "stereo", 10)
    after = jobs.request_cancel(rec.id)
    assert after is not None and after.status is JobStatus.succeeded and after.percent == 100.0
    assert [a.name for a in after.artifacts] == ["metrics.json"]


def test_finish_refuses_a_non_final_status(jobs):
    with pytest.raises(ValueError, match="not a final status"):
        jobs.finish(str(uuid.uuid4()), JobStatus.running)


def test_progress_only_while_running(jobs):
    rec = new_record()
    jobs.create(rec)
    assert not jobs.progress(rec.id, "stereo", 5)
    jobs.start(rec.id, "w")
    assert jobs.progress(rec.id, "stereo", 5.0)
    got = jobs.get(rec.id)
    assert got.stage == "stereo" and got.percent == 5.0


def test_cancel_queued_job_is_immediate(jobs):
    rec = new_record()
    jobs.create(rec)
    after = jobs.request_cancel(rec.id)
    assert after.status is JobStatus.cancelled and after.error_code == "cancelled"
    # The worker that later receives the message skips it.
    assert jobs.start(rec.id, "w") is None


def test_cancel_running_job_sets_the_flag(jobs):
    rec = new_record()
    jobs.create(rec)
    jobs.start(rec.id, "w")
    assert not jobs.cancel_requested(rec.id)
    after = jobs.request_cancel(rec.id)
    assert after.status is JobStatus.running and after.cancel_requested
    assert jobs.cancel_requested(rec.id)
    assert jobs.finish(rec.id, JobStatus.cancelled, error=ErrorResponse(code="cancelled", detail="stopped"))


def test_cancel_unknown_job_returns_none(jobs):
    assert jobs.request_cancel(str(uuid.uuid4())) is None


def test_page_is_newest_first_with_totals(jobs):
    now = time.time()
    records = [new_record(created_at=now - 10 + i) for i in range(5)]
    for rec in records:
        jobs.create(rec)
    page, total = jobs.page(offset=0, limit=2)
    assert total == 5
    assert [r.id for r in page] == [records[4].id, records[3].id]
    page, _ = jobs.page(offset=4, limit=2)
    assert [r.id for r in page] == [records[0].id]


def test_page_filters_by_owner(jobs):
    mine, theirs = new_record(owner="alice"), new_record(owner="bob")
    jobs.create(mine)
    jobs.create(theirs)
    page, total = jobs.page(owner="alice")
    assert total == 1 and page[0].id == mine.id
    assert jobs.page()[1] == 2


def test_index_drops_jobs_older_than_retention(jobs):
    old = new_record(created_at=time.time() - jobs.retention_s - 5)
    jobs.create(old)
    jobs.create(new_record())
    page, total = jobs.page()
    assert total == 1 and old.id not in {r.id for r in page}


def test_heartbeats_expire(jobs):
    jobs.heartbeat("w1", {"queues": ["cpu"]}, ttl_s=0.3)
    jobs.heartbeat("w2", {"queues": ["gpu"]}, ttl_s=30)
    assert sorted(w["queues"][0] for w in jobs.live_workers()) == ["cpu", "gpu"]
    time.sleep(0.45)
    assert [w["queues"] for w in jobs.live_workers()] == [["gpu"]]
    jobs.forget_worker("w2")
    assert jobs.live_workers() == []


def test_ping_reports_a_dead_server():
    client = redis.Redis(host="127.0.0.1", port=1, socket_connect_timeout=0.2)
    assert not JobStore(client, retention_s=10).ping()


def test_public_view_links_and_artifacts():
    rec = new_record(
        status=JobStatus.succeeded,
        percent=100.0,
        artifacts=[StoredArtifact(name="printable.stl", size_bytes=7)],
        error_code=None,
    )
    pub = rec.to_public()
    base = f"/v1/jobs/{rec.id}"
    assert pub.links.self_ == base and pub.links.events == f"{base}/events"
    assert pub.artifacts[0].href == f"{base}/artifacts/printable.stl"
    assert pub.artifacts[0].media_type == "model/stl"
    assert pub.created_at.tzinfo is not None
    dumped = pub.model_dump(mode="json", by_alias=True)
    assert dumped["links"]["self"] == base


@pytest.mark.parametrize(
    ("stereo", "live", "fallback", "expected"),
    [
        ("sgbm", {GPU_QUEUE}, True, CPU_QUEUE),
        ("raft", {GPU_QUEUE, CPU_QUEUE}, True, GPU_QUEUE),
        ("raft-realtime", {CPU_QUEUE}, True, CPU_QUEUE),
        ("psmnet", {CPU_QUEUE}, False, GPU_QUEUE),
        ("sgbm-refined", set(), False, CPU_QUEUE),
    ],
)
def test_queue_for_routes_learned_matchers_to_gpu(stereo, live, fallback, expected):
    assert queue_for(JobOptions(stereo=stereo), live, gpu_fallback_to_cpu=fallback) == expected


def test_celery_config_gives_at_least_once_delivery():
    settings = Settings(_env_file=None, job_time_limit_s=100, job_kill_grace_s=10, visibility_timeout_s=200)
    conf = celery_config(settings)
    assert conf["task_acks_late"] and conf["task_reject_on_worker_lost"]
    assert conf["task_soft_time_limit"] == 100 and conf["task_time_limit"] == 110
    assert conf["broker_transport_options"]["visibility_timeout"] > conf["task_time_limit"]
    assert conf["worker_prefetch_multiplier"] == 1
    assert set(conf["task_queues"]) == {CPU_QUEUE, GPU_QUEUE}


def test_settings_keep_the_lease_above_two_beats_and_below_the_visibility_timeout():
    with pytest.raises(ValueError, match="job_lease_s"):
        Settings(_env_file=None, worker_heartbeat_s=5, job_lease_s=9)
    with pytest.raises(ValueError, match="visibility_timeout_s"):
        Settings(_env_file=None, worker_heartbeat_s=1, job_lease_s=10, visibility_timeout_s=10)
    # A job may now outlast the visibility timeout: a redelivery while its lease lives is dropped.
    Settings(_env_file=None, job_time_limit_s=7200, worker_heartbeat_s=1, job_lease_s=3, visibility_timeout_s=6)


def claim(jobs, job_id, holder="A", dispatch=1, lease_s=30.0):
    return jobs.claim(job_id, worker=f"w-{holder}", holder=holder, dispatch=dispatch, lease_s=lease_s)


def test_claim_takes_a_queued_job_under_a_lease(jobs):
    rec = new_record()
    jobs.create(rec)
    got = claim(jobs, rec.id)
    assert got.outcome == "claimed" and got.attempt == 1
    assert got.record.status is JobStatus.running and got.record.lease == "A" and got.record.dispatch == 1
    expiry = jobs.lease_expiry(rec.id)
    assert expiry is not None and 25 < expiry - jobs.redis_now() <= 30


def test_a_redelivery_while_the_lease_lives_is_dropped(jobs):
    # The broker's redelivery of a job longer than the visibility timeout, its worker alive.
    rec = new_record()
    jobs.create(rec)
    claim(jobs, rec.id, "A")
    assert claim(jobs, rec.id, "B").outcome == "leased"
    assert jobs.get(rec.id).attempts == 1 and jobs.get(rec.id).lease == "A"


def test_claim_drops_final_unknown_and_stale_messages(jobs):
    rec = new_record()
    jobs.create(rec)
    assert claim(jobs, str(uuid.uuid4())).outcome == "unknown"
    claim(jobs, rec.id, "A", lease_s=0.01)
    time.sleep(0.05)
    assert jobs.reap() == [(rec.id, 2)]
    # The first message, redelivered late, is older than the record's dispatch.
    assert claim(jobs, rec.id, "B", dispatch=1).outcome == "stale"
    won = claim(jobs, rec.id, "B", dispatch=2)
    assert won.outcome == "claimed" and won.attempt == 2
    assert jobs.finish(rec.id, JobStatus.succeeded, attempt=2)
    assert claim(jobs, rec.id, "C", dispatch=2).outcome == "final"


def test_reap_requeues_only_lapsed_leases_and_exactly_once(jobs):
    lapsed, live = new_record(), new_record()
    for rec in (lapsed, live):
        jobs.create(rec)
    claim(jobs, lapsed.id, "A", lease_s=0.01)
    claim(jobs, live.id, "B", lease_s=30)
    jobs.progress(lapsed.id, "stereo", 40.0, attempt=1)
    time.sleep(0.05)
    assert jobs.reap() == [(lapsed.id, 2)]
    assert jobs.reap() == []  # a second reaper finds nothing
    after = jobs.get(lapsed.id)
    assert after.status is JobStatus.queued and after.dispatch == 2 and after.lease is None
    assert after.attempts == 1 and after.stage is None and after.percent == 0.0
    assert jobs.get(live.id).status is JobStatus.running
    # The requeued job waits in the outbox until its message is confirmed sent.
    assert [(r.id, d) for r, d in jobs.undispatched(0.0)] == [(lapsed.id, 2)]
    jobs.dispatched(lapsed.id)
    assert jobs.undispatched(0.0) == []


def test_renew_keeps_only_the_holders_lease(jobs):
    rec = new_record()
    jobs.create(rec)
    claim(jobs, rec.id, "A", lease_s=0.5)
    assert jobs.renew(rec.id, "A", 30.0)
    assert not jobs.renew(rec.id, "B", 30.0)
    time.sleep(0.6)
    assert jobs.reap() == []  # renewed: not lapsed
    jobs.finish(rec.id, JobStatus.succeeded, attempt=1)
    assert not jobs.renew(rec.id, "A", 30.0)


def test_a_superseded_attempt_changes_nothing(jobs):
    rec = new_record()
    jobs.create(rec)
    claim(jobs, rec.id, "A", lease_s=0.01)
    time.sleep(0.05)
    jobs.reap()
    assert jobs.superseded(rec.id, 1)  # requeued: attempt 1 must stop
    claim(jobs, rec.id, "B", dispatch=2)
    assert jobs.superseded(rec.id, 1) and not jobs.superseded(rec.id, 2)
    assert not jobs.progress(rec.id, "export", 90.0, attempt=1)
    stale = [StoredArtifact(name="printable.stl", size_bytes=1)]
    assert not jobs.finish(rec.id, JobStatus.succeeded, artifacts=stale, attempt=1)
    assert not jobs.finish(rec.id, JobStatus.failed, error=ErrorResponse(code="job_timeout", detail="x"), lease="A")
    assert jobs.get(rec.id).status is JobStatus.running
    assert jobs.finish(rec.id, JobStatus.succeeded, artifacts=[], attempt=2)
    final = jobs.get(rec.id)
    assert final.status is JobStatus.succeeded and final.attempts == 2 and final.artifacts == []


def test_admit_counts_each_owners_unfinished_jobs(jobs):
    first, second = new_record(owner="k1"), new_record(owner="k1")
    for rec in (first, second):
        assert jobs.admit("k1", rec.id, quota=2) == (True, 0)
        jobs.create(rec)
    assert jobs.admit("k1", str(uuid.uuid4()), quota=2) == (False, 2)
    assert jobs.admit("k2", str(uuid.uuid4()), quota=2) == (True, 0)  # another key has its own quota
    jobs.start(first.id, "w")
    jobs.finish(first.id, JobStatus.succeeded)
    third = str(uuid.uuid4())
    assert jobs.admit("k1", third, quota=2) == (True, 0)  # a final job no longer counts
    # An admitted id whose record is not written yet still counts (the API is storing its inputs).
    assert jobs.admit("k1", str(uuid.uuid4()), quota=2) == (False, 2)
