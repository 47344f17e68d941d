"""The whole job: ``reconstruct(job, ctx)`` chains the stages and returns the typed metrics report.

This module owns stage order, progress and cancellation at stage boundaries, timing and the
output directory; every computation lives in a stage module, the report in
:mod:`~services.worker.pipeline.report`.  It does no network or file input: the worker layer
(the Celery task, the CLI) loads or fetches the pair and hands in frames plus calibration or
camera models (:class:`RunInput`), with the parameters, deployment limits and callbacks of one
run (:class:`RunContext`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from services.worker.pipeline import completion, depth_cut, export, printable, report, stereo
from services.worker.pipeline.learned.runtime import LearnedConfig
from services.worker.pipeline.params import DEFAULT_PARAMS, PipelineParams
from services.worker.pipeline.progress import CancelFn, ProgressFn, never_cancel, no_progress
from services.worker.pipeline.report import GroundTruth
from services.worker.pipeline.resources import StageClock
from shared.errors import CancelledError, InputError
from shared.report import MetricsReport
from shared.schemas import STUDY_CALIBRATION, Calibration, JobOptions

if TYPE_CHECKING:
    from services.worker.pipeline.camera import CameraModel
    from services.worker.pipeline.rectify import RectifiedPair

__all__ = ["GroundTruth", "RunContext", "RunInput", "reconstruct"]

#: Progress fraction reached when each stage starts.
_STAGE_START = {
    "rectification": 0.0,
    "inputs": 0.02,
    "stereo": 0.05,
    "depth": 0.45,
    "completion": 0.5,
    "printable": 0.7,
    "export": 0.85,
    "metrics": 0.9,
    "preview": 0.95,
}


@dataclass(frozen=True)
class RunInput:
    """One job's stereo pair, what is known about its cameras, and where it came from.

    Attributes
    ----------
    left, right : (H, W) or (H, W, 3) uint8/uint16
        The frames as decoded: a rectified pair, or raw frames when ``camera_models`` is given.
    calibration : Calibration or None
        Rectified pinhole calibration; None (without camera models) assumes the study's fixed
        camera rescaled to the image (reported as ``calibration_assumed``: depths not metric).
    camera_models : (CameraModel, CameraModel) or None
        CAHV/CAHVOR/CAHVORE models of raw frames: the pair is rectified first.
    up : (3,) float64 or None
        Ground up direction in the camera frame; from the models' rover frame, else estimated.
    source : dict or None
        Provenance (mission, sol, sclk, image ids, camera) for the report and file headers.
    ground_truth : GroundTruth or None
        Known geometry: the report gains a ``ground_truth`` section.
    scene : dict or None
        Synthetic scene parameters, copied into the report.
    """

    left: np.ndarray
    right: np.ndarray
    calibration: Calibration | None = None
    camera_models: tuple[CameraModel, CameraModel] | None = None
    up: np.ndarray | None = None
    source: dict[str, Any] | None = None
    ground_truth: GroundTruth | None = None
    scene: dict[str, Any] | None = None


@dataclass(frozen=True)
class RunContext:
    """Everything one run is given besides its pair: choices, knobs, limits and callbacks.

    Attributes
    ----------
    options : JobOptions
        The user's choices.
    out_dir : Path
        Created if missing; receives the files of the README's output layout.
    params : PipelineParams
        Numerical knobs of every stage.
    max_work_pixels : int or None
        Deployment limit: downscale above it before matching (None: match at the input size).
    learned : LearnedConfig
        Weights and device of the learned matchers.
    progress, should_cancel : callables
        ``progress(stage, fraction)``; ``should_cancel()`` is asked at every stage boundary.
    """

    options: JobOptions
    out_dir: Path
    params: PipelineParams = DEFAULT_PARAMS
    max_work_pixels: int | None = None
    learned: LearnedConfig = field(default_factory=LearnedConfig)
    progress: ProgressFn = no_progress
    should_cancel: CancelFn = never_cancel

    def begin(self, stage: str) -> None:
        """Stop here if the job was cancelled, else report that ``stage`` starts."""
        if self.should_cancel():
            raise CancelledError(f"job cancelled before stage '{stage}'", stage=stage)
        self.progress(stage, _STAGE_START[stage])


def reconstruct(job: RunInput, ctx: RunContext) -> MetricsReport:
    """Run every stage on one pair, write the artifacts into ``ctx.out_dir``, return the report.

    Returns
    -------
    MetricsReport
        Also written to ``ctx.out_dir / "metrics.json"``.

    Raises
    ------
    PipelineError
        A stage refused the input (the subclass names why); ``CancelledError`` when cancelled.
    """
    ctx.out_dir.mkdir(parents=True, exist_ok=True)
    clock, params = StageClock(), ctx.params
    job, options, rectified = _rectified(job, ctx, clock)
    with _stage(ctx, clock, "inputs"):
        h0, w0 = job.left.shape[:2]
        calib = job.calibration or STUDY_CALIBRATION.rescaled(w0, h0)
        grey_l, grey_r, prepared = stereo.prepare_pair(
            job.left, job.right, calib, params.inputs, max_work_pixels=ctx.max_work_pixels
        )
        work_calib = prepared or calib
    # Camera models make depths metric: unless depth_max_m is set, the print tolerance cuts the far field.
    tolerance = rectified is not None and options.stated_depth_max_m() is None
    depth_range = (options.depth_min_m, math.inf if tolerance else options.depth_max_m)
    with _stage(ctx, clock, "stereo"):
        match = stereo.match_pair(
            grey_l, grey_r, options.stereo, params.stereo, calib=work_calib,
            max_disparity=_scaled_max_disparity(options.max_disparity, grey_l.shape[1], w0),
            depth_range_m=depth_range, iters=options.raft_iters, learned=ctx.learned, learned_params=params.learned,
            with_sigma=tolerance,  # only the tolerance cut uses the per-pixel sigma
        )  # fmt: skip
    with _stage(ctx, clock, "depth"):
        depth = completion.depth_from_disparity(match.disparity, work_calib)
        depth = np.where((depth > depth_range[0]) & (depth < depth_range[1]), depth, np.nan).astype(np.float32)
        cut = None
        if tolerance:
            depth, cut = depth_cut.metric_depth_cut(
                depth, match.sigma_px, work_calib, job.up, options.print_size_mm, params
            )  # fmt: skip
            depth_range = (depth_range[0], float(np.nextafter(cut["depth_max_m"], math.inf)))
    with _stage(ctx, clock, "completion"):
        cloud_params = params.cloud.model_copy(update={"depth_min_m": depth_range[0], "depth_max_m": depth_range[1]})
        fills = params.completion
        if cut is not None:
            fills = fills.model_copy(update={"terrain_max_extrapolation": fills.terrain_max_extrapolation_past_cut})
        completed = completion.complete_surface(depth, work_calib, options.completion, fills, cloud_params)
    with _stage(ctx, clock, "printable"):
        printed = printable.make_printable(
            completed.mesh, options.print_mode, params.printing, up=job.up, print_size_mm=options.print_size_mm,
            base_thickness_mm=options.base_thickness_mm, vertical_exaggeration=options.vertical_exaggeration,
            voxel_resolution=options.voxel_resolution, footprint=options.footprint, region=options.region,
        )  # fmt: skip
    with _stage(ctx, clock, "export"):
        header = report.provenance_lines(job.source, options)
        files = export.PrintableFiles(printed.mesh, options.formats, header, report.file_metadata(header))
        artifacts = export.write_job_artifacts(
            ctx.out_dir, match.disparity, depth, completed.visible_points, completed.mesh, files
        )  # fmt: skip
    with _stage(ctx, clock, "metrics"):
        stages = report.StageOutputs(
            grey_l, grey_r, work_calib, job.calibration is None, match, depth_range, completed, printed, rectified, cut
        )
        sections = report.measure(job, options, params.metrics, stages, (w0, h0))
    with _stage(ctx, clock, "preview"):
        from services.worker.pipeline import preview

        title = report.preview_title(options, job.source)
        inferred = sections["printable"]["inferred_fraction"]  # measured once, for the legend
        preview.render_preview(printed.mesh, ctx.out_dir / "preview.png", title=title, inferred_fraction=inferred)
    result = report.assemble(sections, [*artifacts, "preview.png"], clock.report())
    report.write(ctx.out_dir / "metrics.json", result)
    ctx.progress("done", 1.0)
    return result


def _stage(ctx: RunContext, clock: StageClock, name: str) -> Any:
    ctx.begin(name)
    return clock.stage(name)


def _rectified(
    job: RunInput, ctx: RunContext, clock: StageClock
) -> tuple[RunInput, JobOptions, tuple[RectifiedPair, tuple[CameraModel, CameraModel]] | None]:
    # Raw frames with camera models: rectify, orient by the rover frame.
    if job.camera_models is None:
        return job, ctx.options, None
    if job.calibration is not None:
        raise InputError("give either a calibration or camera models, not both")
    from services.worker.pipeline import rectify

    with _stage(ctx, clock, "rectification"):
        pair = rectify.rectify_pair(job.left, job.right, *job.camera_models, params=ctx.params.rectify)
    rotation = pair.rotation_cam_to_rover
    up = job.up if rotation is None else rover_up_in_print_camera(np.asarray(rotation, dtype=np.float64))
    rectified_job = RunInput(
        pair.left, pair.right, pair.calib, None, up, job.source, job.ground_truth, job.scene
    )
    return rectified_job, ctx.options, (pair, job.camera_models)


def _scaled_max_disparity(max_disparity: int | None, work_width: int, input_width: int) -> int | None:
    # The user states the bound at the input resolution; matching may run downscaled.
    if max_disparity is None:
        return None
    return max(16, math.ceil(max_disparity * work_width / input_width))


def rover_up_in_print_camera(rotation_cam_to_rover: np.ndarray) -> np.ndarray:
    """Return the up direction in the pipeline's camera frame (x right, y up, z forward).

    ``rotation_cam_to_rover`` (3, 3) maps vision-convention camera vectors (x right, y down,
    z forward) to the rover frame, whose z axis points DOWN (JPL convention), so up is −z.
    """
    up_cam_vision = rotation_cam_to_rover.T @ np.array([0.0, 0.0, -1.0])
    return np.array([up_cam_vision[0], -up_cam_vision[1], up_cam_vision[2]])
