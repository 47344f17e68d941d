"""What a user may set for one reconstruction: the job options and the calibration.

Owns :class:`JobOptions` (every user-settable default and bound, with the reason for each),
:class:`Calibration` (pinhole + baseline, and its loaders), the method and format enums they use
(``StereoMethod``, ``CompletionMethod``, ``PrintMode``, ``OutputFormat``, ``Footprint``), the print
``Region``, the study's fixed calibration and the ceiling on pairs per job.  Shared by the API,
the worker, the CLI and the pipeline; the job service's own contract (requests, job records,
task payloads) is :mod:`shared.schemas.service`.
"""

from __future__ import annotations

import math
from enum import StrEnum
from typing import Annotated, Any

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PlainSerializer,
    ValidationError,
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


class Footprint(StrEnum):
    """Which part of the ground the print covers."""

    #: the outline follows the well-measured cells (every piece >= 10 % of the largest, joined by
    #: a base-level plinth; holes kept as inferred, outline smoothed); walls follow it, concave allowed
    measured = "measured"
    #: the largest axis-aligned rectangle inside the data that is >= 90 % measured
    rectangle = "rectangle"
    #: the largest disc about the measured centroid that is >= 90 % measured
    disc = "disc"
    #: the bounding rectangle of the data (the tile of earlier releases)
    bbox = "bbox"
    #: the rectangle ``JobOptions.region`` names, metres in the job's frame
    region = "region"


def _finite_number(v: float) -> float:
    """Refuse NaN and infinities (the field validator of Region's bounds and Calibration's numbers)."""
    if not math.isfinite(v):
        raise ValueError("must be a finite number")
    return v


class Region(BaseModel):
    """A print region: east/north bounds in metres, in the job's frame.

    The frame is the one the terrain is gridded in: the rover or site frame's ground axes for
    rover pairs with camera models (e = right/east, n = forward/north), the robust ground frame
    of an uploaded pair (x right, y forward, origin at the ground's robust centroid), or a
    GeoTIFF's projected coordinates.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, json_schema_extra={"examples": [
        {"e_min": -4.0, "e_max": 4.0, "n_min": 1.0, "n_max": 9.0}]})  # fmt: skip

    e_min: float = Field(description="West (left) bound, metres.")
    e_max: float = Field(description="East (right) bound, metres.")
    n_min: float = Field(description="South (near) bound, metres.")
    n_max: float = Field(description="North (far) bound, metres.")

    _finite = field_validator("e_min", "e_max", "n_min", "n_max")(_finite_number)

    @model_validator(mode="after")
    def _ordered(self) -> Region:
        if not (self.e_max > self.e_min and self.n_max > self.n_min):
            raise ValueError("a region needs e_max > e_min and n_max > n_min")
        return self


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

    _finite = field_validator("fx", "fy", "cx", "cy", "baseline_m", "doffs")(_finite_number)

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


#: Most pairs one job may name, whatever ``Settings.max_pairs_per_job`` says (bounds stored names).
#: Here rather than with the service's models so that ``Settings`` can bound by it without
#: building them (the CLI loads the settings but none of the HTTP contract).
MAX_PAIRS_CEILING = 64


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
        description="Farthest depth kept, metres. Default 10 (the study: beyond it Navcam depth error exceeds 1 m) "
        "for pairs without camera models. With camera models (depths metric) and this left unset, the print "
        "tolerance sets the cut instead: a point is kept while its range sigma at print scale is within it "
        "(report: depth_cut); set, it is the farthest depth kept and the tolerance cut is off.",
    )
    voxel_resolution: int = Field(
        default=220,
        ge=32,
        le=512,
        description="Voxel route: cells along the longest side. Default 220 (the study); below 32 relief is lost, "
        "above 512 memory grows past a worker's share.",
    )
    footprint: Footprint = Field(
        default=Footprint.measured,
        description="Which ground the print covers. Default measured: the outline follows the well-measured "
        "terrain (walls follow it, concave allowed), so the top is measurement, not fill (a rover view's "
        "bounding tile was 42 % flat fill); rectangle and disc are the largest such shapes >= 90 % measured, "
        "bbox the bounding tile, region the `region` bounds.",
        examples=["measured"],
    )
    region: Region | None = Field(
        default=None,
        description="Print region (e/n bounds, metres, the job's frame); required with footprint=region and "
        "only then. Default none.",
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

    @model_validator(mode="after")
    def _region_with_footprint(self) -> JobOptions:
        if self.footprint is Footprint.region and self.region is None:
            raise ValueError("footprint=region needs a region (e_min, e_max, n_min, n_max)")
        if self.region is not None and self.footprint is not Footprint.region:
            raise ValueError("a region is given only with footprint=region")
        return self

    def stated_depth_max_m(self) -> float | None:
        """``depth_max_m`` when the user set it, else None (pairs with camera models: the tolerance cut)."""
        return self.depth_max_m if "depth_max_m" in self.model_fields_set else None


def _stated_fields(options: JobOptions) -> dict[str, Any]:
    return options.model_dump(mode="json", exclude_unset=True)


#: ``JobOptions`` in a task message or a stored job record: only the fields the user set are
#: written, so after re-validation the defaults that depend on the input still apply (``depth_max_m``
#: of pairs with camera models, :meth:`JobOptions.stated_depth_max_m`).
StatedOptions = Annotated[JobOptions, PlainSerializer(_stated_fields, return_type=dict)]
