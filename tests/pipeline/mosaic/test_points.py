"""One pair's points with range sigma, in its camera frame (uploads) or the rover frame (camera models)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from services.worker.pipeline.camera.model import ROVER_NAV_FRAME, CameraModel
from services.worker.pipeline.geometry.dem import FramePoints, jpl_to_enu
from services.worker.pipeline.mosaic import pair_points, reconstruct_mosaic
from services.worker.pipeline.mosaic.points import tolerance_cut
from services.worker.pipeline.params import DEFAULT_PARAMS
from services.worker.pipeline.run import RunContext, RunInput
from services.worker.pipeline.synth import SyntheticScene, make_scene
from shared.errors import MosaicFrameError, NoValidDepthError
from shared.schemas import STUDY_CALIBRATION, JobOptions

SMALL = STUDY_CALIBRATION.rescaled(320, 240)


@pytest.fixture(scope="module")
def scene() -> SyntheticScene:
    return make_scene(1, calib=SMALL)


def _ctx(tmp_path: Path, **options: object) -> RunContext:
    return RunContext(options=JobOptions(**options), out_dir=tmp_path)  # type: ignore[arg-type]


def rover_rig(scene: SyntheticScene, mast_m: float = 1.5) -> tuple[tuple[CameraModel, CameraModel], np.ndarray]:
    """Linear CAHV models of the scene's rectified rig in a rover frame (x forward, y right, z down).

    Returns the models and the (3, 3) matrix whose rows are the rover axes in camera coordinates.
    """
    up = scene.up / np.linalg.norm(scene.up)
    down = -up
    forward = np.array([0.0, 0.0, 1.0]) - up[2] * up
    forward /= np.linalg.norm(forward)
    right = np.cross(down, forward)
    axes = np.vstack([forward, right, down])  # camera (x right, y up, z fwd) vector v → rover axes @ v
    a, hs, vs = axes @ [0.0, 0.0, 1.0], axes @ [1.0, 0.0, 0.0], axes @ [0.0, -1.0, 0.0]
    c = scene.calib
    centre = np.array([0.0, 0.0, -mast_m])

    def model(shift: float) -> CameraModel:
        return CameraModel(
            "CAHV", c=centre + shift * hs, a=a, h=c.fx * hs + c.cx * a, v=c.fy * vs + c.cy * a,
            width=c.width, height=c.height, frame=ROVER_NAV_FRAME,
        )  # fmt: skip

    return (model(0.0), model(c.baseline_m)), axes


def test_an_upload_stays_in_its_camera_ground_frame(scene: SyntheticScene, tmp_path: Path) -> None:
    job = RunInput(scene.left, scene.right, calibration=scene.calib, up=scene.up)
    fp = pair_points(job, _ctx(tmp_path), pair_id="up1")
    assert fp.frame == "camera" and fp.pair_id == "up1"
    assert fp.points.shape[0] > 1000 and (fp.sigma > 0).all()
    assert fp.camera_center[2] > 1.0  # the camera sits above its ground plane
    # Ground up is +u: the terrain lies within a metre of the fitted plane, the camera above it.
    assert np.percentile(np.abs(fp.points[:, 2]), 95) < 1.0
    # An upload keeps the job's depth range (no camera models: the print tolerance does not apply).
    depth = np.linalg.norm(fp.points - fp.camera_center, axis=1)
    assert "tolerance_cut" not in fp.info and depth.max() < 10.0 * 1.5


def test_sigma_grows_with_range_as_z_squared(scene: SyntheticScene, tmp_path: Path) -> None:
    job = RunInput(scene.left, scene.right, calibration=scene.calib, up=scene.up)
    fp = pair_points(job, _ctx(tmp_path), pair_id="a")
    r = np.linalg.norm(fp.points - fp.camera_center, axis=1)
    near, far = r < np.percentile(r, 20), r > np.percentile(r, 80)
    ratio = np.median(fp.sigma[far]) / np.median(fp.sigma[near])
    assert ratio > 0.5 * (np.median(r[far]) / np.median(r[near])) ** 2


def test_camera_models_put_points_in_the_rover_frame_on_the_true_surface(scene: SyntheticScene, tmp_path: Path) -> None:
    models, axes = rover_rig(scene)
    source = {"site": 3, "drive": "120", "rover_xyz": [1.0, 2.0, -0.5], "rover_attitude": [1.0, 0.0, 0.0, 0.0]}
    job = RunInput(scene.left, scene.right, camera_models=models, source=source)
    fp = pair_points(job, _ctx(tmp_path), pair_id="702014201")
    assert fp.frame == "rover(site=3,drive=120)"
    assert fp.info["rover_xyz"] == source["rover_xyz"]
    cut = fp.info["tolerance_cut"]
    assert cut["max_sigma_m"] is not None and fp.sigma.max() <= cut["max_sigma_m"] + 1e-12
    assert np.allclose(fp.camera_center, [0.0, 0.0, 1.5], atol=1e-6)
    # The true surface in the same frame, written independently: rover = C + axes @ camera.
    truth = jpl_to_enu(scene.surface_vertices @ axes.T + np.array([0.0, 0.0, -1.5]))
    dist, idx = cKDTree(truth[:, :2]).query(fp.points[:, :2])
    near = dist < 0.05
    dz = np.abs(fp.points[near, 2] - truth[idx[near], 2])
    assert near.mean() > 0.8 and np.median(dz) < 0.03
    # Forward is +n, up is +u: the points lie ahead of and below the camera.
    assert fp.points.shape[0] > 500 and np.median(fp.points[:, 1]) > 0.3 and np.median(fp.points[:, 2]) < 0.5


def test_a_stated_depth_max_replaces_the_tolerance_cut_of_camera_models(scene: SyntheticScene, tmp_path: Path) -> None:
    models, axes = rover_rig(scene)
    job = RunInput(scene.left, scene.right, camera_models=models)
    axis = jpl_to_enu((axes @ [0.0, 0.0, 1.0])[None, :])[0]  # the optical axis in (e, n, u)

    def depths(fp: FramePoints) -> np.ndarray:
        return np.asarray((fp.points - fp.camera_center) @ axis)

    cut = pair_points(job, _ctx(tmp_path), pair_id="a")
    assert "tolerance_cut" in cut.info
    reach = float(depths(cut).max())
    far = 0.5 * (reach + float(np.nanmax(scene.depth_gt)))
    fp = pair_points(job, _ctx(tmp_path, depth_max_m=far), pair_id="a")
    assert "tolerance_cut" not in fp.info
    assert reach < depths(fp).max() < far  # the far field is back, up to the stated depth


def test_the_tolerance_cut_keeps_what_the_print_can_show() -> None:
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-10, 10, 2000), rng.uniform(0, 20, 2000), np.zeros(2000)])
    sigma = 4e-4 * pts[:, 1] ** 2  # 16 cm at 20 m
    keep, info = tolerance_cut(pts, sigma, 120.0, DEFAULT_PARAMS.mosaic)
    assert (sigma[keep] * info["scale_mm_per_m"] <= 0.5 + 1e-9).all()
    assert 0.2 < info["kept_fraction"] < 1.0
    assert pts[keep, 1].max() < pts[:, 1].max()  # the far, uncertain rows went


def test_reconstruct_mosaic_reports_a_failing_pair_and_prints_the_rest(scene: SyntheticScene, tmp_path: Path) -> None:
    good = RunInput(scene.left, scene.right, calibration=scene.calib, up=scene.up, source={"pair_id": "good"})
    flat = np.full_like(scene.left, 120)
    bad = RunInput(flat, flat, calibration=scene.calib, source={"pair_id": "flat"})
    report = reconstruct_mosaic([good, bad], _ctx(tmp_path, formats=["stl"]))
    assert report.mosaic is not None and report.printable.watertight
    assert [p.pair_id for p in report.mosaic.pairs] == ["good"]
    assert [(f.pair_id, f.code) for f in report.mosaic.failures] == [("flat", "no_texture")]
    assert report.mosaic.measured_fraction_top is not None and report.mosaic.measured_fraction_top > 0.5
    # The top's figures are the print's, and metrics.json is the report returned (written once, complete).
    assert report.mosaic.measured_fraction_top == report.printable.measured_fraction
    assert report.mosaic.sigma_top_p95_mm == report.printable.sigma_top_mm["p95"]
    written = json.loads((tmp_path / "metrics.json").read_text())
    assert written["mosaic"] == report.mosaic.model_dump(mode="json")
    assert (tmp_path / "printable.stl").is_file()
    with pytest.raises(NoValidDepthError, match="no_texture"):
        reconstruct_mosaic([bad], _ctx(tmp_path / "none"))


def test_pairs_of_two_sites_without_positions_fail_with_a_code(scene: SyntheticScene, tmp_path: Path) -> None:
    models, _ = rover_rig(scene)
    jobs = [
        RunInput(scene.left, scene.right, camera_models=models, source={"pair_id": f"s{s}", "site": s, "drive": "1"})
        for s in (17, 18)
    ]
    with pytest.raises(MosaicFrameError) as err:
        reconstruct_mosaic(jobs, _ctx(tmp_path))
    assert err.value.code == "mosaic_frames_incompatible"
    # The same pairs at one site and drive share the rover frame and fuse.
    same = [replace(j, source={**(j.source or {}), "site": 17}) for j in jobs]
    report = reconstruct_mosaic(same, _ctx(tmp_path / "same", formats=["stl"]))
    assert report.mosaic is not None and report.mosaic.frame == "rover(site=17,drive=1)"
    assert report.mosaic.overlap_cells > 0 and report.mosaic.overlap_disagreement_median_m is not None
    assert report.mosaic.overlap_disagreement_median_m < 0.01  # the same pair twice agrees with itself
