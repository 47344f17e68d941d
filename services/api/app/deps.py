"""Dependencies of the routes, as ``Annotated`` aliases (``JobsDep``, ``StoreDep``, ...).

The app builds its collaborators once (:class:`Services`, kept on ``app.state``); tests swap
them with ``app.dependency_overrides`` or by building the app with their own ``Services``.
"""

from __future__ import annotations

import hashlib
import hmac
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Header, Request

from shared.config import Settings, celery_config
from shared.errors import JobNotFoundError, QueueUnavailableError, UnauthorizedError
from shared.jobs import TASK_NAME, JobRecord, JobStore
from shared.schemas import TaskPayload
from shared.storage import ArtifactStore, canonical_job_id


class JobQueue:
    """Sends jobs to the workers by task name (the API never imports the worker's code).

    Parameters
    ----------
    settings : Settings
        Broker URL and Celery options (shared with the worker through ``celery_config``).
    """

    def __init__(self, settings: Settings) -> None:
        from celery import Celery

        self.celery = Celery("marsprint-api", set_as_current=False)
        self.celery.config_from_object(celery_config(settings))

    def send(self, payload: TaskPayload, queue: str) -> None:
        """Enqueue one job; the Celery task id is the job id."""
        from kombu.exceptions import OperationalError

        try:
            self.celery.send_task(
                TASK_NAME,
                args=[payload.model_dump(mode="json")],
                queue=queue,
                task_id=str(payload.job_id),
                # No result is kept for a job (the job store has its state): nothing to subscribe to.
                ignore_result=True,
                retry_policy={"max_retries": 2, "interval_start": 0.2, "interval_step": 0.5},
            )
        except OperationalError as exc:
            raise QueueUnavailableError(f"the job queue did not accept the job: {exc}") from None


@dataclass
class Services:
    """What the routes need, built once per app."""

    settings: Settings
    jobs: JobStore
    store: ArtifactStore
    queue: JobQueue


def get_services(request: Request) -> Services:
    """Return the app's :class:`Services`."""
    services: Services = request.app.state.services
    return services


ServicesDep = Annotated[Services, Depends(get_services)]


def get_settings_dep(services: ServicesDep) -> Settings:
    """Return the app's settings."""
    return services.settings


def get_jobs(services: ServicesDep) -> JobStore:
    """Return the job store."""
    return services.jobs


def get_store(services: ServicesDep) -> ArtifactStore:
    """Return the artifact store."""
    return services.store


def get_queue(services: ServicesDep) -> JobQueue:
    """Return the job queue."""
    return services.queue


SettingsDep = Annotated[Settings, Depends(get_settings_dep)]
JobsDep = Annotated[JobStore, Depends(get_jobs)]
StoreDep = Annotated[ArtifactStore, Depends(get_store)]
QueueDep = Annotated[JobQueue, Depends(get_queue)]


def get_owner(
    settings: SettingsDep,
    x_api_key: Annotated[str | None, Header(description="API key, when the service requires one.")] = None,
) -> str | None:
    """Return the caller's owner tag: None when keys are off, else a digest of the presented key.

    Raises
    ------
    UnauthorizedError
        Keys are configured and the request carries none of them.
    """
    if not settings.api_keys:
        return None
    presented = (x_api_key or "").encode()
    # compare_digest against every key: timing does not reveal which prefix matched.
    if not any(hmac.compare_digest(presented, key.encode()) for key in settings.api_keys):
        raise UnauthorizedError("a valid X-API-Key header is required")
    return hashlib.sha256(presented).hexdigest()[:24]


OwnerDep = Annotated[str | None, Depends(get_owner)]


def get_job(job_id: str, jobs: JobsDep, owner: OwnerDep) -> JobRecord:
    """Return the job named in the path; 404 for malformed ids, unknown ids and other owners' jobs."""
    try:
        canonical_job_id(job_id)
    except ValueError:
        raise JobNotFoundError(f"no job with id {job_id!r}") from None
    record = jobs.get(job_id)
    if record is None or (owner is not None and record.owner != owner):
        raise JobNotFoundError(f"no job with id {job_id!r}")
    return record


JobDep = Annotated[JobRecord, Depends(get_job)]
