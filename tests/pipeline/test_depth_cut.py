"""The depth cut of metric stereo (depth_cut.py): kept points within the print tolerance, explicit ranges honoured."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from services.worker.pipeline import run, synth
from services.worker.pipeline.depth_cut import metric_depth_cut
from services.worker.pipeline.params import DEFAULT_PARAMS
from services.worker.pipeline.run import RunContext, RunInput
from shared.errors import NoValidDepthError
from shared.schemas import STUDY_CALIBRATION, JobOptions
from tests.pipeline.mosaic.test_points import rover_rig

TOLERANCE_MM = DEFAULT_PARAMS.mosaic.print_tolerance_mm


@pytest.fixture(scope="module")
def scene() -> synth.SyntheticScene:
    return synth.make_scene(1, calib=STUDY_CALIBRATION.rescaled(320, 240))


def _sigma_along_rays(depth: np.ndarray, sigma_d: np.ndarray, scene: synth.SyntheticScene) -> np.ndarray:
    """z²·σ_d/(f·B) stretched by each pixel's ray length, written out independently of the module."""
    c = scene.calib
    v, u = np.mgrid[0 : depth.shape[0], 0 : depth.shape[1]]
    ray = np.sqrt(((u - c.cx) / c.fx) ** 2 + ((v - c.cy) / c.fy) ** 2 + 1.0)
    return np.asarray(depth.astype(np.float64) ** 2 * sigma_d / (c.fx * c.baseline_m) * ray)


def _ground_extent(points: np.ndarray, up: np.ndarray) -> float:
    """Longest side (1st–99th percentile) of the points' footprint on the ground ⟂ ``up``, metres."""
    up = up / np.linalg.norm(up)
    forward = np.array([0.0, 0.0, 1.0]) - up[2] * up
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    xy = np.column_stack([points @ right, points @ forward])
    lo, hi = np.percentile(xy, [1.0, 99.0], axis=0)
    return float(np.max(hi - lo))


def test_feature_metric_depth_cut_keeps_every_point_the_print_can_show_and_no_other(
    scene: synth.SyntheticScene,
) -> None:
    rng = np.random.default_rng(7)
    sigma_d = rng.uniform(0.1, 0.6, scene.depth_gt.shape).astype(np.float32)  # per pixel, as a matcher gives
    cut_depth, info = metric_depth_cut(scene.depth_gt, sigma_d, scene.calib, scene.up, 120.0, DEFAULT_PARAMS)
    valid = np.isfinite(scene.depth_gt)
    kept = np.isfinite(cut_depth)
    assert np.array_equal(cut_depth[kept], scene.depth_gt[kept])
    sigma = _sigma_along_rays(scene.depth_gt, sigma_d, scene)
    # No kept point's range sigma at print scale exceeds the tolerance ...
    scale = info["scale_mm_per_m"]
    assert (sigma[kept] * scale <= TOLERANCE_MM * (1 + 1e-9)).all()
    # ... and every valid point within it is kept: the cut is the tolerance, not a fixed depth.
    assert np.array_equal(kept, valid & (sigma * scale <= TOLERANCE_MM * (1 + 1e-9)))
    assert 0.05 < kept.sum() / valid.sum() < 0.95 and info["depth_max_m"] < float(np.nanmax(scene.depth_gt))
    # The print scale is the print's side over what is kept, measured on the ground plane.
    c = scene.calib
    v, u = np.nonzero(kept)
    z = scene.depth_gt[kept].astype(np.float64)
    points = np.column_stack([(u - c.cx) / c.fx * z, -(v - c.cy) / c.fy * z, z])
    assert scale == pytest.approx(120.0 / _ground_extent(points, scene.up), rel=0.05)


def test_feature_a_smaller_print_keeps_more_of_the_far_field(scene: synth.SyntheticScene) -> None:
    sigma_d = np.full(scene.depth_gt.shape, 0.1, dtype=np.float32)
    small = metric_depth_cut(scene.depth_gt, sigma_d, scene.calib, scene.up, 40.0, DEFAULT_PARAMS)[1]
    large = metric_depth_cut(scene.depth_gt, sigma_d, scene.calib, scene.up, 120.0, DEFAULT_PARAMS)[1]
    assert small["depth_max_m"] > large["depth_max_m"] and small["kept_fraction"] > large["kept_fraction"]


def test_exception_a_print_too_large_for_the_rig_says_what_to_change(scene: synth.SyntheticScene) -> None:
    # 320 px and a 24 cm baseline: 1.9 cm range sigma at 2 m, 1.1 mm on a 120 mm print of that ground.
    sigma_d = np.full(scene.depth_gt.shape, 0.25, dtype=np.float32)
    with pytest.raises(NoValidDepthError, match="depth_max_m"):
        metric_depth_cut(scene.depth_gt, sigma_d, scene.calib, scene.up, 120.0, DEFAULT_PARAMS)


def test_feature_camera_models_cut_the_single_pair_job_by_the_tolerance_unless_depth_max_is_set(
    scene: synth.SyntheticScene, tmp_path: Path
) -> None:
    models, _ = rover_rig(scene)
    job = RunInput(scene.left, scene.right, camera_models=models)
    report = run.reconstruct(job, RunContext(JobOptions(formats=["stl"]), tmp_path / "tolerance"))
    cut = report.depth_cut
    assert cut is not None and cut.by == "print_tolerance" and report.printable.watertight
    assert cut.max_sigma_m is not None and cut.scale_mm_per_m is not None
    assert cut.max_sigma_m * cut.scale_mm_per_m <= TOLERANCE_MM * (1 + 1e-9)
    depth = np.load(tmp_path / "tolerance" / "depth.npy")
    assert np.nanmax(depth) <= cut.depth_max_m
    # An explicit depth_max_m beyond the tolerance's reach is the cut: the far field comes back, up to it.
    far = 0.5 * (cut.depth_max_m + float(np.nanmax(scene.depth_gt)))
    report = run.reconstruct(job, RunContext(JobOptions(formats=["stl"], depth_max_m=far), tmp_path / "explicit"))
    assert report.depth_cut is not None and report.depth_cut.by == "depth_range"
    assert report.depth_cut.depth_max_m == far and report.options.depth_max_m == far
    depth = np.load(tmp_path / "explicit" / "depth.npy")
    assert cut.depth_max_m < np.nanmax(depth) < far
