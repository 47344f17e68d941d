"""The one error family of marsprint: every code a client can meet, each defined once.

Every error carries a stable machine-readable ``code`` (what clients branch on), a readable
``detail`` and structured fields.  Each class names its own code, and codes are unique across
the family (checked when a class is defined), so a code names exactly one situation.  The
pipeline raises the :class:`PipelineError` branch; the job service raises the rest.  Two places
translate: the API maps errors to HTTP statuses (``services/api/app/errors.py``) and the worker
maps them to a failed job (``services/worker/failures.py``).  A renamed code lists its old
names in ``renamed_from``; the OpenAPI document's changelog is built from them.  This module is
pure Python so the API can import it without the pipeline's heavy dependencies.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from typing import Any, ClassVar

#: Every code of the family → the class that owns it (filled as classes are defined).
ERROR_CODES: dict[str, type[MarsprintError]] = {}
_CODE = re.compile(r"^[a-z][a-z0-9_]*$")


class MarsprintError(Exception):
    """Base of every error marsprint reports on purpose.

    Parameters
    ----------
    detail : str
        Human-readable explanation naming the problem.
    **fields : Any
        Structured context (shapes, values, file names) kept for reports and logs.
    """

    #: Stable machine-readable code; every subclass names its own.
    code: ClassVar[str]
    #: Codes this one replaced (kept so the spec's changelog can map old clients' codes).
    renamed_from: ClassVar[tuple[str, ...]] = ()

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        code = cls.__dict__.get("code")
        if not isinstance(code, str) or not _CODE.match(code):
            raise TypeError(f"{cls.__name__} must name its own code (lower_snake_case), got {code!r}")
        # Redefinition by a module reload replaces the class; anything else must not reuse a name.
        others = [c for c in ERROR_CODES.values() if _path(c) != _path(cls)]
        current = {c.code: c for c in others}
        retired = {old: c for c in others for old in c.renamed_from}
        clash = current.get(code) or retired.get(code)
        if clash is not None:
            raise TypeError(f"{cls.__name__}: code {code!r} is already used by {clash.__name__}")
        for old in cls.__dict__.get("renamed_from", ()):
            # An old code may have been split between several new ones, but never be a live code.
            if old in current:
                raise TypeError(f"{cls.__name__}: old code {old!r} is the live code of {current[old].__name__}")
        ERROR_CODES[code] = cls

    def __init__(self, detail: str, **fields: Any) -> None:
        super().__init__(detail)
        self.detail = detail
        self.fields = fields

    def to_dict(self) -> dict[str, Any]:
        """Return ``{"code", "detail", "fields"}`` with JSON-friendly field values."""
        return {
            "code": self.code,
            "detail": self.detail,
            "fields": {k: _jsonable(v) for k, v in self.fields.items()},
        }

    def __str__(self) -> str:
        return f"{self.code}: {self.detail}"


class PipelineError(MarsprintError):
    """The reconstruction pipeline refused its input or could not finish (base of its errors)."""

    code = "pipeline_error"


def validation_problems(errors: Iterable[Mapping[str, Any]], root: str = "request") -> list[str]:
    """Name every offending field of a pydantic validation error, one ``"loc: msg"`` each.

    Parameters
    ----------
    errors : iterable of mapping
        ``ValidationError.errors()`` (or FastAPI's ``RequestValidationError.errors()``).
    root : str
        Label used when an error has no field location (the object as a whole).
    """
    problems = []
    for err in errors:
        # FastAPI prefixes where the value came from; the field name is what a client can fix.
        loc = [str(p) for p in err.get("loc", ()) if p not in ("body", "query", "path", "form")]
        problems.append(f"{'.'.join(loc) or root}: {err.get('msg', 'invalid')}")
    return problems


def _path(cls: type) -> str:
    return f"{cls.__module__}.{cls.__qualname__}"


def _jsonable(value: Any) -> Any:
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    return str(value)


class InputError(PipelineError):
    """An input file or value is unusable (format, size, content)."""

    code = "invalid_input"


class ImageFormatError(InputError):
    """An image could not be decoded or has an unsupported format."""

    code = "invalid_image"


class ImageTooLargeError(InputError):
    """An image exceeds the configured pixel or byte limits (decompression bombs included)."""

    code = "image_too_large"

    @classmethod
    def check(cls, name: str, width: int, height: int, max_pixels: int) -> None:
        """Raise unless ``width × height`` is within ``max_pixels`` (API header check, worker decoder)."""
        if width * height > max_pixels:
            detail = f"{name} is {width}x{height} = {width * height} pixels; the limit is {max_pixels}"
            raise cls(detail, name=name, width=width, height=height, max_pixels=max_pixels)


class ImageSizeMismatchError(InputError):
    """Left and right images differ in size."""

    code = "image_size_mismatch"


class CalibrationError(InputError):
    """A calibration is missing keys or has non-physical values."""

    code = "invalid_calibration"


class InputShapeError(PipelineError):
    """An array passed to a stage has the wrong shape or dtype."""

    code = "invalid_shape"

    def __init__(
        self,
        detail: str,
        *,
        name: str,
        actual_shape: tuple[int, ...],
        expected_shape: tuple[str | int, ...],
        **fields: Any,
    ) -> None:
        super().__init__(detail, name=name, actual_shape=actual_shape, expected_shape=expected_shape, **fields)
        self.name = name
        self.actual_shape = actual_shape
        self.expected_shape = expected_shape


class NoTextureError(PipelineError):
    """The stereo pair carries too little texture to match (blank, flat or saturated)."""

    code = "no_texture"


class NoValidDepthError(PipelineError):
    """No usable depth survived (all NaN, out of range, or too few points)."""

    code = "no_valid_depth"


class DegenerateGeometryError(PipelineError):
    """Geometry is empty or degenerate (too few points, zero extent, no faces)."""

    code = "degenerate_geometry"


class NotPrintableError(PipelineError):
    """The printable mesh failed its watertightness or volume checks."""

    code = "not_printable"


class StageError(PipelineError):
    """A stage failed for a reason that is not the caller's input."""

    code = "stage_failed"

    def __init__(self, detail: str, *, stage: str, **fields: Any) -> None:
        super().__init__(detail, stage=stage, **fields)
        self.stage = stage


class MissingWeightsError(PipelineError):
    """A learned matcher was asked for but its weights are not configured or not found."""

    code = "raft_weights_missing"


class ExtrasMissingError(MissingWeightsError):
    """Weights or packages that ``scripts/setup_extras.sh`` installs (PSMNet, mccnn, libsgm) are absent."""

    code = "extras_missing"


class InvalidWeightsError(PipelineError):
    """A weights file is unreadable, fails its SHA-256 check, or does not fit the network's layout."""

    code = "invalid_weights"


class CancelledError(PipelineError):
    """The job was cancelled; raised at a stage boundary."""

    code = "cancelled"


class SourceError(PipelineError):
    """A rover image source (NASA raw-image API) failed or answered something unusable."""

    code = "source_error"


class SourceUnreachableError(SourceError):
    """The raw-image API could not be reached (connection refused, DNS, HTTP 5xx after retries)."""

    code = "source_unreachable"


class SourceTimeoutError(SourceError):
    """The raw-image API did not answer within the configured timeout, on every retry."""

    code = "source_timeout"


class SourceMalformedError(SourceError):
    """The raw-image API answered, but not with the JSON, record or image it should have."""

    code = "source_malformed"


class SourceHostNotAllowedError(SourceError):
    """A URL (base, image or redirect target) points at a host outside the allowed list."""

    code = "source_host_not_allowed"


class SourceNotFoundError(SourceError):
    """No image of the requested camera exists at this sol and spacecraft clock."""

    code = "source_not_found"


class NoStereoPartnerError(SourceError):
    """A left image exists at this spacecraft clock, but no right image pairs with it."""

    code = "no_stereo_partner"


class ThumbnailOnlyError(SourceError):
    """Only thumbnails exist at this spacecraft clock: too small to reconstruct from."""

    code = "thumbnail_only"


class CameraModelError(CalibrationError):
    """A CAHV/CAHVOR/CAHVORE camera model is missing, unparsable or non-physical."""

    code = "invalid_camera_model"


class StereoGeometryError(CalibrationError):
    """Two camera models do not form a usable stereo pair (no baseline, eyes swapped, diverging)."""

    code = "invalid_stereo_geometry"


class MosaicFrameError(InputError):
    """Stereo pairs cannot be brought into one frame: other sites or drives without rover positions."""

    code = "mosaic_frames_incompatible"


# --- digital elevation models and print regions --------------------------------------------


class DemError(InputError):
    """An uploaded DEM file is not a readable raster (not a GeoTIFF, truncated, corrupt)."""

    code = "invalid_dem"


class DemBandsError(DemError):
    """A DEM raster has several bands and none is named as the height (an image, not a DEM)."""

    code = "dem_bands_unsupported"


class DemGeoreferenceError(DemError):
    """A DEM raster has no usable georeferencing: no transform, rotated or non-square cells, no scale."""

    code = "dem_not_georeferenced"


class DemNoDataError(DemError):
    """A DEM raster holds no valid height (every cell nodata or non-finite)."""

    code = "dem_no_data"


class DemTooLargeError(DemError):
    """A DEM raster has more cells than the deployment accepts."""

    code = "dem_too_large"


class RegionOutsideDataError(InputError):
    """The requested print region holds no measured terrain (it lies outside the data)."""

    code = "region_outside_data"


# --- the job service: stores, queue, worker --------------------------------------------------


class StorageError(MarsprintError):
    """The artifact store could not read or write (disk full, permissions, bucket unreachable)."""

    code = "artifact_store_error"
    renamed_from = ("storage_error",)


class ArtifactMissingError(StorageError):
    """The artifact store holds no object of that name for the job (never written, or pruned)."""

    code = "artifact_missing"
    renamed_from = ("artifact_not_found",)


class JobStoreUnavailableError(MarsprintError):
    """The job store (Redis) is unreachable; the request may be retried."""

    code = "job_store_unavailable"
    renamed_from = ("store_unavailable",)


class QueueUnavailableError(MarsprintError):
    """The broker did not accept the job; it is recorded as failed, not left queued."""

    code = "queue_unavailable"


class JobTimeoutError(MarsprintError):
    """A job ran past its soft or hard time limit and was stopped."""

    code = "job_timeout"
    renamed_from = ("timeout",)


class ComponentMissingError(MarsprintError):
    """The worker lacks a component the job needs (a package or module absent from its image)."""

    code = "worker_component_missing"
    renamed_from = ("unavailable",)


class InvalidTaskPayloadError(MarsprintError):
    """The queued task message does not describe a job (malformed or from an incompatible API)."""

    code = "invalid_task_payload"
    renamed_from = ("invalid_payload",)


class InternalError(MarsprintError):
    """Unexpected server or worker error; no details are exposed (the logs hold the traceback)."""

    code = "internal_error"


# --- requests to the API ---------------------------------------------------------------------


class InvalidRequestError(MarsprintError):
    """A field is missing, unknown or out of range (each offending field is named)."""

    code = "invalid_request"


class MalformedRequestError(MarsprintError):
    """The request body cannot be parsed at all (broken multipart framing, no boundary)."""

    code = "bad_request"


class UnsupportedContentTypeError(MarsprintError):
    """The request body is neither multipart/form-data nor application/json."""

    code = "unsupported_content_type"


class UploadTooLargeError(MarsprintError):
    """The request body or one of its parts exceeds its byte limit."""

    code = "upload_too_large"


class UnauthorizedError(MarsprintError):
    """An API key is required and none (or an unknown one) was sent."""

    code = "unauthorized"


class QuotaExceededError(MarsprintError):
    """The API key already has as many unfinished jobs as its quota allows."""

    code = "quota_exceeded"


class TooManyPairsError(InvalidRequestError):
    """A multi-pair job names (or its position holds) more stereo pairs than ``max_pairs_per_job``."""

    code = "too_many_pairs"


class CameraModelRequiredError(InputError):
    """A pair of a multi-pair job has no camera model and none can be substituted (no common frame)."""

    code = "camera_model_required"


class RoverPositionAmbiguousError(InputError):
    """``all_at_position`` without ``sclk`` on a sol the rover stood at several positions (each is named)."""

    code = "rover_position_ambiguous"


class AllPairsFailedError(PipelineError):
    """Every pair of a multi-pair job failed (the detail names each pair's code)."""

    code = "all_pairs_failed"


class JobNotFoundError(MarsprintError):
    """No job has that id (unknown, malformed, expired, or another key's)."""

    code = "job_not_found"


class UnknownArtifactError(MarsprintError):
    """The name is not on the fixed artifact list."""

    code = "unknown_artifact"


class ArtifactNotProducedError(MarsprintError):
    """A valid artifact name the succeeded job did not produce (a format it was not asked for)."""

    code = "artifact_not_produced"
    renamed_from = ("artifact_not_found",)


class JobNotSucceededError(MarsprintError):
    """Artifacts and metrics exist only once a job succeeded."""

    code = "job_not_succeeded"


class JobFinishedError(MarsprintError):
    """A job in a final state cannot be cancelled."""

    code = "job_finished"


class PathNotFoundError(MarsprintError):
    """No route or page file at that path."""

    code = "not_found"


class MethodNotAllowedError(MarsprintError):
    """The path exists but not with that HTTP method (``Allow`` names the methods it has)."""

    code = "method_not_allowed"


class HttpError(MarsprintError):
    """Any other HTTP-level refusal by the web framework (the status says which)."""

    code = "http_error"
