"""The one place an exception becomes a job's final state: status, error code and detail.

The Celery task (:mod:`services.worker.tasks`) calls :func:`job_failure` for whatever stopped a
job (inside the task body, or afterwards in ``on_failure`` when the hard time limit killed it);
every code comes from the error family in :mod:`shared.errors`, so a failed job's ``error`` and
an HTTP error share one vocabulary.  Unexpected exceptions are logged with their traceback here
and leave the worker as a bare ``internal_error``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from celery.exceptions import SoftTimeLimitExceeded, TimeLimitExceeded

from shared.config import Settings
from shared.errors import (
    CancelledError,
    ComponentMissingError,
    InternalError,
    JobTimeoutError,
    MarsprintError,
    StorageError,
)
from shared.schemas import ErrorResponse, JobStatus

logger = logging.getLogger("marsprint.worker")


@dataclass(frozen=True)
class JobFailure:
    """How a job that did not succeed ends.

    Attributes
    ----------
    status : JobStatus
        ``failed``, or ``cancelled`` for a cancellation.
    error : ErrorResponse
        The code and detail stored on the job record.
    discard_outputs : bool
        Remove what the job already wrote to the artifact store: after a store failure (a
        full disk) those partial files would only take space from other jobs.
    """

    status: JobStatus
    error: ErrorResponse
    discard_outputs: bool = False


def job_failure(exc: BaseException, *, settings: Settings, stage: str | None = None, job_id: str = "?") -> JobFailure:
    """Map what stopped a job to its final state.

    Parameters
    ----------
    exc : BaseException
        The exception the task caught (or the one Celery reports to ``on_failure``).
    settings : Settings
        For the time limits named in a timeout's detail.
    stage : str, optional
        The stage the job was in; None when the failure is seen outside the task body.
    job_id : str
        For the log line of an unexpected error.
    """
    where = f"stage {stage}" if stage else "the worker"
    error: MarsprintError
    if isinstance(exc, MarsprintError):
        error = exc
    elif isinstance(exc, SoftTimeLimitExceeded):
        error = JobTimeoutError(f"job exceeded its {settings.job_time_limit_s} s limit in {where}")
    elif isinstance(exc, TimeLimitExceeded):
        hard = settings.job_time_limit_s + settings.job_kill_grace_s
        error = JobTimeoutError(f"job killed at its hard time limit ({hard} s)")
    elif isinstance(exc, ImportError):
        # A component this worker image lacks (e.g. rover sources, learned weights' runtime).
        logger.error("job %s: missing component", job_id, exc_info=exc)
        error = ComponentMissingError(f"this worker cannot run the job: {exc.name or exc} is missing")
    else:
        logger.error("job %s: unexpected error in %s", job_id, where, exc_info=exc)
        detail = f"unexpected error in {where}" if stage else "the worker could not complete the job"
        error = InternalError(detail)
    status = JobStatus.cancelled if isinstance(error, CancelledError) else JobStatus.failed
    return JobFailure(
        status=status,
        error=ErrorResponse(code=error.code, detail=error.detail),
        discard_outputs=isinstance(error, StorageError),
    )
