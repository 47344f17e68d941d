"""``GET /v1/limits``: what this deployment accepts, so clients (the web page) copy nothing.

Built on each request from the process ``Settings`` (byte and pixel limits) and the shared
schemas (option bounds and defaults from ``JobOptions``, calibration keys from ``Calibration``,
rover fields from ``RoverSource``, image kinds, stage names), so a changed setting or a new
option reaches every client without an edit.  The models live here because only this route
answers with them.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from pydantic import BaseModel, ConfigDict, Field

from services.api.app.deps import SettingsDep
from services.api.app.errors import error_response
from shared.config import Settings
from shared.schemas import IMAGE_KINDS, JOB_STAGES, Calibration, JobOptions, RoverPairsSource, RoverSource

router = APIRouter(prefix="/v1", tags=["limits"])


class FieldLimits(BaseModel):
    """What one request field accepts, read from its JSON Schema (bounds in the field's unit)."""

    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "examples": [
                {
                    "types": ["number"],
                    "required": False,
                    "nullable": False,
                    "default": 120.0,
                    "minimum": 10.0,
                    "maximum": 1000.0,
                    "description": "Longest horizontal side of the print, mm.",
                }
            ]
        },
    )

    types: list[str] = Field(description="JSON types accepted (`number`, `integer`, `string`, `array`, ...).")
    required: bool = Field(description="The field must be sent.")
    nullable: bool = Field(default=False, description="`null` is accepted (means: let the service choose).")
    default: Any = Field(default=None, description="Value used when the field is left out.")
    minimum: float | None = Field(default=None, description="Smallest accepted value (inclusive).")
    maximum: float | None = Field(default=None, description="Largest accepted value (inclusive).")
    exclusive_minimum: float | None = Field(default=None, description="Values must exceed this.")
    exclusive_maximum: float | None = Field(default=None, description="Values must stay below this.")
    choices: list[str] | None = Field(default=None, description="Accepted values (of each item, for a list).")
    min_items: int | None = Field(default=None, description="Fewest items of a list.")
    pattern: str | None = Field(default=None, description="Regular expression a string must match.")
    description: str = Field(default="", description="What the field means.")


class UploadLimits(BaseModel):
    """Byte and pixel limits of an upload (``MARSPRINT_*`` settings of this deployment)."""

    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "examples": [
                {
                    "max_upload_bytes": 52428800,
                    "max_image_pixels": 16000000,
                    "max_work_pixels": 1400000,
                    "max_calibration_bytes": 65536,
                    "max_json_body_bytes": 65536,
                    "image_media_types": {"png": "image/png", "jpg": "image/jpeg", "tif": "image/tiff"},
                }
            ]
        },
    )

    max_upload_bytes: int = Field(description="Largest accepted image file, bytes (each eye).")
    max_image_pixels: int = Field(description="Largest accepted image, pixels (each eye, from its header).")
    max_work_pixels: int = Field(description="Images above this pixel count are downscaled before matching.")
    max_calibration_bytes: int = Field(description="Largest calibration JSON, bytes.")
    max_json_body_bytes: int = Field(description="Largest JSON request body (rover jobs), bytes.")
    image_media_types: dict[str, str] = Field(
        description="Accepted image kinds, extension → media type (sniffed from the bytes, not the name)."
    )
    max_request_bytes: int = Field(default=0, description="Largest multipart request (every pair together), bytes.")
    max_camera_model_bytes: int = Field(default=0, description="Largest camera model (JSON or PDS3 label), bytes.")


class PairLimits(BaseModel):
    """Limits of multi-pair jobs (several rover clocks, every pair at a position, several uploads)."""

    model_config = ConfigDict(frozen=True, json_schema_extra={"examples": [{"max_pairs_per_job": 32}]})

    max_pairs_per_job: int = Field(description="Most stereo pairs one job fuses; more are refused `too_many_pairs`.")


class DeploymentLimits(BaseModel):
    """Everything a client needs to check a request before sending it; the API stays authoritative."""

    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "examples": [
                {
                    "upload": UploadLimits.model_config["json_schema_extra"]["examples"][0],  # type: ignore[index]
                    "stages": list(JOB_STAGES),
                    "options": {"print_size_mm": FieldLimits.model_config["json_schema_extra"]["examples"][0]},  # type: ignore[index]
                    "calibration": {},
                    "rover_source": {},
                    "api_key_required": False,
                }
            ]
        },
    )

    upload: UploadLimits = Field(description="Byte and pixel limits of an upload.")
    stages: list[str] = Field(description="Stages every job reports, in order (rover jobs report more first).")
    options: dict[str, FieldLimits] = Field(description="Job options (`JobOptions`): bounds, choices, defaults.")
    calibration: dict[str, FieldLimits] = Field(description="Keys of a calibration JSON and their bounds.")
    rover_source: dict[str, FieldLimits] = Field(description="Fields naming a rover pair.")
    rover_pairs_source: dict[str, FieldLimits] = Field(
        default_factory=dict, description="Fields naming several rover pairs of one sol (a multi-pair job)."
    )
    pairs: PairLimits | None = Field(default=None, description="Limits of multi-pair jobs.")
    api_key_required: bool = Field(description="Job routes need an `X-API-Key` header.")


def _resolve(schema: dict[str, Any], defs: dict[str, Any]) -> dict[str, Any]:
    ref = schema.get("$ref")
    if ref is None:
        return schema
    return {**defs[ref.rsplit("/", 1)[-1]], **{k: v for k, v in schema.items() if k != "$ref"}}


def field_limits(model: type[BaseModel], defaults: dict[str, Any] | None = None) -> dict[str, FieldLimits]:
    """Read every field's constraints from ``model``'s JSON Schema.

    Parameters
    ----------
    model : pydantic model class
        ``JobOptions``, ``Calibration``, ``RoverSource``.
    defaults : dict, optional
        ``model().model_dump(mode="json")`` where the model has a default for every field
        (factory defaults do not appear in the schema).
    """
    schema = model.model_json_schema()
    defs = schema.get("$defs", {})
    required = set(schema.get("required", []))
    limits = {}
    for name, raw in schema["properties"].items():
        prop = _resolve(raw, defs)
        branches = [_resolve(b, defs) for b in prop.get("anyOf", [prop])]
        typed = [b for b in branches if b.get("type") != "null"]
        found: dict[str, Any] = {}
        for branch in typed:
            items = _resolve(branch.get("items", {}), defs)
            for key, value in (
                ("minimum", branch.get("minimum")),
                ("maximum", branch.get("maximum")),
                ("exclusive_minimum", branch.get("exclusiveMinimum")),
                ("exclusive_maximum", branch.get("exclusiveMaximum")),
                ("choices", branch.get("enum") or items.get("enum")),
                ("min_items", branch.get("minItems")),
                ("pattern", branch.get("pattern")),
            ):
                if value is not None:
                    found.setdefault(key, value)
        default = (defaults or {}).get(name, prop.get("default"))
        limits[name] = FieldLimits(
            types=[str(b.get("type", "string")) for b in typed],
            required=name in required,
            nullable=len(typed) < len(branches),
            default=None if name in required else default,
            description=str(prop.get("description", "")),
            **found,
        )
    return limits


def deployment_limits(settings: Settings) -> DeploymentLimits:
    """Build the limits document from the settings and the shared schemas."""
    return DeploymentLimits(
        upload=UploadLimits(
            max_upload_bytes=settings.max_upload_bytes,
            max_image_pixels=settings.max_image_pixels,
            max_work_pixels=settings.max_work_pixels,
            max_calibration_bytes=settings.max_calibration_bytes,
            max_json_body_bytes=settings.max_json_body_bytes,
            image_media_types=dict(IMAGE_KINDS),
            max_request_bytes=settings.max_request_bytes,
            max_camera_model_bytes=settings.max_camera_model_bytes,
        ),
        stages=list(JOB_STAGES),
        options=field_limits(JobOptions, JobOptions().model_dump(mode="json")),
        calibration=field_limits(Calibration),
        rover_source=field_limits(RoverSource),
        rover_pairs_source=field_limits(RoverPairsSource),
        pairs=PairLimits(max_pairs_per_job=settings.max_pairs_per_job),
        api_key_required=bool(settings.api_keys),
    )


@router.get(
    "/limits",
    response_model=DeploymentLimits,
    summary="Deployment limits",
    responses={500: error_response("Unexpected server error (no details are exposed).")},
)
def read_limits(settings: SettingsDep) -> DeploymentLimits:
    """Upload limits, option bounds and defaults, calibration keys and stage names (no key needed)."""
    return deployment_limits(settings)
