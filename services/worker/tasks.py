"""A job attempt's life cycle: the Celery task claims the job under its lease, runs it, records its status.

Owns the one job task and the calls an attempt makes on its own lease: :func:`claim` (or
:func:`claim_or_start`) when its message arrives and :func:`check` at every stage boundary, so
a superseded attempt raises :class:`shared.jobs.AttemptSuperseded` and publishes nothing (the
main process's lease upkeep, renewing and reaping, is :mod:`services.worker.reaper`).  A thin
adapter (no numerical code here): :func:`run_job` records every outcome as a final status
(``failures.job_failure`` picks status and code); the pipeline (imported lazily, so this module
stays light) owns the work.  A job that is already final when its message arrives (cancelled
while queued, or finished before a redelivery) is skipped.
"""

from __future__ import annotations

import logging
import os
import socket
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

import redis
from celery import Task
from pydantic import ValidationError

from services.worker.celery_app import app
from services.worker.failures import job_failure
from shared.config import Settings, get_settings
from shared.errors import CancelledError, InputError, InvalidTaskPayloadError, StorageError
from shared.jobs import TASK_NAME, AttemptSuperseded, Claim, JobRecord, JobStore, StoredArtifact
from shared.report import MetricsReport
from shared.schemas import ARTIFACT_MEDIA_TYPES, ErrorResponse, JobKind, JobStatus, RoverSource, TaskPayload
from shared.storage import ArtifactStore, store_from_settings

logger = logging.getLogger("marsprint.worker")


#: This worker process's lease identity: made once in the main process (children inherit it by
#: fork), unique per start, so a worker restarted under the same node name (a container's
#: hostname survives a restart) never mistakes its predecessor's leases for its own.
INSTANCE = f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"
#: The worker's main process (Celery imports its task modules there, before the pool forks).
MAIN_PID = os.getpid()

#: How long the final status write keeps retrying while Redis is unreachable (a restart).
FINISH_RETRY_S = 30.0


class JobTask(Task):  # type: ignore[misc]
    """Base of the job task: records the jobs that end outside :func:`run_job`."""

    def on_failure(self, exc: BaseException, task_id: str, args: Any, kwargs: Any, einfo: Any) -> None:
        """Mark the job failed when Celery gave up on it (hard time limit, bookkeeping error).

        Celery calls this in the worker's main process when the hard time limit killed the
        pool child: the message is then acknowledged, so without this the job would stay
        ``running`` until its record expired.  The task id is the job id.
        """
        settings = get_settings()
        error = job_failure(exc, settings=settings, job_id=task_id).error
        try:
            # Fenced by this worker's lease: a superseded attempt's failure is not the job's.
            if JobStore.from_settings(settings).finish(task_id, JobStatus.failed, error=error, lease=INSTANCE):
                logger.error("job %s: failed (%s) outside the task body: %r", task_id, error.code, exc)
        except redis.RedisError as store_exc:
            logger.error("job %s: could not record its failure (%s): %s", task_id, error.code, store_exc)


@app.task(name=TASK_NAME, bind=True, base=JobTask)  # type: ignore[untyped-decorator]
def reconstruct(self: Any, payload: dict[str, Any], dispatch: int = 1) -> dict[str, Any]:
    """Run one job (acks_late, reject_on_worker_lost and time limits come from the app config).

    ``dispatch`` numbers the message: 1 from the API, one more for each requeue after a lost worker.
    """
    return run_job(payload, worker=self.request.hostname or "worker", dispatch=dispatch)


class _JobHooks:
    """Progress and cancel callbacks handed to the pipeline, remembering the last stage."""

    def __init__(self, jobs: JobStore, job_id: str, attempt: int | None = None) -> None:
        self.jobs, self.job_id, self.stage, self.attempt = jobs, job_id, "inputs", attempt

    def progress(self, stage: str, fraction: float) -> None:
        self.stage = stage
        try:
            self.jobs.progress(self.job_id, stage, 100.0 * fraction, attempt=self.attempt)
        except redis.RedisError as exc:
            # Progress is advisory: a Redis hiccup must not fail a job that is computing fine.
            logger.warning("job %s: progress not recorded: %s", self.job_id, exc)

    def should_cancel(self) -> bool:
        if self.attempt is not None:
            check(self.jobs, self.job_id, self.attempt)  # a superseded attempt stops here
        try:
            return self.jobs.cancel_requested(self.job_id)
        except redis.RedisError as exc:
            logger.warning("job %s: cancel flag unreadable: %s", self.job_id, exc)
            return False


def run_job(
    payload: dict[str, Any],
    *,
    worker: str,
    settings: Settings | None = None,
    jobs: JobStore | None = None,
    store: ArtifactStore | None = None,
    dispatch: int | None = None,
) -> dict[str, Any]:
    """Run the job a task payload describes and leave its record in a final state.

    Parameters
    ----------
    payload : dict
        ``TaskPayload.model_dump(mode="json")`` as sent by the API.
    worker : str
        Name recorded on the job (Celery node name).
    settings, jobs, store : optional
        Injected in tests; built from the process settings otherwise.
    dispatch : int, optional
        The message's dispatch number: the job is claimed under a lease (:func:`claim_or_start`).
        None claims it without one (direct calls in tests).

    Returns
    -------
    dict
        ``{"job_id", "status"}`` plus ``"error"`` on failure (the Celery task's return value).
    """
    settings = settings or get_settings()
    jobs = jobs or JobStore.from_settings(settings)
    store = store or store_from_settings(settings)
    try:
        task = TaskPayload.model_validate(payload)
    except ValidationError as exc:
        job_id = str(payload.get("job_id")) if isinstance(payload, dict) else "?"
        logger.error("job %s: malformed task payload: %s", job_id, exc)
        bad = job_failure(InvalidTaskPayloadError("malformed task payload"), settings=settings).error
        jobs.finish(job_id, JobStatus.failed, error=bad)
        return {"job_id": job_id, "status": JobStatus.failed.value, "error": bad.code}
    job_id = str(task.job_id)
    if task.multi_pair:
        from services.worker import pair_tasks

        return pair_tasks.plan_job(
            task, worker=worker, dispatch=dispatch, settings=settings, jobs=jobs, store=store, celery=app
        )
    record, attempt = claim_or_start(jobs, job_id, worker=worker, dispatch=dispatch, lease_s=settings.job_lease_s)
    if record is None:
        logger.info("job %s is final, unknown or held by a live worker; message skipped", job_id)
        return {"job_id": job_id, "status": "skipped"}
    logger.info("job %s: attempt %d on %s", job_id, record.attempts, worker)
    hooks = _JobHooks(jobs, job_id, attempt)
    status, error, artifacts = JobStatus.succeeded, None, None
    with tempfile.TemporaryDirectory(prefix=f"marsprint-{job_id}-", dir=settings.work_dir) as tmp:
        try:
            if hooks.should_cancel():
                raise CancelledError("job cancelled before it started", stage="queued")
            out_dir = Path(tmp) / "out"
            _run_pipeline(task, Path(tmp), out_dir, settings, store, hooks)
            artifacts = _publish(store, job_id, out_dir, hooks)
        except AttemptSuperseded:
            logger.warning("job %s: attempt %d superseded by a later one; stopped, nothing published", job_id, attempt)
            return {"job_id": job_id, "status": "superseded"}
        except Exception as exc:  # every outcome, time limits included, is mapped in failures.py
            failure = job_failure(exc, settings=settings, stage=hooks.stage, job_id=job_id)
            status, error = failure.status, failure.error
            if failure.discard_outputs:
                _discard(store, job_id)
    _finish_durably(jobs, job_id, status, error, artifacts, attempt)
    logger.info("job %s: %s%s", job_id, status.value, f" ({error.code})" if error else "")
    result = {"job_id": job_id, "status": status.value}
    return result if error is None else {**result, "error": error.code}


def _finish_durably(
    jobs: JobStore,
    job_id: str,
    status: JobStatus,
    error: ErrorResponse | None,
    artifacts: list[StoredArtifact] | None,
    attempt: int | None = None,
) -> None:
    # The result of minutes of work must survive a Redis restart: retry for a while; if Redis
    # stays away the error propagates, the message stays unacknowledged and is redelivered.
    delay, deadline = 0.25, time.monotonic() + FINISH_RETRY_S
    while True:
        try:
            jobs.finish(job_id, status, error=error, artifacts=artifacts, attempt=attempt)
            return
        except redis.RedisError as exc:
            if time.monotonic() + delay > deadline:
                raise
            logger.warning("job %s: final status not recorded yet (%s); retrying in %.2f s", job_id, exc, delay)
            time.sleep(delay)
            delay = min(2 * delay, 4.0)


def _discard(store: ArtifactStore, job_id: str) -> None:
    try:
        store.delete_job(job_id)
    except StorageError as exc:
        logger.warning("job %s: could not remove its partial artifacts: %s", job_id, exc.detail)


def _run_pipeline(
    task: TaskPayload, tmp: Path, out_dir: Path, settings: Settings, store: ArtifactStore, hooks: _JobHooks
) -> MetricsReport:
    from services.worker import prepare
    from services.worker.pipeline import run

    # A DEM print runs no stereo: its options' matcher needs no weights.
    learned = prepare.learned_config(settings) if task.kind is JobKind.dem else None
    ctx = prepare.run_context(
        settings, task.options, out_dir, progress=hooks.progress, should_cancel=hooks.should_cancel, learned=learned
    )
    if task.kind is JobKind.rover and isinstance(task.source, RoverSource):
        job = prepare.fetch_rover_pair(
            task.source, settings, out_dir / "source", progress=hooks.progress, should_cancel=hooks.should_cancel
        )
        return run.reconstruct(job, ctx)
    inputs = task.inputs
    if inputs is None:
        raise InputError("upload job without stored inputs")
    job_id = str(task.job_id)
    hooks.progress("inputs", 0.0)
    if task.kind is JobKind.dem and inputs.dem is not None:
        from services.worker.pipeline import dem_job

        dem = prepare.load_dem(store.fetch(job_id, inputs.dem, tmp / inputs.dem), max_pixels=settings.max_image_pixels)
        return dem_job.print_dem_job(dem, ctx, source={"kind": "dem upload"})
    if inputs.left is None or inputs.right is None:
        raise InputError("upload job without a stored pair")
    left = store.fetch(job_id, inputs.left, tmp / inputs.left)
    right = store.fetch(job_id, inputs.right, tmp / inputs.right)
    if inputs.left_model is not None and inputs.right_model is not None:
        # A raw pair with its camera models: rectified first, as a rover pair is.
        lm = store.fetch(job_id, inputs.left_model, tmp / inputs.left_model)
        rm = store.fetch(job_id, inputs.right_model, tmp / inputs.right_model)
        return run.reconstruct(prepare.load_raw_pair(left, right, lm, rm, settings), ctx)
    calib = None
    if inputs.calibration is not None:
        calib = store.fetch(job_id, inputs.calibration, tmp / inputs.calibration)
    return run.reconstruct(prepare.load_pair(left, right, calib, settings), ctx)


def _publish(store: ArtifactStore, job_id: str, out_dir: Path, hooks: _JobHooks) -> list[StoredArtifact]:
    # Only names from the fixed list leave the scratch directory; each write is preceded by the
    # ownership check, so a superseded attempt stops before overwriting the winner's files.
    published = []
    for name in ARTIFACT_MEDIA_TYPES:
        path = out_dir / name
        if hooks.attempt is not None:
            check(hooks.jobs, job_id, hooks.attempt)
        if path.is_file():
            published.append(StoredArtifact(name=name, size_bytes=store.put_file(job_id, name, path)))
    return published


def claim(jobs: JobStore, job_id: str, *, worker: str, dispatch: int, lease_s: float) -> Claim:
    """Claim a delivered job for this worker, or say why its message is dropped (see JobStore.claim)."""
    result = jobs.claim(job_id, worker=worker, holder=INSTANCE, dispatch=dispatch, lease_s=lease_s)
    if result.outcome != "claimed":
        logger.info("job %s: message of dispatch %d dropped (%s)", job_id, dispatch, result.outcome)
    return result


def claim_or_start(
    jobs: JobStore, job_id: str, *, worker: str, dispatch: int | None, lease_s: float
) -> tuple[JobRecord | None, int | None]:
    """Take a delivered job: under a lease when the message is numbered, else without one.

    Returns the job record (None: the message is to be skipped, the job being final, unknown
    or held by a live worker) and the attempt that fences this worker's writes (None without a
    lease: direct calls in tests).
    """
    if dispatch is None:
        return jobs.start(job_id, worker), None
    record = claim(jobs, job_id, worker=worker, dispatch=dispatch, lease_s=lease_s).record
    return record, None if record is None else record.attempts


def orphaned() -> bool:
    """Return True in a pool child whose main process died (nobody renews its lease or acks its message)."""
    return os.getpid() != MAIN_PID and os.getppid() != MAIN_PID


def check(jobs: JobStore, job_id: str, attempt: int) -> None:
    """Raise :class:`AttemptSuperseded` when this attempt must stop (called at every stage boundary).

    It must when another attempt owns the job now, and when this is a pool child orphaned by the
    death of its main process: its lease is about to lapse and the job to run elsewhere, so going
    on would only burn a core.  A Redis error is not taken for a loss: the attempt goes on, and
    its final status is fenced anyway.
    """
    if orphaned():
        logger.warning("job %s: the worker's main process is gone; attempt %d stops", job_id, attempt)
        raise AttemptSuperseded(job_id, attempt)
    try:
        lost = jobs.superseded(job_id, attempt)
    except redis.RedisError as exc:
        logger.warning("job %s: ownership unreadable: %s", job_id, exc)
        return
    if lost:
        raise AttemptSuperseded(job_id, attempt)
