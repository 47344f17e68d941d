"""Pydantic schemas shared by the API, the worker and the pipeline: one family, imported from here.

Two modules by concern: :mod:`~shared.schemas.options` (what a user may set for one
reconstruction: ``JobOptions``, ``Calibration`` and their enums) and
:mod:`~shared.schemas.service` (the job service's contract: ``JobCreate``/``JobUpload``,
``JobPublic``, …) and :mod:`~shared.schemas.tasks` (the Celery messages: ``TaskPayload``,
``PairTaskPayload``).  The metrics report is :mod:`shared.report`.  Task payloads are
sent as ``model_dump(mode="json")`` and re-validated with ``model_validate`` on the worker side.
"""

from typing import TYPE_CHECKING, Any

from shared.schemas.options import (
    MAX_PAIRS_CEILING,
    STUDY_CALIBRATION,
    Calibration,
    CompletionMethod,
    Footprint,
    JobOptions,
    OutputFormat,
    PrintMode,
    Region,
    StatedOptions,
    StereoMethod,
)

if TYPE_CHECKING:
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
        PairProgress,
        ReadyStatus,
        RoverCamera,
        RoverMission,
        RoverPairsSource,
        RoverSource,
    )
    from shared.schemas.tasks import (
        PairInputs,
        PairTaskPayload,
        TaskInputs,
        TaskPayload,
        is_input_name,
        pair_input_name,
    )

#: The job service's names, imported on first use: the CLI and the pipeline need only the
#: options, and building the HTTP contract's models would cost every process start ~20 ms.
_LAZY_MODULES = {
    "shared.schemas.service": (
        "ARTIFACT_MEDIA_TYPES", "GPU_STEREO_METHODS", "IMAGE_KINDS", "INPUT_NAMES", "JOB_STAGES",
        "ArtifactLink", "ErrorResponse", "HealthStatus", "JobCreate", "JobKind",
        "JobLinks", "JobPublic", "JobsPage", "JobStatus", "JobUpload", "PairProgress", "ReadyStatus",
        "RoverCamera", "RoverMission", "RoverPairsSource", "RoverSource",
    ),
    "shared.schemas.tasks": (
        "PairInputs", "PairTaskPayload", "TaskInputs", "TaskPayload", "is_input_name", "pair_input_name",
    ),
}  # fmt: skip
_LAZY = {name: module for module, names in _LAZY_MODULES.items() for name in names}


def __getattr__(name: str) -> Any:
    """Return a service or task name, importing its module on first use (PEP 562)."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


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
    "MAX_PAIRS_CEILING",
    "JobCreate",
    "JobKind",
    "JobLinks",
    "JobOptions",
    "JobPublic",
    "JobStatus",
    "JobUpload",
    "JobsPage",
    "OutputFormat",
    "PairInputs",
    "PairProgress",
    "PairTaskPayload",
    "PrintMode",
    "ReadyStatus",
    "Region",
    "RoverCamera",
    "RoverMission",
    "RoverPairsSource",
    "RoverSource",
    "STUDY_CALIBRATION",
    "StatedOptions",
    "StereoMethod",
    "TaskInputs",
    "TaskPayload",
    "is_input_name",
    "pair_input_name",
]
