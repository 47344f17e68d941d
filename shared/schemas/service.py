"""The job service's schemas: requests and job records (the HTTP contract).

One module, one family of names: ``JobCreate``/``JobUpload`` (requests), ``JobPublic`` and its
links (records); the Celery messages built from them (``TaskPayload``, ``PairTaskPayload``) are
:mod:`shared.schemas.tasks`.  What a user may set for a job
(``JobOptions``, ``Calibration``) is :mod:`shared.schemas.options`; the metrics report is
:mod:`shared.report`.
"""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Annotated, Any

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    WithJsonSchema,
    model_validator,
)

from shared.schemas.options import MAX_PAIRS_CEILING, JobOptions, StereoMethod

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
    #: an uploaded GeoTIFF DEM, printed directly (no stereo)
    dem = "dem"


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


_SCLK_SCHEMA = {
    "anyOf": [{"type": "string", "pattern": _SCLK}, {"type": "integer", "minimum": 0, "maximum": 10**12 - 1}]
}
_Sclk = Annotated[str, BeforeValidator(_sclk_to_str), WithJsonSchema(_SCLK_SCHEMA), Field(pattern=_SCLK)]


class RoverPairsSource(BaseModel):
    """Several stereo pairs of one sol, fused into one terrain: named clocks, or every pair at a position."""

    model_config = ConfigDict(
        extra="forbid",
        frozen=True,
        json_schema_extra={
            "examples": [
                {"mission": "m2020", "sol": 395, "camera": "navcam", "sclks": ["702014201", "702014300"]},
                {"mission": "m2020", "sol": 395, "camera": "navcam", "all_at_position": True, "sclk": "702014201"},
            ],
        },
    )

    mission: RoverMission = Field(description="Mission: Curiosity (`msl`) or Perseverance (`m2020`).")
    sol: int = Field(ge=0, le=20_000, description="Mars solar day of the pairs.", examples=[395])
    camera: RoverCamera = Field(default=RoverCamera.navcam, description="Stereo camera.")
    sclks: list[_Sclk] | None = Field(
        default=None,
        min_length=1,
        max_length=MAX_PAIRS_CEILING,
        json_schema_extra={"uniqueItems": True},
        description="Spacecraft clocks of the pairs (distinct; at most `max_pairs_per_job`, see /v1/limits).",
    )
    all_at_position: bool = Field(
        default=False,
        description="Every stereo pair of the camera taken at the rover's position (site/drive) on that sol, "
        "found in the raw-image listing; the position is that of the pair at `sclk`, or the sol's only one.",
    )
    sclk: _Sclk | None = Field(
        default=None, description="With `all_at_position`: a clock whose pair fixes the rover position."
    )

    @model_validator(mode="after")
    def _one_selection(self) -> RoverPairsSource:
        if (self.sclks is None) == (not self.all_at_position):
            raise ValueError("name the pairs with `sclks`, or set `all_at_position` (not both)")
        if self.sclk is not None and not self.all_at_position:
            raise ValueError("`sclk` fixes the position of `all_at_position`; with `sclks` leave it out")
        if self.sclks is not None and len(set(self.sclks)) != len(self.sclks):
            raise ValueError("`sclks` names a clock twice")
        return self

    def pair(self, sclk: str) -> RoverSource:
        """Return the single-pair source of one clock of this request."""
        return RoverSource(mission=self.mission, sol=self.sol, sclk=sclk, camera=self.camera)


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

    source: RoverSource | RoverPairsSource = Field(
        description="The rover pair to fetch, or several pairs of one sol (fused into one terrain)."
    )
    options: JobOptions = Field(default_factory=JobOptions, description="Reconstruction choices.")


#: An optional multipart file part (documented as a binary string; absent when not sent).
_File = Annotated[bytes | None, WithJsonSchema({"type": "string", "format": "binary"})]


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
            ],
        }
    )

    left: bytes = Field(
        description="Left image (PNG, JPEG or TIFF): rectified, or raw with `left_model`.  Repeat `left`, `right`, "
        "`left_model`, `right_model` in order for several pairs (each pair then needs its camera models, and "
        "they are fused into one terrain).  A DEM upload sends `dem` instead of the images.",
    )
    right: bytes = Field(description="Right image, same size as its left.")
    calibration: _File = Field(
        default=None,
        description="Calibration JSON (file or text field): fx, fy, cx, cy, baseline_m, width, height. "
        "Without it the study's fixed camera is assumed and sizes are relative.",
    )
    left_model: _File = Field(
        default=None,
        description="Camera model of the left image: CAHV/CAHVOR/CAHVORE JSON (ours or a raw-image record) or "
        "a PDS3 label; the raw pair is rectified with it.",
    )
    right_model: _File = Field(default=None, description="Camera model of the right image.")
    dem: _File = Field(
        default=None,
        description="A GeoTIFF DEM (heights in metres) to print directly, instead of images (a calibration or "
        "camera models sent with it are not used); pick the ground with `region` and `footprint`.",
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


class PairProgress(BaseModel):
    """One stereo pair of a multi-pair job: where it is, and why it failed (the job goes on without it)."""

    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "examples": [{"index": 0, "label": "sclk 702014201", "status": "running", "stage": "stereo", "percent": 40}]
        },
    )

    index: int = Field(ge=0, description="Position of the pair in the request.")
    label: str = Field(description="What names the pair: its spacecraft clock, or `upload pair N`.")
    status: JobStatus = Field(description="The pair's own state; `failed` pairs are skipped by the fusion.")
    stage: str | None = Field(default=None, description="Stage the pair is in or last reached.")
    percent: float = Field(ge=0, le=100, description="Progress of this pair, percent.")
    attempts: int = Field(default=0, ge=0, description="Times a worker started it (above 1 after a worker died).")
    worker: str | None = Field(default=None, description="Worker running or last running it.")
    error: ErrorResponse | None = Field(default=None, description="Why the pair failed.")


class JobPublic(BaseModel):
    """A job as clients see it: status, progress, timestamps, error and artifact links."""

    model_config = ConfigDict(populate_by_name=True, json_schema_extra={"examples": [_JOB_EXAMPLE]})

    id: str = Field(description="Random UUID of the job.", examples=[_JOB_EXAMPLE["id"]])
    kind: JobKind = Field(description="Uploaded pair or rover pair.")
    status: JobStatus = Field(description="Life-cycle state.")
    stage: str | None = Field(default=None, description="Pipeline stage running or last reached.")
    percent: float = Field(ge=0, le=100, description="Progress over the whole job, percent.")
    queue: str = Field(description="Celery queue the job was sent to (cpu or gpu).", examples=["cpu"])
    attempts: int = Field(
        ge=0,
        description="Times a worker started it (above 1 after a worker died; a multi-pair job counts its "
        "planning and its fusion, each pair its own attempts under `pairs`).",
    )
    created_at: datetime = Field(description="When the job was accepted (UTC).")
    started_at: datetime | None = Field(default=None, description="When a worker last started it (UTC).")
    finished_at: datetime | None = Field(default=None, description="When it reached a final state (UTC).")
    updated_at: datetime = Field(description="Last change of the record (UTC).")
    cancel_requested: bool = Field(description="A cancel was asked for; the worker stops at the next stage.")
    options: JobOptions = Field(description="The options the job runs with.")
    source: RoverSource | RoverPairsSource | None = Field(
        default=None, description="The rover pair or pairs, for rover jobs."
    )
    error: ErrorResponse | None = Field(default=None, description="Why it failed or was cancelled.")
    pairs: list[PairProgress] | None = Field(
        default=None,
        description="Multi-pair jobs: each pair's progress (the job's `percent` aggregates them; the fusion "
        "and print follow when every pair is done).",
    )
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
