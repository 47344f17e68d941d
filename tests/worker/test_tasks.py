import json
import time
import uuid
from pathlib import Path

import pytest
import redis
from celery.exceptions import SoftTimeLimitExceeded, TimeLimitExceeded

from services.worker import celery_app, prepare, tasks
from services.worker.pipeline import run
from shared.config import Settings
from shared.errors import CancelledError, NoTextureError, StorageError
from shared.jobs import TASK_NAME, AttemptSuperseded, JobRecord
from shared.schemas import JobKind, JobOptions, JobStatus, RoverSource, TaskInputs, TaskPayload
from shared.storage import LocalArtifactStore


@pytest.fixture
def env(tmp_path, redis_url, jobs):
    settings = Settings(_env_file=None, redis_url=redis_url, artifact_dir=tmp_path / "a", work_dir=tmp_path)
    return settings, jobs, LocalArtifactStore(settings.artifact_dir)


def submit(jobs, store, *, kind=JobKind.upload, calibration=True, stereo=None):
    job_id = str(uuid.uuid4())
    inputs = source = None
    if kind is JobKind.upload:
        inputs = TaskInputs(left="left.png", right="right.png", calibration="calibration.json" if calibration else None)
        store.put_bytes(job_id, "left.png", b"L")
        store.put_bytes(job_id, "right.png", b"R")
        if calibration:
            store.put_bytes(job_id, "calibration.json", b"{}")
    else:
        source = RoverSource(mission="msl", sol=10, sclk="123", camera="navcam")
    options = JobOptions(formats=["stl"], **({"stereo": stereo} if stereo else {}))
    jobs.create(JobRecord(id=job_id, kind=kind, options=options, inputs=inputs, source=source))
    payload = TaskPayload(job_id=uuid.UUID(job_id), kind=kind, options=options, inputs=inputs, source=source)
    return job_id, payload.model_dump(mode="json")


def run_it(env, payload):
    settings, jobs, store = env
    return tasks.run_job(payload, worker="celery@test", settings=settings, jobs=jobs, store=store)


def fake_load_pair(left, right, calibration, settings):
    """Replaces prepare.load_pair: the stored files' paths stand in for the decoded pair."""
    return (left, right, calibration)


class FakePipeline:
    """Replaces run.reconstruct: records its call, reports progress, writes artifacts."""

    def __init__(self, jobs, raise_exc=None, cancel_at=None):
        self.jobs, self.raise_exc, self.cancel_at, self.calls = jobs, raise_exc, cancel_at, []

    def __call__(self, job, ctx):
        left, right, calib = job
        options, out_dir, progress, should_cancel = ctx.options, ctx.out_dir, ctx.progress, ctx.should_cancel
        self.calls.append((Path(left).read_bytes(), Path(right).read_bytes(), calib, options))
        for stage, fraction in [("inputs", 0.0), ("stereo", 0.05), ("completion", 0.5), ("export", 0.85)]:
            if stage == self.cancel_at:
                self.jobs.request_cancel(self.job_id)
            if should_cancel():
                raise CancelledError(f"job cancelled before stage '{stage}'", stage=stage)
            progress(stage, fraction)
            if stage == "completion" and self.raise_exc is not None:
                raise self.raise_exc
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "printable.stl").write_bytes(b"solid x\nendsolid x\n")
        (out_dir / "metrics.json").write_text(json.dumps({"schema_version": 1}))
        (out_dir / "notes.txt").write_text("not an artifact")
        (out_dir / "source").mkdir()
        return {"schema_version": 1}


@pytest.fixture(autouse=True)
def _no_decoding(monkeypatch):
    monkeypatch.setattr(prepare, "load_pair", fake_load_pair)


@pytest.fixture
def fake(env, monkeypatch):
    pipeline = FakePipeline(env[1])
    monkeypatch.setattr(run, "reconstruct", pipeline)
    return pipeline


def test_success_publishes_only_fixed_artifacts(env, fake):
    _, jobs, store = env
    job_id, payload = submit(jobs, store)
    fake.job_id = job_id
    assert run_it(env, payload) == {"job_id": job_id, "status": "succeeded"}
    left, right, calib, options = fake.calls[0]
    assert (left, right) == (b"L", b"R") and calib.name == "calibration.json" and options.formats == ["stl"]
    rec = jobs.get(job_id)
    assert rec.status is JobStatus.succeeded and rec.percent == 100.0 and rec.attempts == 1
    assert rec.stage == "export" and rec.worker == "celery@test" and rec.finished_at is not None
    assert sorted(a.name for a in rec.artifacts) == ["metrics.json", "printable.stl"]
    assert store.read_bytes(job_id, "printable.stl").startswith(b"solid")
    assert sorted(p.name for p in (store.root / job_id).iterdir()) == ["inputs", "metrics.json", "printable.stl"]


def test_without_calibration_the_pipeline_gets_none(env, fake):
    _, jobs, store = env
    job_id, payload = submit(jobs, store, calibration=False)
    fake.job_id = job_id
    run_it(env, payload)
    assert fake.calls[0][2] is None


def test_scratch_directory_is_removed(env, fake):
    settings, jobs, store = env
    job_id, payload = submit(jobs, store)
    fake.job_id = job_id
    run_it(env, payload)
    assert not list(Path(settings.work_dir).glob("marsprint-*"))


def test_cancel_at_a_stage_boundary(env, monkeypatch):
    _, jobs, store = env
    job_id, payload = submit(jobs, store)
    pipeline = FakePipeline(jobs, cancel_at="completion")
    pipeline.job_id = job_id
    monkeypatch.setattr(run, "reconstruct", pipeline)
    assert run_it(env, payload)["status"] == "cancelled"
    rec = jobs.get(job_id)
    assert rec.status is JobStatus.cancelled and rec.error_code == "cancelled" and rec.stage == "stereo"
    assert rec.artifacts == []


def test_cancelled_while_queued_is_skipped(env, fake):
    _, jobs, store = env
    job_id, payload = submit(jobs, store)
    jobs.request_cancel(job_id)
    assert run_it(env, payload)["status"] == "skipped"
    assert fake.calls == [] and jobs.get(job_id).attempts == 0


def test_redelivery_of_a_finished_job_is_skipped(env, fake):
    _, jobs, store = env
    job_id, payload = submit(jobs, store)
    fake.job_id = job_id
    run_it(env, payload)
    assert run_it(env, payload)["status"] == "skipped"
    assert len(fake.calls) == 1 and jobs.get(job_id).attempts == 1


def test_redelivery_of_a_running_job_runs_it_again(env, fake):
    _, jobs, store = env
    job_id, payload = submit(jobs, store)
    fake.job_id = job_id
    jobs.start(job_id, "celery@died")
    assert run_it(env, payload)["status"] == "succeeded"
    assert jobs.get(job_id).attempts == 2


@pytest.mark.parametrize(
    ("exc", "code", "fragment"),
    [
        (NoTextureError("the pair carries too little texture"), "no_texture", "texture"),
        (SoftTimeLimitExceeded(), "job_timeout", "stage completion"),
        (RuntimeError("/secret/path exploded"), "internal_error", "unexpected error in stage completion"),
        (ModuleNotFoundError("No module named 'rovers'", name="rovers"), "worker_component_missing", "rovers"),
    ],
)
def test_failures_end_failed_with_a_code(env, monkeypatch, exc, code, fragment):
    _, jobs, store = env
    job_id, payload = submit(jobs, store)
    pipeline = FakePipeline(jobs, raise_exc=exc)
    pipeline.job_id = job_id
    monkeypatch.setattr(run, "reconstruct", pipeline)
    result = run_it(env, payload)
    assert result == {"job_id": job_id, "status": "failed", "error": code}
    rec = jobs.get(job_id)
    assert rec.status is JobStatus.failed and rec.error_code == code and fragment in rec.error_detail
    assert "/secret" not in rec.error_detail


@pytest.mark.parametrize(
    ("sha256", "code", "fragment"),
    [(None, "raft_weights_missing", "does not exist"), ("0" * 64, "invalid_weights", "SHA-256")],
)
def test_a_learned_job_with_missing_or_bad_weights_fails_with_their_code(env, fake, tmp_path, sha256, code, fragment):
    settings, jobs, store = env
    ckpt = tmp_path / "raft.pth"
    if sha256 is not None:
        ckpt.write_bytes(b"not the expected checkpoint")
    settings = settings.model_copy(update={"raft_weights": str(ckpt), "raft_weights_sha256": sha256})
    job_id, payload = submit(jobs, store, stereo="raft")
    assert run_it((settings, jobs, store), payload) == {"job_id": job_id, "status": "failed", "error": code}
    rec = jobs.get(job_id)
    assert rec.error_code == code and fragment in rec.error_detail and fake.calls == []


def test_a_dem_job_naming_a_learned_matcher_needs_no_weights(env, monkeypatch):
    # A DEM print runs no stereo, so a RAFT method in its options must not ask for a checkpoint.
    from services.worker.pipeline import dem_job

    settings, jobs, store = env
    settings = settings.model_copy(update={"raft_weights": None})
    job_id = str(uuid.uuid4())
    inputs = TaskInputs(dem="dem.tif")
    store.put_bytes(job_id, "dem.tif", b"D")
    options = JobOptions(formats=["stl"], stereo="raft")
    jobs.create(JobRecord(id=job_id, kind=JobKind.dem, options=options, inputs=inputs))
    payload = TaskPayload(job_id=uuid.UUID(job_id), kind=JobKind.dem, options=options, inputs=inputs)
    seen = {}

    def fake_print(dem, ctx, *, source):
        seen.update(dem=dem, ctx=ctx)
        ctx.out_dir.mkdir(parents=True, exist_ok=True)
        (ctx.out_dir / "metrics.json").write_text("{}")
        return {}

    monkeypatch.setattr(prepare, "load_dem", lambda path, *, max_pixels: "decoded dem")
    monkeypatch.setattr(dem_job, "print_dem_job", fake_print)
    assert run_it((settings, jobs, store), payload.model_dump(mode="json"))["status"] == "succeeded"
    assert seen["dem"] == "decoded dem" and seen["ctx"].learned.raft_weights is None


def test_missing_inputs_fail_as_storage_errors(env, fake):
    _, jobs, store = env
    job_id, payload = submit(jobs, store)
    store.delete_job(job_id)
    run_it(env, payload)
    assert jobs.get(job_id).error_code == "artifact_missing"


def test_malformed_payload_fails_the_job(env, fake):
    _, jobs, store = env
    job_id, payload = submit(jobs, store)
    payload["inputs"]["left"] = "../../etc/passwd"
    assert run_it(env, payload)["error"] == "invalid_task_payload"
    assert jobs.get(job_id).status is JobStatus.failed and fake.calls == []


def test_rover_jobs_call_the_rover_entry_point(env, monkeypatch):
    settings, jobs, store = env
    job_id, payload = submit(jobs, store, kind=JobKind.rover)
    seen = {}

    def fake_fetch(source, fetch_settings, out_dir, *, progress, should_cancel):
        seen.update(source=source, settings=fetch_settings, fetch_dir=out_dir)
        return "fetched pair"

    def fake_reconstruct(job, ctx):
        seen.update(job=job, ctx=ctx)
        ctx.out_dir.mkdir(parents=True, exist_ok=True)
        (ctx.out_dir / "metrics.json").write_text("{}")
        return {}

    monkeypatch.setattr(prepare, "fetch_rover_pair", fake_fetch)
    monkeypatch.setattr(run, "reconstruct", fake_reconstruct)
    assert run_it(env, payload)["status"] == "succeeded"
    assert seen["source"] == RoverSource(mission="msl", sol=10, sclk="123", camera="navcam")
    assert seen["settings"] is settings and seen["fetch_dir"].name == "source"
    # The pipeline gets the fetched pair, and the deployment's limits and learned configuration.
    ctx = seen["ctx"]
    assert seen["job"] == "fetched pair" and ctx.max_work_pixels == settings.max_work_pixels
    assert ctx.learned.device == settings.device and ctx.options.formats == ["stl"]
    assert ctx.learned.raft_weights is None  # the job's method (the default) needs no weights


def test_celery_app_is_configured_for_at_least_once_delivery():
    conf = celery_app.app.conf
    assert conf.task_acks_late and conf.task_reject_on_worker_lost and conf.worker_prefetch_multiplier == 1
    assert conf.broker_transport_options["visibility_timeout"] > conf.task_time_limit > conf.task_soft_time_limit
    assert TASK_NAME in celery_app.app.tasks
    assert set(conf.task_queues) == {"cpu", "gpu"}


def test_heartbeat_announces_and_withdraws_a_worker(env):
    _, jobs, _ = env
    beat = celery_app.Heartbeat(jobs, "celery@hb", {"queues": ["cpu"]}, period_s=0.05)
    beat.start()
    assert [w["queues"] for w in jobs.live_workers()] == [["cpu"]]
    beat.stop()
    assert jobs.live_workers() == []


def test_heartbeat_runs_housekeeping_when_due(env):
    _, jobs, _ = env
    calls = []
    beat = celery_app.Heartbeat(
        jobs,
        "celery@hk",
        {"queues": ["cpu"]},
        period_s=10,
        housekeeping=lambda: calls.append(1),
        housekeeping_every_s=60,
    )
    beat.tidy()
    beat.tidy()
    assert calls == [1]
    failing = celery_app.Heartbeat(jobs, "celery@hk2", {}, period_s=10, housekeeping=lambda: 1 / 0)
    failing.tidy()  # logged, not raised


def test_prune_artifacts_removes_expired_job_directories(tmp_path, monkeypatch):
    import os
    import time

    settings = Settings(_env_file=None, artifact_dir=tmp_path, job_retention_s=100)
    monkeypatch.setattr(celery_app, "settings", settings)
    old = str(uuid.uuid4())
    LocalArtifactStore(tmp_path).put_bytes(old, "metrics.json", b"{}")
    os.utime(tmp_path / old, (time.time() - 500, time.time() - 500))
    celery_app.prune_artifacts()
    assert not (tmp_path / old).exists()


def test_hard_time_limit_ends_the_job_failed_timeout(env, monkeypatch):
    settings, jobs, store = env
    job_id, payload = submit(jobs, store)
    jobs.start(job_id, "celery@test")
    # Celery calls on_failure in the worker's main process after killing the pool child.
    monkeypatch.setattr(tasks, "get_settings", lambda: settings.model_copy(update={"redis_prefix": jobs.prefix}))
    tasks.reconstruct.on_failure(TimeLimitExceeded(1830.0), job_id, (payload,), {}, None)
    rec = jobs.get(job_id)
    assert rec.status is JobStatus.failed and rec.error_code == "job_timeout" and "hard time limit" in rec.error_detail


def test_the_final_status_waits_out_a_redis_restart(env, fake, monkeypatch):
    _, jobs, store = env
    job_id, payload = submit(jobs, store)
    fake.job_id = job_id
    finish, calls = jobs.finish, []

    def flaky(*args, **kwargs):
        calls.append(1)
        if len(calls) < 3:
            raise redis.ConnectionError("connection refused")
        return finish(*args, **kwargs)

    monkeypatch.setattr(jobs, "finish", flaky)
    monkeypatch.setattr(tasks.time, "sleep", lambda s: None)
    assert run_it(env, payload)["status"] == "succeeded"
    assert len(calls) == 3 and jobs.get(job_id).status is JobStatus.succeeded


def test_a_full_store_fails_the_job_and_frees_what_it_wrote(env, fake, monkeypatch):
    _, jobs, store = env
    job_id, payload = submit(jobs, store)
    fake.job_id = job_id
    put_file = store.put_file

    def full(job, name, src):
        if name != "printable.stl":
            raise StorageError(f"cannot write {name} for job {job}: No space left on device", name=name)
        return put_file(job, name, src)

    monkeypatch.setattr(store, "put_file", full)
    assert run_it(env, payload) == {"job_id": job_id, "status": "failed", "error": "artifact_store_error"}
    assert "No space left" in jobs.get(job_id).error_detail
    assert not (store.root / job_id).exists()


def test_check_raises_for_a_superseded_attempt_only(env):
    _, jobs, store = env
    job_id, _ = submit(jobs, store)
    first = jobs.claim(job_id, worker="a", holder="A", dispatch=1, lease_s=0.01)
    tasks.check(jobs, job_id, first.attempt)
    time.sleep(0.05)
    jobs.reap()
    second = jobs.claim(job_id, worker="b", holder="B", dispatch=2, lease_s=30)
    with pytest.raises(AttemptSuperseded):
        tasks.check(jobs, job_id, first.attempt)
    tasks.check(jobs, job_id, second.attempt)
