"""The Celery contract: task payloads of the job service, validated by the API and re-validated by the worker.

``TaskPayload`` is the message of ``marsprint.reconstruct`` (one job: one pair, several pairs, or
a DEM); ``PairTaskPayload`` the message of one ``marsprint.pair`` task of a multi-pair job.  Both
are sent as ``model_dump(mode="json")``; stored input names are fixed shapes
(:func:`is_input_name`), so no client text becomes a storage key.
"""

from __future__ import annotations

import re
from uuid import UUID

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from shared.schemas.options import MAX_PAIRS_CEILING, StatedOptions
from shared.schemas.service import INPUT_NAMES, JobKind, RoverPairsSource, RoverSource

#: Stored names of multi-pair uploads, camera models and DEMs: ``pair03_left.png``,
#: ``left_model.json``, ``pair00_right_model.lbl``, ``dem.tif`` (fixed shapes, no client text).
_INPUT_NAME = re.compile(
    r"^(pair\d{2}_)?((left|right)\.(png|jpg|tif)|calibration\.json|(left|right)_model\.(json|lbl))$|^dem\.tif$"
)


def is_input_name(name: str) -> bool:
    """Return True for a name uploaded inputs may be stored under (``INPUT_NAMES``, pair, model, DEM names)."""
    match = _INPUT_NAME.match(name)
    if name in INPUT_NAMES:
        return True
    return bool(match) and (not name.startswith("pair") or int(name[4:6]) < MAX_PAIRS_CEILING)


def pair_input_name(index: int | None, name: str) -> str:
    """Return the stored name of ``name`` (``left.png``, ``right_model.lbl``…) of pair ``index`` (None: one pair)."""
    stored = name if index is None else f"pair{index:02d}_{name}"
    if not is_input_name(stored):
        raise ValueError(f"{stored!r} is not a stored input name")
    return stored


class PairInputs(BaseModel):
    """Stored input names of one uploaded pair (see ``is_input_name``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    left: str = Field(description="Stored name of the left image.")
    right: str = Field(description="Stored name of the right image.")
    calibration: str | None = Field(default=None, description="Stored name of the calibration JSON.")
    left_model: str | None = Field(default=None, description="Stored name of the left camera model.")
    right_model: str | None = Field(default=None, description="Stored name of the right camera model.")

    @field_validator("left", "right", "calibration", "left_model", "right_model")
    @classmethod
    def _fixed_name(cls, v: str | None) -> str | None:
        if v is not None and not is_input_name(v):
            raise ValueError(f"{v!r} is not a stored input name")
        return v

    @model_validator(mode="after")
    def _models_paired(self) -> PairInputs:
        if (self.left_model is None) != (self.right_model is None):
            raise ValueError("a pair has camera models for both eyes or for neither")
        return self


class TaskInputs(PairInputs):
    """Stored input names of an upload job: one pair (the fields), or ``pairs``, or a ``dem``."""

    left: str | None = Field(default=None, description="Stored name of the left image (one-pair uploads).")  # type: ignore[assignment]
    right: str | None = Field(default=None, description="Stored name of the right image.")  # type: ignore[assignment]
    pairs: list[PairInputs] | None = Field(default=None, description="Every pair of a multi-pair upload.")
    dem: str | None = Field(default=None, description="Stored name of an uploaded DEM.")

    @model_validator(mode="after")
    def _one_kind(self) -> TaskInputs:
        kinds = [self.left is not None and self.right is not None, self.pairs is not None, self.dem is not None]
        if sum(kinds) != 1 or (self.left is None) != (self.right is None):
            raise ValueError("inputs name one pair (left and right), several pairs, or one DEM")
        return self


class TaskPayload(BaseModel):
    """What the API sends the worker (``model_dump(mode="json")``; the worker re-validates)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    job_id: UUID = Field(description="The job's id.")
    kind: JobKind
    options: StatedOptions
    inputs: TaskInputs | None = None
    source: RoverSource | RoverPairsSource | None = None

    @model_validator(mode="after")
    def _inputs_match_kind(self) -> TaskPayload:
        if self.kind is JobKind.upload and self.inputs is None:
            raise ValueError("an upload job needs inputs")
        if self.kind is JobKind.rover and self.source is None:
            raise ValueError("a rover job needs a source")
        if self.kind is JobKind.dem and (self.inputs is None or self.inputs.dem is None):
            raise ValueError("a DEM job needs a stored DEM")
        return self

    @property
    def multi_pair(self) -> bool:
        """True for a job of several pairs (a Celery group of ``marsprint.pair`` + ``marsprint.fuse``)."""
        return isinstance(self.source, RoverPairsSource) or (self.inputs is not None and self.inputs.pairs is not None)


class PairTaskPayload(BaseModel):
    """The message of one ``marsprint.pair`` task: one pair of a multi-pair job (re-validated by the worker)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    job_id: UUID = Field(description="The job's id.")
    index: int = Field(ge=0, lt=MAX_PAIRS_CEILING, description="The pair's position in the job.")
    options: StatedOptions
    source: RoverSource | None = Field(default=None, description="The rover pair (one clock).")
    inputs: PairInputs | None = Field(default=None, description="The uploaded pair's stored names.")

    @model_validator(mode="after")
    def _one_origin(self) -> PairTaskPayload:
        if (self.source is None) == (self.inputs is None):
            raise ValueError("a pair task names a rover pair or an uploaded pair")
        return self

    @property
    def label(self) -> str:
        """``sclk <clock>`` or ``upload pair <n>`` (shown on the job record)."""
        return f"sclk {self.source.sclk}" if self.source is not None else f"upload pair {self.index}"
