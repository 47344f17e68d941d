"""The metrics report of one job (``metrics.json``, ``GET /v1/jobs/{id}/metrics``): its typed schema.

Owned here so the worker (which builds it, ``services/worker/pipeline/report.py``) and the API
(which returns it and documents it in the spec) share one contract.  Sections declare every
figure the pipeline writes; a metric function may add figures (``extra="allow"``), which are
kept.  Non-finite figures are written as ``null``.

Version 2 renamed ``printable.mode`` → ``printable.print_mode`` and ``approximate`` →
``approximate_camera_model`` (also no longer repeated inside ``source``).
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from shared.schemas import Calibration, CompletionMethod, JobOptions, PrintMode, StereoMethod

#: Bump when the layout of the report changes incompatibly.
REPORT_SCHEMA_VERSION = 2


def _section(description: str, example: dict[str, Any]) -> ConfigDict:
    # Sections keep figures a metric function adds beyond the declared ones.
    return ConfigDict(extra="allow", frozen=True, json_schema_extra={"description": description, "examples": [example]})


_CALIBRATION = {"fx": 452.67, "fy": 452.67, "cx": 320.0, "cy": 240.0, "baseline_m": 0.2432, "width": 640, "height": 480}
_FIDELITY = {
    "chamfer": 0.009, "accuracy": 0.005, "completeness": 0.004, "coverage": 0.99, "novelty": 0.13, "tau": 0.166,
    "diagonal": 16.6,
}  # fmt: skip
_STAGE = {"seconds": 0.108, "peak_rss_mb": 137.9}


def _f(description: str, **kwargs: Any) -> Any:
    return Field(description=description, **kwargs)


class InputReport(BaseModel):
    """The pair as given and as matched."""

    model_config = _section(
        "The pair as given and as matched.",
        {"width": 640, "height": 480, "work_width": 640, "work_height": 480, "calibration": _CALIBRATION,
         "calibration_assumed": False},
    )  # fmt: skip

    width: int = _f("Input width, pixels.")
    height: int = _f("Input height, pixels.")
    work_width: int = _f("Width matching ran at (downscaled above the deployment's work-pixel limit).")
    work_height: int = _f("Height matching ran at.")
    calibration: Calibration = _f("Calibration at the working size.")
    calibration_assumed: bool = _f("No calibration was given: the study's camera was assumed (sizes not metric).")


class LearnedRunReport(BaseModel):
    """What a learned matcher did."""

    model_config = _section(
        "What a learned matcher did (absent for classical matchers).",
        {"method": "raftstereo-realtime", "device": "cuda:0", "seconds": 0.21, "bands": 1, "iterations": 7,
         "mixed_precision": True, "weights": "raftstereo-realtime.pth"},
    )  # fmt: skip

    method: str = _f("Network: raftstereo-middlebury, raftstereo-realtime, psmnet or mccnn.")
    device: str = _f("Torch device it ran on.")
    seconds: float = _f("Network wall time, seconds.")
    bands: int | None = _f("Row bands the frame was split into.", default=None)
    weights: str | None = _f("Checkpoint file name.", default=None)
    iterations: int | None = _f("RAFT-Stereo GRU iterations.", default=None)
    mixed_precision: bool | None = _f("RAFT-Stereo float16 autocast.", default=None)
    max_disparity: int | None = _f("Search range, pixels (psmnet, mccnn).", default=None)


class StereoReport(BaseModel):
    """The matcher and the study's ground-truth-free disparity metrics."""

    model_config = _section(
        "The matcher and the study's ground-truth-free disparity metrics.",
        {"method": "sgbm-refined", "valid_disparity_fraction": 0.93, "reprojection_valid_fraction": 0.93,
         "photometric_error": 0.0082, "edge_alignment": 0.0071, "median_disparity_px": 41.75,
         "disparity_gradient": 0.125, "valid_depth_fraction": 0.926, "median_depth_m": 2.63},
    )  # fmt: skip

    method: StereoMethod = _f("Matcher used.")
    learned: LearnedRunReport | None = _f("Learned matchers only: what the network run did.", default=None)
    valid_disparity_fraction: float | None = _f("Pixels with a valid (> 0) disparity.", default=None)
    reprojection_valid_fraction: float | None = _f("Pixels whose match lands inside the right image.", default=None)
    photometric_error: float | None = _f("Mean |left − warped right| grey error, 0..1.", default=None)
    edge_alignment: float | None = _f("Disparity edges away from image edges (lower is better).", default=None)
    median_disparity_px: float | None = _f("Median valid disparity, pixels.", default=None)
    disparity_gradient: float | None = _f("Median disparity gradient, pixels per pixel.", default=None)
    valid_depth_fraction: float | None = _f("Pixels with a depth inside the depth range.", default=None)
    median_depth_m: float | None = _f("Median valid depth, metres.", default=None)


class CloudReport(BaseModel):
    """The cleaned visible point cloud."""

    model_config = _section("The cleaned visible point cloud.", {"visible_points": 6878})

    visible_points: int = _f("Points after down-sampling and outlier removal.")


class FidelityReport(BaseModel):
    """Chamfer-family distances of a mesh against points (the study's appendix)."""

    model_config = _section(
        "Chamfer-family distances of a mesh against reference points, in bbox-diagonal units (the study's "
        "appendix).",
        _FIDELITY,
    )

    chamfer: float | None = _f("Accuracy + completeness.", default=None)
    accuracy: float | None = _f("Mean distance mesh → reference.", default=None)
    completeness: float | None = _f("Mean distance reference → mesh.", default=None)
    coverage: float | None = _f("Reference points within τ of the mesh.", default=None)
    novelty: float | None = _f("Mesh samples farther than τ from the reference (invented surface).", default=None)
    tau: float | None = _f("τ, in the reference's units.", default=None)
    diagonal: float | None = _f("Reference bbox diagonal, its units.", default=None)


class CompletionReport(FidelityReport):
    """The completed surface: fidelity to the visible cloud, topology, inferred share."""

    model_config = _section(
        "The completed surface: fidelity to the visible cloud, topology, inferred share.",
        {**_FIDELITY, "method": "terrain", "vertices": 77022, "faces": 152928, "components": 1, "lcc": 1.0,
         "inferred_vertex_fraction": 0.034},
    )  # fmt: skip

    method: CompletionMethod = _f("Completion method used (``default`` resolved).")
    vertices: int = _f("Vertices of the completed mesh.")
    faces: int = _f("Faces of the completed mesh.")
    components: int = _f("Connected face components.")
    lcc: float = _f("Faces in the largest component / all faces.")
    inferred_vertex_fraction: float = _f("Vertices farther than τ from any visible point.")


class RepairDeviation(BaseModel):
    """How far the printable solid moved the measured geometry."""

    model_config = _section(
        "How far the printable solid moved the measured geometry, millimetres.",
        {"mean_mm": 0.032, "p95_mm": 0.081, "max_mm": 5.53, "within_0_5mm": 0.9989, "n_measured": 74381},
    )

    mean_mm: float = _f("Mean distance of measured vertices to the print surface, mm.")
    p95_mm: float = _f("95th percentile, mm.")
    max_mm: float = _f("Largest, mm.")
    within_0_5mm: float = _f("Measured vertices within half a nozzle width (0.5 mm).")
    n_measured: int = _f("Measured vertices compared.")


class PrintableReport(BaseModel):
    """The printable solid."""

    model_config = _section(
        "The printable solid.",
        {"print_mode": "solid", "watertight": True, "volume_mm3": 88459.1, "bbox_mm": [120.0, 100.1, 10.1],
         "components": 1, "vertices": 87203, "faces": 174402, "inferred_fraction": 0.42, "lcc": 1.0,
         "winding_consistent": True, "euler_number": 2,
         "repair_deviation": {"mean_mm": 0.032, "p95_mm": 0.081, "max_mm": 5.53, "within_0_5mm": 0.9989,
                              "n_measured": 74381}},
    )  # fmt: skip

    print_mode: PrintMode = _f("Printable route used.")
    watertight: bool = _f("Closed, consistently wound, a valid volume.")
    volume_mm3: float = _f("Enclosed volume, mm³.")
    bbox_mm: list[float] = _f("Extent along x, y, z, mm.")
    components: int = _f("Connected components.")
    vertices: int = _f("Vertices of the printable mesh.")
    faces: int = _f("Faces of the printable mesh.")
    inferred_fraction: float = _f("Area fraction of the terrain top that is inferred.")
    lcc: float = _f("Faces in the largest component / all faces.")
    winding_consistent: bool = _f("Every edge is traversed once in each direction.")
    euler_number: int = _f("V − E + F (2 for one closed genus-0 solid).")
    repair_deviation: RepairDeviation = _f("How far the solid moved the measured geometry.")
    footprint: str | None = _f("Solid route: the footprint printed (measured, rectangle, disc, bbox, region).",
                               default=None)  # fmt: skip
    measured_fraction: float | None = _f("Area fraction of the terrain top that is measured (1 − inferred).",
                                         default=None)  # fmt: skip
    sigma_top_mm: dict[str, float | None] | None = _f(
        "DEM prints: height sigma of the top at print scale, mm ({mean, p95}).", default=None
    )
    sigma_top_cm: dict[str, float | None] | None = _f(
        "DEM prints: height sigma of the top, real centimetres ({mean, p95}).", default=None
    )


class GroundTruthReport(BaseModel):
    """Errors against known geometry."""

    model_config = _section(
        "Errors against known geometry (synthetic scenes, Middlebury).",
        {"disparity": {"valid": 0.93, "mae_both_valid": 0.21, "bad_1": 0.04}, "surface": _FIDELITY},
    )

    disparity: dict[str, float | None] | None = _f("Middlebury scores of the disparity, pixels.", default=None)
    surface: FidelityReport | None = _f("Completed surface against the true one.", default=None)


class RectificationReport(BaseModel):
    """Raw rover frames rectified with their camera models."""

    model_config = _section(
        "Raw rover frames rectified with their camera models.",
        {"residuals": {"median_abs_dy_px": 0.12, "matches": 1850}, "calibration": _CALIBRATION,
         "rotation_cam_to_rover": [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
         "left_model": {"kind": "CAHVORE"}, "right_model": {"kind": "CAHVORE"}},
    )  # fmt: skip

    residuals: dict[str, Any] = _f("Feature-match row offsets of the rectified pair.")
    calibration: Calibration = _f("Rectified pinhole calibration.")
    rotation_cam_to_rover: list[list[float]] | None = _f(
        "Rectified-left camera → rover frame rotation; null when the models carry no rover frame.", default=None
    )
    left_model: dict[str, Any] = _f("Left camera model as read.")
    right_model: dict[str, Any] = _f("Right camera model as read.")


class DepthCutReport(BaseModel):
    """How far a pair with camera models (metric depths) was trusted."""

    model_config = _section(
        "Pairs with camera models only: the depth cut, from the print tolerance unless depth_max_m was set.",
        {"by": "print_tolerance", "depth_min_m": 0.05, "depth_max_m": 14.2, "print_tolerance_mm": 0.5,
         "scale_mm_per_m": 9.8, "max_sigma_m": 0.051, "kept_fraction": 0.71, "print_scale_mm_per_m": 10.4,
         "max_sigma_print_mm": 0.53},
    )  # fmt: skip

    by: Literal["print_tolerance", "depth_range"] = _f(
        "``print_tolerance`` (the range σ at print scale) or ``depth_range`` (the user's depth_max_m)."
    )
    depth_min_m: float = _f("Nearest depth kept, metres.")
    depth_max_m: float = _f("Farthest depth kept, metres (the tolerance cut: the farthest pixel it kept).")
    print_tolerance_mm: float | None = _f("Largest 1-σ range error kept at print scale, mm.", default=None)
    scale_mm_per_m: float | None = _f(
        "Print mm per metre the cut assumed: the print size over the kept points' ground extent.", default=None
    )
    max_sigma_m: float | None = _f("Largest 1-σ range error kept, metres.", default=None)
    kept_fraction: float | None = _f("Pixels with a valid depth that the cut kept.", default=None)
    print_scale_mm_per_m: float | None = _f(
        "Print mm per metre of the print as made (its footprint may be smaller than the kept extent).", default=None
    )
    max_sigma_print_mm: float | None = _f("Largest 1-σ range error kept, at the print's own scale, mm.", default=None)


class StageResources(BaseModel):
    """One stage's wall time and peak resident memory."""

    model_config = _section("One stage's wall time and peak resident memory.", _STAGE)

    seconds: float = _f("Wall time, seconds.")
    peak_rss_mb: float = _f("Largest resident memory seen during the stage, MiB.")


class ResourcesReport(BaseModel):
    """Per-stage and whole-job time and memory."""

    model_config = _section(
        "Per-stage and whole-job time and memory.",
        {"stages": {"stereo": _STAGE}, "total_seconds": 0.9, "peak_rss_mb": 380.2},
    )

    stages: dict[str, StageResources] = _f("Stages in the order they ran.")
    total_seconds: float = _f("Whole job, seconds.")
    peak_rss_mb: float = _f("Largest resident memory of any stage, MiB.")


class MosaicPairReport(BaseModel):
    """One pair of a multi-view job: its points and stereo figures."""

    model_config = _section(
        "One pair of a multi-view job.",
        {"pair_id": "702014201", "points": 210000, "frame": "rover(site=17,drive=1064)",
         "stereo": {"valid_disparity_fraction": 0.81, "median_sigma_px": 0.21, "median_sigma_m": 0.012}},
    )  # fmt: skip

    pair_id: str = _f("Name of the pair within the job (its spacecraft clock or upload index).")
    points: int = _f("Measured points kept within the print tolerance.")
    frame: str = _f("Frame its points were measured in.")
    stereo: dict[str, Any] = _f("Matcher figures: valid fraction, median σ_d (px) and range σ (m), tolerance cut.")
    source: dict[str, Any] | None = _f("Provenance of the pair.", default=None)


class MosaicFailureReport(BaseModel):
    """A pair that failed and was skipped."""

    model_config = _section(
        "A pair that failed and was skipped.",
        {"pair_id": "702014384", "code": "no_texture", "detail": "left image is nearly uniform"},
    )

    pair_id: str = _f("Name of the pair.")
    code: str = _f("Error code of its failure.")
    detail: str = _f("Why it failed.")


class MosaicReport(BaseModel):
    """Multi-view terrain: the pairs fused, the DEM, how well it is measured and how pairs agree."""

    model_config = _section(
        "Multi-view jobs only: the pairs fused into one DEM, its measurement and the pairs' agreement.",
        {"frame": "rover(site=17,drive=1064)", "cell_m": 0.05, "measured_fraction_top": 0.9,
         "sigma_top_mean_mm": 0.2, "sigma_top_p95_mm": 0.45, "sigma_top_mean_cm": 1.1, "sigma_top_p95_cm": 2.9,
         "overlap_disagreement_median_m": 0.03, "overlap_disagreement_p95_m": 0.12, "pairs": [], "failures": []},
    )  # fmt: skip

    pairs: list[MosaicPairReport] = _f("The pairs fused, in job order.")
    failures: list[MosaicFailureReport] = _f("Pairs that failed and were skipped.", default_factory=list)
    frame: str = _f("The common frame of the DEM (rover of one site/drive, a site, or a camera).")
    cell_m: float = _f("DEM cell size, metres.")
    dem_shape: list[int] = _f("DEM rows, columns.")
    scale_mm_per_m: float = _f(
        "Print millimetres per metre over the whole fused DEM (the print's own scale follows its footprint)."
    )
    measured_fraction_top: float | None = _f(
        "Measured share of the print top (of the DEM's data cells until the DEM is printed).", default=None
    )
    sigma_top_mean_mm: float | None = _f("Mean 1-σ height of the print top at print scale, mm.", default=None)
    sigma_top_p95_mm: float | None = _f("95th percentile 1-σ height of the print top at print scale, mm.", default=None)
    sigma_top_mean_cm: float | None = _f("Mean 1-σ height of the print top, real centimetres.", default=None)
    sigma_top_p95_cm: float | None = _f("95th percentile 1-σ height of the print top, real centimetres.", default=None)
    dem_measured_fraction: float | None = _f(
        "Measured share of the fused DEM's data cells (measured + filled interior holes).", default=None
    )
    overlap_cells: int = _f("Cells measured by two pairs or more.", default=0)
    overlap_disagreement_median_m: float | None = _f("Median |h_a − h_b| over overlap cells, metres.", default=None)
    overlap_disagreement_p95_m: float | None = _f(
        "95th percentile |h_a − h_b| over overlap cells, metres.", default=None
    )


class MetricsReport(BaseModel):
    """Everything one job measured: inputs, each stage's figures, provenance and resources."""

    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "examples": [
                {
                    "schema_version": REPORT_SCHEMA_VERSION,
                    "stereo": {"method": "sgbm-refined", "valid_disparity_fraction": 0.93},
                    "printable": {"print_mode": "solid", "watertight": True},
                }
            ]
        },
    )

    schema_version: int = _f("Layout version of the report.", default=REPORT_SCHEMA_VERSION)
    options: JobOptions = _f("The options the job ran with (raw frames: their depth cut is in depth_cut).")
    input: InputReport | None = _f("The pair as given and as matched (absent for DEM prints).", default=None)
    stereo: StereoReport | None = _f("Matcher and disparity metrics (absent for DEM prints).", default=None)
    cloud: CloudReport | None = _f("The visible point cloud (absent for DEM prints).", default=None)
    completion: CompletionReport | None = _f("The completed surface (absent for DEM prints).", default=None)
    dem: dict[str, Any] | None = _f(
        "DEM prints only (a fused or uploaded DEM): shape, cell_m, origin_m, frame, data_fraction, "
        "measured_fraction, sigma_m {mean, p95}, samples.",
        default=None,
    )
    printable: PrintableReport = _f("The printable solid.")
    artifacts: list[str] = _f("Files the job wrote.")
    notes: list[str] = _f("What a reader must know (inferred regions, assumed calibration).")
    source: dict[str, Any] | None = _f("Provenance: mission, sol, sclk, camera, image ids.", default=None)
    credit: str | None = _f("Image credit for rover frames.", default=None)
    approximate_camera_model: bool | None = _f(
        "Rover frames: true when a nominal camera model stood in for a missing one.", default=None
    )
    approximate_reason: str | None = _f("Why the camera model is approximate.", default=None)
    rectification: RectificationReport | None = _f("Raw frames only: their rectification.", default=None)
    depth_cut: DepthCutReport | None = _f("Raw frames only: how far their metric depths were trusted.", default=None)
    ground_truth: GroundTruthReport | None = _f("Known geometry only: errors against it.", default=None)
    scene: dict[str, Any] | None = _f("Synthetic scenes only: the scene's parameters.", default=None)
    mosaic: MosaicReport | None = _f("Multi-view jobs only: the pairs fused and the DEM's quality.", default=None)
    resources: ResourcesReport = _f("Time and memory per stage.")

    def to_json(self) -> dict[str, Any]:
        """Return the report as written to ``metrics.json`` (sections that do not apply are left out)."""
        return self.model_dump(mode="json", exclude_unset=True)
