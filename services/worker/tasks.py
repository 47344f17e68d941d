"""The one Celery task: validate the payload, run the pipeline, publish artifacts, record status.

A thin adapter (no numerical code here): :func:`run_job` owns the job record's life cycle and
maps every outcome to a final status with a stable error code; the pipeline (imported lazily,
so this module stays light) owns the work.  A job that is already final when its message
arrives (cancelled while queued, or finished before a redelivery) is skipped.
"""

from __future__ import annotations

import logging
import tempfile
import time
from pathlib import Path
from typing import Any

import redis
from celery import Task
from celery.exceptions import SoftTimeLimitExceeded, TimeLimitExceeded
from pydantic import ValidationError

from services.worker.celery_app import app
from shared.config import Settings, get_settings
from shared.errors import CancelledError, InputError, PipelineError, StorageError
from shared.jobs import TASK_NAME, JobStore, StoredArtifact
from shared.report import MetricsReport
from shared.schemas import ARTIFACT_MEDIA_TYPES, JobError, JobKind, JobStatus, TaskPayload
from shared.storage import ArtifactStore, store_from_settings

logger = logging.getLogger("marsprint.worker")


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
        if isinstance(exc, TimeLimitExceeded):
            error = JobError(
                code="timeout",
                detail=f"job killed at its hard time limit ({settings.job_time_limit_s + settings.job_kill_grace_s} s)",
            )
        else:
            error = JobError(code="internal_error", detail="the worker could not complete the job")
        try:
            if JobStore.from_settings(settings).finish(task_id, JobStatus.failed, error=error):
                logger.error("job %s: failed (%s) outside the task body: %r", task_id, error.code, exc)
        except redis.RedisError as store_exc:
            logger.error("job %s: could not record its failure (%s): %s", task_id, error.code, store_exc)


@app.task(name=TASK_NAME, bind=True, base=JobTask)  # type: ignore[untyped-decorator]
def reconstruct(self: Any, payload: dict[str, Any]) -> dict[str, Any]:
    """Run one job (acks_late, reject_on_worker_lost and time limits come from the app config)."""
    return run_job(payload, worker=self.request.hostname or "worker")


class _JobHooks:
    """Progress and cancel callbacks handed to the pipeline, remembering the last stage."""

    def __init__(self, jobs: JobStore, job_id: str) -> None:
        self.jobs, self.job_id, self.stage = jobs, job_id, "inputs"

    def progress(self, stage: str, fraction: float) -> None:
        self.stage = stage
        try:
            self.jobs.progress(self.job_id, stage, 100.0 * fraction)
        except redis.RedisError as exc:
            # Progress is advisory: a Redis hiccup must not fail a job that is computing fine.
            logger.warning("job %s: progress not recorded: %s", self.job_id, exc)

    def should_cancel(self) -> bool:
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
        jobs.finish(job_id, JobStatus.failed, error=JobError(code="invalid_payload", detail="malformed task payload"))
        return {"job_id": job_id, "status": JobStatus.failed.value, "error": "invalid_payload"}
    job_id = str(task.job_id)
    record = jobs.start(job_id, worker)
    if record is None:
        logger.info("job %s is final or unknown; message skipped", job_id)
        return {"job_id": job_id, "status": "skipped"}
    logger.info("job %s: attempt %d on %s", job_id, record.attempts, worker)
    hooks = _JobHooks(jobs, job_id)
    status, error, artifacts = JobStatus.succeeded, None, None
    with tempfile.TemporaryDirectory(prefix=f"marsprint-{job_id}-", dir=settings.work_dir) as tmp:
        try:
            if hooks.should_cancel():
                raise CancelledError("job cancelled before it started", stage="queued")
            out_dir = Path(tmp) / "out"
            _run_pipeline(task, Path(tmp), out_dir, settings, store, hooks)
            artifacts = _publish(store, job_id, out_dir)
        except StorageError as exc:
            status, error = JobStatus.failed, JobError(code=exc.code, detail=exc.detail)
            # A full or failing store: what this job managed to write only takes space from others.
            _discard(store, job_id)
        except CancelledError as exc:
            status, error = JobStatus.cancelled, JobError(code=exc.code, detail=exc.detail)
        except SoftTimeLimitExceeded:
            status = JobStatus.failed
            error = JobError(
                code="timeout", detail=f"job exceeded its {settings.job_time_limit_s} s limit in stage {hooks.stage}"
            )
        except PipelineError as exc:
            status, error = JobStatus.failed, JobError(code=exc.code, detail=exc.detail)
        except ImportError as exc:
            # A component this worker image lacks (e.g. rover sources, learned weights' runtime).
            logger.exception("job %s: missing component", job_id)
            status = JobStatus.failed
            error = JobError(code="unavailable", detail=f"this worker cannot run the job: {exc.name or exc} is missing")
        except Exception:
            logger.exception("job %s: unexpected error in stage %s", job_id, hooks.stage)
            status, error = (
                JobStatus.failed,
                JobError(code="internal_error", detail=f"unexpected error in stage {hooks.stage}"),
            )
    _finish_durably(jobs, job_id, status, error, artifacts)
    logger.info("job %s: %s%s", job_id, status.value, f" ({error.code})" if error else "")
    result = {"job_id": job_id, "status": status.value}
    return result if error is None else {**result, "error": error.code}


def _finish_durably(
    jobs: JobStore, job_id: str, status: JobStatus, error: JobError | None, artifacts: list[StoredArtifact] | None
) -> None:
    # The result of minutes of work must survive a Redis restart: retry for a while; if Redis
    # stays away the error propagates, the message stays unacknowledged and is redelivered.
    delay, deadline = 0.25, time.monotonic() + FINISH_RETRY_S
    while True:
        try:
            jobs.finish(job_id, status, error=error, artifacts=artifacts)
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

    ctx = prepare.run_context(
        settings, task.options, out_dir, progress=hooks.progress, should_cancel=hooks.should_cancel
    )
    if task.kind is JobKind.rover and task.source is not None:
        job = prepare.fetch_rover_pair(
            task.source, settings, out_dir / "source", progress=hooks.progress, should_cancel=hooks.should_cancel
        )
        return run.reconstruct(job, ctx)
    if task.inputs is None:
        raise InputError("upload job without stored inputs")
    job_id = str(task.job_id)
    hooks.progress("inputs", 0.0)
    left = store.fetch(job_id, task.inputs.left, tmp / task.inputs.left)
    right = store.fetch(job_id, task.inputs.right, tmp / task.inputs.right)
    calib = None
    if task.inputs.calibration is not None:
        calib = store.fetch(job_id, task.inputs.calibration, tmp / task.inputs.calibration)
    return run.reconstruct(prepare.load_pair(left, right, calib, settings), ctx)


def _publish(store: ArtifactStore, job_id: str, out_dir: Path) -> list[StoredArtifact]:
    # Only names from the fixed list leave the scratch directory.
    published = []
    for name in ARTIFACT_MEDIA_TYPES:
        path = out_dir / name
        if path.is_file():
            published.append(StoredArtifact(name=name, size_bytes=store.put_file(job_id, name, path)))
    return published
