"""Pydantic schemas shared by the API, the worker and the pipeline.

One module, one family of names: ``Calibration``; ``JobOptions``; ``JobCreate``/``JobPublic``
(added by the service); ``MetricsReport``.  Task payloads are sent as
``model_dump(mode="json")`` and re-validated with ``model_validate`` on the worker side.
"""

from __future__ import annotations

import math
from datetime import datetime
from enum import StrEnum
from typing import Annotated, Any
from uuid import UUID

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    WithJsonSchema,
    field_validator,
    model_validator,
)

from shared.errors import CalibrationError, validation_problems


class StereoMethod(StrEnum):
    """Stereo matchers a job can ask for."""

    sgbm = "sgbm"
    sgbm_wls = "sgbm-wls"
    #: our tuned classical matcher (calibrated range, left-right check, sub-pixel, fill)
    sgbm_refined = "sgbm-refined"
    raft = "raft"
    raft_realtime = "raft-realtime"
    psmnet = "psmnet"
    mccnn = "mccnn"


class CompletionMethod(StrEnum):
    """Surface-completion strategies (``default`` names the recommended one)."""

    alpha = "alpha"
    poisson = "poisson"
    hybrid = "hybrid"
    diffusion = "diffusion"
    #: our method: observed depth kept, holes filled by a smooth membrane in the image grid
    terrain = "terrain"
    default = "default"

    def resolved(self) -> CompletionMethod:
        """Return the concrete method ``default`` stands for."""
        return CompletionMethod.terrain if self is CompletionMethod.default else self


class PrintMode(StrEnum):
    """How the completed surface is turned into a printable solid."""

    solid = "solid"
    voxel = "voxel"


class OutputFormat(StrEnum):
    """Printable mesh formats."""

    stl = "stl"
    obj = "obj"
    threemf = "3mf"


class Calibration(BaseModel):
    """Rectified pinhole stereo calibration (the study's JSON format).

    ``fx, fy, cx, cy`` in pixels at ``width`` × ``height``; ``baseline_m`` in metres.
    Middlebury's ``ndisp`` (disparity search range, pixels) and ``doffs`` (x-offset of the
    principal points, pixels; depth = fx·B/(d + doffs)) are optional.
    """

    model_config = ConfigDict(
        extra="ignore",
        frozen=True,
        json_schema_extra={
            "examples": [
                {
                    "fx": 452.67,
                    "fy": 452.67,
                    "cx": 320.0,
                    "cy": 240.0,
                    "baseline_m": 0.2432,
                    "width": 640,
                    "height": 480,
                }
            ]
        },
    )

    fx: float = Field(gt=0, description="Focal length along x, pixels.", examples=[452.67])
    fy: float = Field(gt=0, description="Focal length along y, pixels.", examples=[452.67])
    cx: float = Field(description="Principal point x, pixels.", examples=[320.0])
    cy: float = Field(description="Principal point y, pixels.", examples=[240.0])
    baseline_m: float = Field(gt=0, description="Stereo baseline, metres.", examples=[0.2432])
    width: int = Field(gt=0, description="Image width the intrinsics refer to, pixels.")
    height: int = Field(gt=0, description="Image height the intrinsics refer to, pixels.")
    ndisp: int | None = Field(default=None, gt=0, description="Disparity search range, pixels.")
    doffs: float = Field(default=0.0, description="Principal-point x offset, pixels.")

    @field_validator("fx", "fy", "cx", "cy", "baseline_m", "doffs")
    @classmethod
    def _finite(cls, v: float) -> float:
        if not math.isfinite(v):
            raise ValueError("must be a finite number")
        return v

    @model_validator(mode="after")
    def _principal_point_near_image(self) -> Calibration:
        # A principal point far outside the frame means the JSON belongs to another image size.
        if not (-self.width <= self.cx <= 2 * self.width and -self.height <= self.cy <= 2 * self.height):
            raise ValueError(
                f"principal point ({self.cx}, {self.cy}) is far outside a {self.width}x{self.height} image"
            )
        return self

    @classmethod
    def parse(cls, data: Any) -> Calibration:
        """Validate a mapping, raising :class:`CalibrationError` naming every bad key."""
        if not isinstance(data, dict):
            raise CalibrationError("calibration must be a JSON object", got=type(data).__name__)
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            problems = validation_problems(exc.errors(), "calibration")
            raise CalibrationError("calibration is invalid: " + "; ".join(problems), problems=problems) from None

    def rescaled(self, width: int, height: int) -> Calibration:
        """Return the calibration for the same camera resampled to ``width`` × ``height``."""
        sx, sy = width / self.width, height / self.height
        return self.model_copy(
            update={
                "fx": self.fx * sx,
                "fy": self.fy * sy,
                "cx": (self.cx + 0.5) * sx - 0.5,
                "cy": (self.cy + 0.5) * sy - 0.5,
                "width": width,
                "height": height,
                "ndisp": None if self.ndisp is None else max(1, math.ceil(self.ndisp * sx)),
                "doffs": self.doffs * sx,
            }
        )


#: The study's fixed calibration (every pair, 640×480).
STUDY_CALIBRATION = Calibration(fx=452.67, fy=452.67, cx=320.0, cy=240.0, baseline_m=0.2432, width=640, height=480)


#: Farthest depth kept for raw rover frames when the user sets none, metres.  The study's 10 m
#: suits its fixed calibration; rectified Navcam depth stays usable (≤ 0.5 m error at 0.25 px)
#: to about 25 m, and a mast view's ground runs well past 10 m.
RAW_FRAMES_DEPTH_MAX_M = 25.0


class JobOptions(BaseModel):
    """What a user can choose for one reconstruction: each default and bound is stated here only.

    The pipeline's parameter models (``PrintParams``, ``CloudParams``) take these values; the
    CLI's flags carry the same names (``--print-size-mm`` …), and so do the report's keys.
    """

    model_config = ConfigDict(
        extra="forbid",
        frozen=True,
        json_schema_extra={"examples": [{"stereo": "sgbm-refined", "print_mode": "solid", "formats": ["stl"]}]},
    )

    stereo: StereoMethod = Field(
        default=StereoMethod.sgbm_refined,
        description="Stereo matcher. Default sgbm-refined: the most accurate method that needs no GPU or weights.",
        examples=["sgbm-refined"],
    )
    completion: CompletionMethod = Field(
        default=CompletionMethod.default,
        description="Surface completion strategy. Default `default` (= terrain): keeps every measured depth and "
        "fills holes smoothly.",
        examples=["default"],
    )
    print_mode: PrintMode = Field(
        default=PrintMode.solid,
        description="How the surface becomes a printable solid. Default solid: a terrain tile with walls and a "
        "flat base, closed by construction; voxel is the study's voxel repair.",
        examples=["solid"],
    )
    print_size_mm: float = Field(
        default=120.0,
        ge=10.0,
        le=1000.0,
        description="Longest horizontal side of the print, mm. Default 120 mm fits common 200 mm beds with margin; "
        "10 mm is about the smallest legible relief on a 0.4 mm nozzle.",
    )
    base_thickness_mm: float = Field(
        default=3.0,
        ge=0.5,
        le=50.0,
        description="Thickness of the flat base under the lowest point, mm. Default 3 mm: stiff enough not to "
        "warp in PLA.",
    )
    vertical_exaggeration: float = Field(
        default=1.0,
        ge=0.1,
        le=10.0,
        description="Factor applied to heights above the base. Default 1: true relief, so shapes compare.",
    )
    formats: list[OutputFormat] = Field(
        default_factory=lambda: [OutputFormat.stl, OutputFormat.obj, OutputFormat.threemf],
        min_length=1,
        description="Printable mesh formats to write. Default all three: STL for slicers, OBJ and 3MF keep the "
        "observed/inferred colours.",
    )
    max_disparity: int | None = Field(
        default=None,
        gt=0,
        le=1024,
        description="Upper bound of the disparity search, pixels. Default none: derived from the calibration and "
        "the depth range.",
    )
    depth_min_m: float = Field(default=0.05, gt=0, description="Nearest depth kept, metres. Default 0.05 (the study).")
    depth_max_m: float = Field(
        default=10.0,
        gt=0,
        description="Farthest depth kept, metres. Default 10 (the study: beyond it Navcam depth error exceeds 1 m); "
        f"raw rover frames default to {RAW_FRAMES_DEPTH_MAX_M:g} when it is not set.",
    )
    voxel_resolution: int = Field(
        default=220,
        ge=32,
        le=512,
        description="Voxel route: cells along the longest side. Default 220 (the study); below 32 relief is lost, "
        "above 512 memory grows past a worker's share.",
    )
    raft_iters: int | None = Field(
        default=None,
        ge=1,
        le=64,
        description="RAFT-Stereo GRU iterations. Default none: the checkpoint's own (32; realtime 7).",
    )

    @field_validator("formats")
    @classmethod
    def _unique_formats(cls, v: list[OutputFormat]) -> list[OutputFormat]:
        return list(dict.fromkeys(v))

    @model_validator(mode="after")
    def _depth_range(self) -> JobOptions:
        if self.depth_max_m <= self.depth_min_m:
            raise ValueError("depth_max_m must exceed depth_min_m")
        return self

    def for_raw_frames(self) -> JobOptions:
        """Return these options for raw rover frames: ``depth_max_m`` defaults to 25 m when not set."""
        if "depth_max_m" in self.model_fields_set:
            return self
        return self.model_copy(update={"depth_max_m": RAW_FRAMES_DEPTH_MAX_M})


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
