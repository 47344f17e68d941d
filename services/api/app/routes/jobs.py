"""``/v1/jobs``: submit, inspect, follow, download, cancel and list reconstruction jobs."""

from __future__ import annotations

import asyncio
import uuid
from collections.abc import AsyncIterable
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import FileResponse, StreamingResponse
from fastapi.sse import EventSourceResponse, ServerSentEvent

from services.api.app.deps import JobDep, JobsDep, OwnerDep, QueueDep, SettingsDep, StoreDep
from services.api.app.errors import ERROR_RESPONSES, error_response
from services.api.app.pairs import public_job, rover_source, upload_inputs
from services.api.app.uploads import read_rover_request, read_upload
from shared.errors import (
    ArtifactNotProducedError,
    JobFinishedError,
    JobNotFoundError,
    JobNotSucceededError,
    QueueUnavailableError,
    QuotaExceededError,
    UnknownArtifactError,
    UnsupportedContentTypeError,
)
from shared.jobs import JOB_PATH, JobRecord, JobStore, queue_for
from shared.report import MetricsReport
from shared.schemas import (
    ARTIFACT_MEDIA_TYPES,
    ErrorResponse,
    JobKind,
    JobPublic,
    JobsPage,
    JobStatus,
    RoverPairsSource,
    RoverSource,
    TaskInputs,
    TaskPayload,
)

router = APIRouter(prefix="/v1/jobs", tags=["jobs"], responses=ERROR_RESPONSES)

_NOT_FOUND: dict[int | str, dict[str, Any]] = {404: error_response("No job with that id.")}
_CREATE_BODY: dict[str, Any] = {
    "required": True,
    "content": {
        "multipart/form-data": {
            "schema": {"$ref": "#/components/schemas/JobUpload"},
            "encoding": {"formats": {"style": "form", "explode": True}},
        },
        "application/json": {"schema": {"$ref": "#/components/schemas/JobCreate"}},
    },
}
_CHUNK = 1 << 20


@router.post(
    "",
    status_code=202,
    response_model=JobPublic,
    summary="Submit a job",
    openapi_extra={"requestBody": _CREATE_BODY},
    responses={
        202: {
            "description": "Accepted; `Location` names the job.",
            "headers": {"Location": {"schema": {"type": "string"}}},
        },
        400: error_response("The multipart body cannot be parsed (no boundary, broken framing)."),
        401: error_response("An API key is required."),
        413: error_response("Upload or image above the byte or pixel limit."),
        415: error_response("Not PNG/JPEG/TIFF (sniffed from bytes) or wrong body type."),
        429: error_response("The API key has as many unfinished jobs as its quota allows."),
        503: error_response("The job queue or the artifact store is unavailable."),
    },
)
async def create_job(
    request: Request,
    response: Response,
    settings: SettingsDep,
    jobs: JobsDep,
    store: StoreDep,
    queue: QueueDep,
    owner: OwnerDep,
) -> JobPublic:
    """Upload a stereo pair (multipart) or name a rover pair (JSON); the job runs in the background."""
    content_type = request.headers.get("content-type", "").split(";")[0].strip().lower()
    job_id = str(uuid.uuid4())
    inputs: TaskInputs | None = None
    source: RoverSource | RoverPairsSource | None = None
    if content_type == "multipart/form-data":
        upload = await read_upload(request, settings)
        options, kind = upload.options, JobKind.dem if upload.dem is not None else JobKind.upload
        inputs, blobs = upload_inputs(upload)
        await asyncio.to_thread(_admit, jobs, settings, owner, job_id)
        await asyncio.to_thread(_store_blobs, store, job_id, blobs)
    elif content_type == "application/json":
        rover = await read_rover_request(request, settings)
        options, source, kind = rover.options, rover_source(rover.source, settings), JobKind.rover
        await asyncio.to_thread(_admit, jobs, settings, owner, job_id)
    else:
        raise UnsupportedContentTypeError(
            f"content type {content_type or '(none)'!r}: send multipart/form-data (upload) or application/json (rover)"
        )
    live = await asyncio.to_thread(jobs.live_workers)
    queue_name = queue_for(
        options, {q for w in live for q in w.get("queues", [])}, gpu_fallback_to_cpu=settings.gpu_fallback_to_cpu
    )
    record = JobRecord(
        id=job_id, kind=kind, options=options, inputs=inputs, source=source, queue=queue_name, owner=owner
    )
    payload = TaskPayload(job_id=uuid.UUID(job_id), kind=kind, options=options, inputs=inputs, source=source)
    await asyncio.to_thread(_enqueue, jobs, queue, record, payload)
    response.headers["Location"] = JOB_PATH.format(job_id=job_id)
    return record.to_public()


def _admit(jobs: JobStore, settings: SettingsDep, owner: str | None, job_id: str) -> None:
    # Checked after the request is validated and before anything is stored, so a refused job
    # costs no storage; without API keys there is no key to count against.
    quota = settings.max_active_jobs_per_key
    if owner is None or quota == 0:
        return
    admitted, active = jobs.admit(owner, job_id, quota=quota)
    if not admitted:
        raise QuotaExceededError(
            f"this API key has {active} unfinished jobs, its quota is {quota}: wait for one to finish"
        )


def _store_blobs(store: StoreDep, job_id: str, blobs: dict[str, bytes]) -> None:
    for name, data in blobs.items():
        store.put_bytes(job_id, name, data)


def _enqueue(jobs: JobStore, queue: QueueDep, record: JobRecord, payload: TaskPayload) -> None:
    # The record exists before the message: a worker never meets a job it cannot find.
    jobs.create(record)
    try:
        queue.send(payload, record.queue)
    except Exception:
        error = ErrorResponse(code=QueueUnavailableError.code, detail="the job was not queued")
        jobs.finish(record.id, JobStatus.failed, error=error)
        raise


@router.get("", response_model=JobsPage, summary="List jobs")
def list_jobs(
    jobs: JobsDep,
    owner: OwnerDep,
    limit: Annotated[int, Query(ge=1, le=100, description="Page size.")] = 20,
    offset: Annotated[int, Query(ge=0, le=1_000_000, description="Index of the first job, newest first.")] = 0,
) -> JobsPage:
    """Jobs retained, newest first, one page at a time."""
    records, total = jobs.page(offset=offset, limit=limit, owner=owner)
    next_offset = offset + limit if offset + limit < total else None
    return JobsPage(
        items=[public_job(r, jobs) for r in records], total=total, limit=limit, offset=offset, next_offset=next_offset
    )


@router.get("/{job_id}", response_model=JobPublic, responses=_NOT_FOUND, summary="Get a job")
def read_job(job: JobDep, jobs: JobsDep) -> JobPublic:
    """Status, stage, percent, timestamps, error and artifact links of one job (and its pairs')."""
    return public_job(job, jobs)


@router.delete(
    "/{job_id}",
    status_code=202,
    response_model=JobPublic,
    summary="Cancel a job",
    responses={**_NOT_FOUND, 409: error_response("The job already finished.")},
)
def cancel_job(job: JobDep, jobs: JobsDep) -> JobPublic:
    """Cancel a queued job at once, or a running one at its next stage boundary."""
    if job.status.final:
        raise JobFinishedError(f"job {job.id} already {job.status.value}")
    after = jobs.request_cancel(job.id) or job
    return public_job(after, jobs)


@router.get(
    "/{job_id}/events",
    response_class=EventSourceResponse,
    summary="Follow a job",
    responses={
        **_NOT_FOUND,
        200: {
            "description": "`text/event-stream`: one `progress` event (data = the job as JSON) per change, "
            "then one event named after the final status, then the stream ends."
        },
    },
)
async def stream_job_events(job: JobDep, jobs: JobsDep, settings: SettingsDep) -> AsyncIterable[ServerSentEvent]:
    """Server-sent events of the job's progress, ending at a final state."""
    record: JobRecord | None = job
    seen: tuple[Any, ...] | None = None
    seq = 0
    while record is not None:
        public = await asyncio.to_thread(public_job, record, jobs)
        pairs = tuple((p.status, p.stage, p.percent) for p in public.pairs or ())
        state = (record.status, record.stage, record.percent, record.cancel_requested, record.attempts, pairs)
        if state != seen:
            seen, seq = state, seq + 1
            event = record.status.value if record.status.final else "progress"
            yield ServerSentEvent(data=public.model_dump(mode="json", by_alias=True), event=event, id=str(seq))
            if record.status.final:
                return
        await asyncio.sleep(settings.sse_poll_s)
        record = await asyncio.to_thread(jobs.get, job.id)
    gone = ErrorResponse(code=JobNotFoundError.code, detail="the job expired")
    yield ServerSentEvent(data=gone.model_dump(), event="gone")


def _published(job: JobRecord, name: str) -> None:
    if name not in ARTIFACT_MEDIA_TYPES:
        raise UnknownArtifactError(f"{name!r} is not an artifact name; known: {', '.join(ARTIFACT_MEDIA_TYPES)}")
    if job.status is not JobStatus.succeeded:
        raise JobNotSucceededError(f"job {job.id} is {job.status.value}; artifacts appear when it succeeds")
    if name not in {a.name for a in job.artifacts}:
        raise ArtifactNotProducedError(f"job {job.id} did not produce {name} (see its options.formats)")


@router.get(
    "/{job_id}/artifacts/{name}",
    summary="Download an artifact",
    response_class=Response,
    responses={
        200: {
            "description": "The file, served with its media type (model/stl, model/obj, model/3mf, "
            "application/json, image/png, application/octet-stream).",
            # Binary types only: metrics.json is served as application/json too, but a client
            # generator that saw JSON here would try to parse every mesh as JSON.
            "content": {
                mt: {"schema": {"type": "string", "format": "binary"}}
                for mt in sorted(set(ARTIFACT_MEDIA_TYPES.values()) - {"application/json"})
            },
        },
        404: error_response("Unknown job or artifact name, not produced, or missing from the store."),
        409: error_response("The job has not succeeded."),
        503: error_response("The artifact store cannot be read."),
    },
)
def read_artifact(job: JobDep, name: str, store: StoreDep) -> Response:
    """One artifact of a succeeded job (names from a fixed list)."""
    _published(job, name)
    media_type = ARTIFACT_MEDIA_TYPES[name]
    path = store.local_path(job.id, name)
    if path is not None:
        return FileResponse(path, media_type=media_type, filename=name)
    body = store.open(job.id, name)

    def chunks() -> Any:
        with body:
            while chunk := body.read(_CHUNK):
                yield chunk

    headers = {"Content-Disposition": f'attachment; filename="{name}"'}
    return StreamingResponse(chunks(), media_type=media_type, headers=headers)


@router.get(
    "/{job_id}/metrics",
    summary="Get the metrics report",
    response_model=MetricsReport,
    responses={
        200: {"description": "The metrics report (same document as the `metrics.json` artifact)."},
        404: error_response("Unknown job."),
        409: error_response("The job has not succeeded."),
    },
)
def read_metrics(job: JobDep, store: StoreDep) -> Response:
    """Return the job's metrics report as JSON."""
    _published(job, "metrics.json")
    # A store that lost the file answers artifact_missing (404), a failing one artifact_store_error (503).
    data = store.read_bytes(job.id, "metrics.json")
    return Response(content=data, media_type="application/json")
