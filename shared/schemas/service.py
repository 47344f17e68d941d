"""The job service's schemas: requests, job records, task payloads (the HTTP and Celery contract).

One module, one family of names: ``JobCreate``/``JobUpload`` (requests), ``JobPublic`` and its
links (records), ``TaskPayload`` (the Celery message, sent as ``model_dump(mode="json")`` and
re-validated with ``model_validate`` on the worker side).  What a user may set for a job
(``JobOptions``, ``Calibration``) is :mod:`shared.schemas.options`; the metrics report is
:mod:`shared.report`.
"""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Annotated, Any
from uuid import UUID

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    WithJsonSchema,
    field_validator,
    model_validator,
)

from shared.schemas.options import JobOptions, StereoMethod

# --- the job service ----------------------------------------------------------------------
# Names below are the public contract of the HTTP API (openapi/openapi.json is generated
# from them); the worker re-validates the task payload with the same models.

#: Every artifact a job can publish, with the media type it is served as.  The API serves
#: only these names, so no client-chosen string ever becomes part of a storage path.
ARTIFACT_MEDIA_TYPES: dict[str, str] = {
    "printable.stl": "model/stl",
    "printable.obj": "model/obj",
    "printable.3mf": "model/3mf",
    "metrics.json": "application/json",
    "preview.png": "image/png",
    "disparity.png": "image/png",
    # NumPy arrays and PLY clouds have no registered media type.
    "disparity.npy": "application/octet-stream",
    "depth.npy": "application/octet-stream",
    "visible_points.ply": "application/octet-stream",
    "completed.ply": "application/octet-stream",
    # DEM prints (fused pairs, uploaded DEMs): the grid as a GeoTIFF, the solid coloured by its sigma.
    "dem.tif": "image/tiff",
    "uncertainty.ply": "application/octet-stream",
    "uncertainty.obj": "model/obj",
}

#: Image kinds the API accepts, as (file extension, media type); sniffed from magic bytes.
IMAGE_KINDS: dict[str, str] = {"png": "image/png", "jpg": "image/jpeg", "tif": "image/tiff"}

#: Names uploaded inputs are stored under (fixed: the extension comes from the sniffed bytes).
INPUT_NAMES: frozenset[str] = frozenset(
    {f"{eye}.{ext}" for eye in ("left", "right") for ext in IMAGE_KINDS} | {"calibration.json"}
)

#: Stereo methods that run on the ``gpu`` queue when a GPU worker is alive.
GPU_STEREO_METHODS: frozenset[StereoMethod] = frozenset(
    {StereoMethod.raft, StereoMethod.raft_realtime, StereoMethod.psmnet}
)


class JobStatus(StrEnum):
    """Life cycle of a job: ``queued`` → ``running`` → one of the three final states."""

    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"
    cancelled = "cancelled"

    @property
    def final(self) -> bool:
        """True for states a job never leaves."""
        return self in (JobStatus.succeeded, JobStatus.failed, JobStatus.cancelled)


class JobKind(StrEnum):
    """Where a job's images come from."""

    upload = "upload"
    rover = "rover"


class RoverMission(StrEnum):
    """Missions whose raw-image archives the worker can query."""

    msl = "msl"
    m2020 = "m2020"


class RoverCamera(StrEnum):
    """Rover stereo cameras."""

    navcam = "navcam"
    hazcam_front = "hazcam_front"
    hazcam_rear = "hazcam_rear"


_SCLK = r"^\d{1,12}(\.\d{1,6})?$"


def _sclk_to_str(value: Any) -> Any:
    # NASA writes spacecraft clocks as numbers or strings; keep one canonical form.
    if isinstance(value, bool):
        return value
    return str(value) if isinstance(value, int) else value


class RoverSource(BaseModel):
    """A rover stereo pair named by mission, sol, spacecraft clock and camera."""

    model_config = ConfigDict(
        extra="forbid",
        frozen=True,
        json_schema_extra={"examples": [{"mission": "msl", "sol": 1000, "sclk": "0398373245", "camera": "navcam"}]},
    )

    mission: RoverMission = Field(description="Mission: Curiosity (`msl`) or Perseverance (`m2020`).")
    sol: int = Field(ge=0, le=20_000, description="Mars solar day of the pair.", examples=[1000])
    sclk: Annotated[
        str,
        BeforeValidator(_sclk_to_str),
        # The document must say what is accepted: digit strings, or whole numbers of up to 12 digits.
        WithJsonSchema(
            {"anyOf": [{"type": "string", "pattern": _SCLK}, {"type": "integer", "minimum": 0, "maximum": 10**12 - 1}]}
        ),
    ] = Field(
        pattern=_SCLK,
        description="Spacecraft clock shared by both eyes (digits, optional decimals; integers accepted).",
        examples=["0398373245"],
    )
    camera: RoverCamera = Field(default=RoverCamera.navcam, description="Stereo camera.")


class JobCreate(BaseModel):
    """JSON body of ``POST /v1/jobs`` for a rover pair (uploads use multipart, see ``JobUpload``)."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "source": {"mission": "msl", "sol": 1000, "sclk": "0398373245", "camera": "navcam"},
                    "options": {"stereo": "sgbm-refined", "print_mode": "solid", "formats": ["stl"]},
                }
            ]
        },
    )

    source: RoverSource = Field(description="The rover pair to fetch.")
    options: JobOptions = Field(default_factory=JobOptions, description="Reconstruction choices.")


class JobUpload(JobOptions):
    """Multipart body of ``POST /v1/jobs``: the pair, an optional calibration, and job options.

    Every ``JobOptions`` field is accepted as a form field of the same name; ``formats`` may be
    repeated or comma-separated.  Content types are sniffed from the bytes, not the file names.
    """

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "left": "<PNG/JPEG/TIFF bytes>",
                    "right": "<PNG/JPEG/TIFF bytes>",
                    "stereo": "sgbm-refined",
                    "print_mode": "solid",
                    "print_size_mm": 100,
                    "formats": ["stl", "3mf"],
                }
            ]
        }
    )

    left: bytes = Field(description="Left rectified image (PNG, JPEG or TIFF).")
    right: bytes = Field(description="Right rectified image, same size as the left.")
    calibration: bytes | None = Field(
        default=None,
        description="Calibration JSON (file or text field): fx, fy, cx, cy, baseline_m, width, height. "
        "Without it the study's fixed camera is assumed and sizes are relative.",
    )


class ErrorResponse(BaseModel):
    """The one error shape: an HTTP error's body, and why a job failed or was cancelled.

    ``code`` is one of the codes of ``shared.errors`` (the spec lists them all, with the HTTP
    status each is answered with, under ``x-error-codes``); ``detail`` is for people.
    """

    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={"examples": [{"code": "job_not_found", "detail": "no job with id 3f1c…"}]},
    )

    code: str = Field(
        description="Stable machine-readable code clients branch on (listed in `x-error-codes`).",
        examples=["invalid_image"],
    )
    detail: str = Field(description="What went wrong, naming the offending field or value.")


#: Stages every job reports, in order (``JobPublic.stage``); rover jobs and jobs with camera
#: models report ``fetch`` / ``rectification`` before them, and a succeeded job ends at ``done``.
JOB_STAGES: tuple[str, ...] = ("inputs", "stereo", "depth", "completion", "printable", "export", "metrics", "preview")


class ArtifactLink(BaseModel):
    """One published artifact of a succeeded job."""

    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "examples": [
                {
                    "name": "printable.stl",
                    "media_type": "model/stl",
                    "size_bytes": 684084,
                    "href": "/v1/jobs/6f1e9d8a-3c1b-4c7e-9a51-2f0f7c1d9b10/artifacts/printable.stl",
                }
            ]
        },
    )

    name: str = Field(description="Fixed artifact name.", examples=["printable.stl"])
    media_type: str = Field(description="Media type it is served as.", examples=["model/stl"])
    size_bytes: int = Field(ge=0, description="Size in bytes.")
    href: str = Field(description="Download path, relative to the API root.")


class JobLinks(BaseModel):
    """Related resources of a job."""

    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "examples": [
                {
                    "self": "/v1/jobs/6f1e9d8a-3c1b-4c7e-9a51-2f0f7c1d9b10",
                    "events": "/v1/jobs/6f1e9d8a-3c1b-4c7e-9a51-2f0f7c1d9b10/events",
                    "metrics": "/v1/jobs/6f1e9d8a-3c1b-4c7e-9a51-2f0f7c1d9b10/metrics",
                }
            ]
        },
    )

    self_: str = Field(alias="self", description="This job.")
    events: str = Field(description="Server-sent progress events.")
    metrics: str = Field(description="The metrics report (once succeeded).")


_JOB_EXAMPLE: dict[str, Any] = {
    "id": "6f1e9d8a-3c1b-4c7e-9a51-2f0f7c1d9b10",
    "kind": "upload",
    "status": "running",
    "stage": "completion",
    "percent": 50.0,
    "queue": "cpu",
    "attempts": 1,
    "created_at": "2026-05-01T12:00:00Z",
    "started_at": "2026-05-01T12:00:01Z",
    "finished_at": None,
    "updated_at": "2026-05-01T12:00:03Z",
    "cancel_requested": False,
    "options": {"stereo": "sgbm-refined", "completion": "default", "print_mode": "solid", "formats": ["stl"]},
    "source": None,
    "error": None,
    "artifacts": [],
    "links": {
        "self": "/v1/jobs/6f1e9d8a-3c1b-4c7e-9a51-2f0f7c1d9b10",
        "events": "/v1/jobs/6f1e9d8a-3c1b-4c7e-9a51-2f0f7c1d9b10/events",
        "metrics": "/v1/jobs/6f1e9d8a-3c1b-4c7e-9a51-2f0f7c1d9b10/metrics",
    },
}


class JobPublic(BaseModel):
    """A job as clients see it: status, progress, timestamps, error and artifact links."""

    model_config = ConfigDict(populate_by_name=True, json_schema_extra={"examples": [_JOB_EXAMPLE]})

    id: str = Field(description="Random UUID of the job.", examples=[_JOB_EXAMPLE["id"]])
    kind: JobKind = Field(description="Uploaded pair or rover pair.")
    status: JobStatus = Field(description="Life-cycle state.")
    stage: str | None = Field(default=None, description="Pipeline stage running or last reached.")
    percent: float = Field(ge=0, le=100, description="Progress over the whole job, percent.")
    queue: str = Field(description="Celery queue the job was sent to (cpu or gpu).", examples=["cpu"])
    attempts: int = Field(ge=0, description="Times a worker started it (above 1 after a worker died).")
    created_at: datetime = Field(description="When the job was accepted (UTC).")
    started_at: datetime | None = Field(default=None, description="When a worker last started it (UTC).")
    finished_at: datetime | None = Field(default=None, description="When it reached a final state (UTC).")
    updated_at: datetime = Field(description="Last change of the record (UTC).")
    cancel_requested: bool = Field(description="A cancel was asked for; the worker stops at the next stage.")
    options: JobOptions = Field(description="The options the job runs with.")
    source: RoverSource | None = Field(default=None, description="The rover pair, for rover jobs.")
    error: ErrorResponse | None = Field(default=None, description="Why it failed or was cancelled.")
    artifacts: list[ArtifactLink] = Field(description="Published artifacts (filled when it succeeds).")
    links: JobLinks = Field(description="Related resources.")


class JobsPage(BaseModel):
    """One page of jobs, newest first."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [{"items": [_JOB_EXAMPLE], "total": 1, "limit": 20, "offset": 0, "next_offset": None}]
        }
    )

    items: list[JobPublic] = Field(description="Jobs on this page, newest first.")
    total: int = Field(ge=0, description="Jobs retained in all.")
    limit: int = Field(ge=1, description="Page size asked for.")
    offset: int = Field(ge=0, description="Index of the first item.")
    next_offset: int | None = Field(default=None, description="Offset of the next page; null on the last.")


class HealthStatus(BaseModel):
    """Liveness: the API process answers."""

    model_config = ConfigDict(json_schema_extra={"examples": [{"status": "ok"}]})

    status: str = Field(description="Always `ok` when the process answers.", examples=["ok"])


class ReadyStatus(BaseModel):
    """Readiness: Redis reachable and at least one worker alive."""

    model_config = ConfigDict(
        json_schema_extra={"examples": [{"status": "ready", "redis": True, "workers": 2, "queues": ["cpu"]}]}
    )

    status: str = Field(description="`ready` or `not_ready`.", examples=["ready"])
    redis: bool = Field(description="Redis answered a PING.")
    workers: int = Field(ge=0, description="Workers whose heartbeat is current.")
    queues: list[str] = Field(description="Queues those workers consume.")


class TaskInputs(BaseModel):
    """Stored input names of an upload job (members of ``INPUT_NAMES``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    left: str = Field(description="Stored name of the left image.")
    right: str = Field(description="Stored name of the right image.")
    calibration: str | None = Field(default=None, description="Stored name of the calibration JSON.")

    @field_validator("left", "right", "calibration")
    @classmethod
    def _fixed_name(cls, v: str | None) -> str | None:
        if v is not None and v not in INPUT_NAMES:
            raise ValueError(f"{v!r} is not a stored input name")
        return v


class TaskPayload(BaseModel):
    """What the API sends the worker (``model_dump(mode="json")``; the worker re-validates)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    job_id: UUID = Field(description="The job's id.")
    kind: JobKind
    options: JobOptions
    inputs: TaskInputs | None = None
    source: RoverSource | None = None

    @model_validator(mode="after")
    def _inputs_match_kind(self) -> TaskPayload:
        if self.kind is JobKind.upload and self.inputs is None:
            raise ValueError("an upload job needs inputs")
        if self.kind is JobKind.rover and self.source is None:
            raise ValueError("a rover job needs a source")
        return self
