"""Pydantic schemas shared by the API, the worker and the pipeline: one family, imported from here.

Two modules by concern: :mod:`~shared.schemas.options` (what a user may set for one
reconstruction: ``JobOptions``, ``Calibration`` and their enums) and
:mod:`~shared.schemas.service` (the job service's contract: ``JobCreate``/``JobUpload``,
``JobPublic``, ``TaskPayload``, …).  The metrics report is :mod:`shared.report`.  Task payloads are
sent as ``model_dump(mode="json")`` and re-validated with ``model_validate`` on the worker side.
"""

from shared.schemas.options import (
    RAW_FRAMES_DEPTH_MAX_M,
    STUDY_CALIBRATION,
    Calibration,
    CompletionMethod,
    Footprint,
    JobOptions,
    OutputFormat,
    PrintMode,
    Region,
    StereoMethod,
)
from shared.schemas.service import (
    ARTIFACT_MEDIA_TYPES,
    GPU_STEREO_METHODS,
    IMAGE_KINDS,
    INPUT_NAMES,
    JOB_STAGES,
    ArtifactLink,
    ErrorResponse,
    HealthStatus,
    JobCreate,
    JobKind,
    JobLinks,
    JobPublic,
    JobsPage,
    JobStatus,
    JobUpload,
    ReadyStatus,
    RoverCamera,
    RoverMission,
    RoverSource,
    TaskInputs,
    TaskPayload,
)

__all__ = [
    "ARTIFACT_MEDIA_TYPES",
    "ArtifactLink",
    "Calibration",
    "CompletionMethod",
    "ErrorResponse",
    "Footprint",
    "GPU_STEREO_METHODS",
    "HealthStatus",
    "IMAGE_KINDS",
    "INPUT_NAMES",
    "JOB_STAGES",
    "JobCreate",
    "JobKind",
    "JobLinks",
    "JobOptions",
    "JobPublic",
    "JobStatus",
    "JobUpload",
    "JobsPage",
    "OutputFormat",
    "PrintMode",
    "RAW_FRAMES_DEPTH_MAX_M",
    "ReadyStatus",
    "Region",
    "RoverCamera",
    "RoverMission",
    "RoverSource",
    "STUDY_CALIBRATION",
    "StereoMethod",
    "TaskInputs",
    "TaskPayload",
]
