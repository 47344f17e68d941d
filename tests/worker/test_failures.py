"""Every way a job can stop maps to one final status and a registered error code."""

from __future__ import annotations

import logging

import pytest
from celery.exceptions import SoftTimeLimitExceeded, TimeLimitExceeded

from services.worker.failures import job_failure
from shared.config import Settings
from shared.errors import (
    ERROR_CODES,
    ArtifactMissingError,
    CancelledError,
    InvalidTaskPayloadError,
    NoTextureError,
    SourceTimeoutError,
    StorageError,
)
from shared.schemas import JobStatus

SETTINGS = Settings(_env_file=None, job_time_limit_s=600, job_kill_grace_s=20, visibility_timeout_s=3600)


@pytest.mark.parametrize(
    ("exc", "status", "code", "fragment", "discard"),
    [
        (NoTextureError("the pair carries too little texture"), "failed", "no_texture", "texture", False),
        (SourceTimeoutError("NASA did not answer"), "failed", "source_timeout", "NASA", False),
        (CancelledError("job cancelled before stage 'depth'", stage="depth"), "cancelled", "cancelled", "depth", False),
        (StorageError("No space left on device"), "failed", "artifact_store_error", "No space", True),
        (ArtifactMissingError("job has no left.png"), "failed", "artifact_missing", "left.png", True),
        (InvalidTaskPayloadError("malformed task payload"), "failed", "invalid_task_payload", "malformed", False),
        (SoftTimeLimitExceeded(), "failed", "job_timeout", "600 s limit in stage stereo", False),
        (TimeLimitExceeded(620.0), "failed", "job_timeout", "hard time limit (620 s)", False),
        (ModuleNotFoundError("No module named 'rovers'", name="rovers"), "failed", "worker_component_missing",
         "rovers is missing", False),
        (RuntimeError("/secret/path exploded"), "failed", "internal_error", "unexpected error in stage stereo", False),
    ],
)
def test_each_outcome_maps_to_one_status_and_code(exc, status, code, fragment, discard):
    failure = job_failure(exc, settings=SETTINGS, stage="stereo", job_id="j")
    assert failure.status is JobStatus(status)
    assert failure.error.code == code and code in ERROR_CODES
    assert fragment in failure.error.detail and "/secret" not in failure.error.detail
    assert failure.discard_outputs is discard


def test_outside_the_task_body_names_no_stage(caplog):
    with caplog.at_level(logging.ERROR, logger="marsprint.worker"):
        failure = job_failure(KeyError("x"), settings=SETTINGS, job_id="j1")
    assert failure.error.code == "internal_error" and failure.error.detail == "the worker could not complete the job"
    # The traceback goes to the log, not to the job record.
    assert any(r.exc_info and "j1" in r.getMessage() for r in caplog.records)
