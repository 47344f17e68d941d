"""The whole job (run.py) on a small synthetic Mars scene: invariants, not golden files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from services.worker.pipeline import run, synth
from services.worker.pipeline.run import RunContext, RunInput
from shared.errors import CancelledError, InputError
from shared.report import MetricsReport
from shared.schemas import STUDY_CALIBRATION, CompletionMethod, JobOptions, OutputFormat, PrintMode


@pytest.fixture(scope="module")
def scene() -> synth.SyntheticScene:
    return synth.make_scene(1, calib=STUDY_CALIBRATION.rescaled(320, 240))


def _truth(scene: synth.SyntheticScene) -> run.GroundTruth:
    return run.GroundTruth(scene.disparity_gt, scene.surface_vertices, scene.surface_faces)


def test_feature_reconstruct_scores_against_truth(scene: synth.SyntheticScene, tmp_path: Path) -> None:
    stages: list[tuple[str, float]] = []
    job = RunInput(scene.left, scene.right, scene.calib, up=scene.up, ground_truth=_truth(scene))
    report = run.reconstruct(job, RunContext(JobOptions(), tmp_path, progress=lambda s, f: stages.append((s, f))))
    fractions = [f for _, f in stages]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    # The file is the typed report, and reads back as one.
    assert MetricsReport.model_validate(on_disk) == report
    assert on_disk["printable"] == report.to_json()["printable"]
    assert on_disk["printable"]["print_mode"] == "solid"
    assert on_disk["printable"]["watertight"] is True
    assert on_disk["input"]["calibration_assumed"] is False
    gt = on_disk["ground_truth"]
    # Our refined SGBM on a clean synthetic pair: sub-pixel disparity, nearly everything valid.
    assert gt["disparity"]["mae_both_valid"] < 0.5
    assert gt["disparity"]["valid"] > 0.9
    # The completed surface lies on the true one (Chamfer in bbox diagonals).
    assert gt["surface"]["chamfer"] < 0.03
    assert gt["surface"]["coverage"] > 0.7
    mesh = trimesh.load(tmp_path / "printable.stl")
    assert mesh.is_watertight and mesh.volume > 0
    disparity = np.load(tmp_path / "disparity.npy")
    assert disparity.shape == scene.left.shape and disparity.dtype == np.float32
    assert set(on_disk["artifacts"]) >= {"printable.stl", "printable.obj", "printable.3mf", "preview.png"}


def test_feature_formats_and_voxel_route(scene: synth.SyntheticScene, tmp_path: Path) -> None:
    options = JobOptions(
        completion=CompletionMethod.poisson, print_mode=PrintMode.voxel, formats=[OutputFormat.stl],
        voxel_resolution=96,
    )
    report = run.reconstruct(RunInput(scene.left, scene.right, scene.calib, up=scene.up), RunContext(options, tmp_path))
    assert (tmp_path / "printable.stl").exists()
    assert not (tmp_path / "printable.obj").exists()
    assert report.printable.watertight is True
    assert report.completion.method is CompletionMethod.poisson


def test_feature_missing_calibration_is_reported(scene: synth.SyntheticScene, tmp_path: Path) -> None:
    report = run.reconstruct(RunInput(scene.left, scene.right), RunContext(JobOptions(formats=["stl"]), tmp_path))
    assert report.input.calibration_assumed is True
    assert any("not metric" in note for note in report.notes)


def test_exception_cancel_stops_at_a_stage_boundary(scene: synth.SyntheticScene, tmp_path: Path) -> None:
    seen: list[str] = []

    def should_cancel() -> bool:
        return "completion" in seen

    with pytest.raises(CancelledError) as err:
        run.reconstruct(
            RunInput(scene.left, scene.right, scene.calib),
            RunContext(JobOptions(), tmp_path, progress=lambda s, f: seen.append(s), should_cancel=should_cancel),
        )
    assert err.value.fields["stage"] == "printable"
    assert not (tmp_path / "printable.stl").exists()


def test_smoke_work_pixel_limit_downscales_matching(scene: synth.SyntheticScene, tmp_path: Path) -> None:
    ctx = RunContext(JobOptions(formats=[OutputFormat.stl]), tmp_path, max_work_pixels=160 * 120)
    report = run.reconstruct(RunInput(scene.left, scene.right, scene.calib, up=scene.up), ctx)
    assert (report.input.width, report.input.height) == (320, 240)
    assert (report.input.work_width, report.input.work_height) == (160, 120)
    assert report.printable.watertight is True


def test_exception_calibration_and_camera_models_are_exclusive(scene: synth.SyntheticScene, tmp_path: Path) -> None:
    job = RunInput(scene.left, scene.right, scene.calib, camera_models=(object(), object()))
    with pytest.raises(InputError, match="not both"):
        run.reconstruct(job, RunContext(JobOptions(), tmp_path))


def test_feature_a_stated_depth_max_is_told_from_the_default() -> None:
    # Pairs with camera models cut by the print tolerance unless the user states depth_max_m.
    assert JobOptions().stated_depth_max_m() is None and JobOptions().depth_max_m == 10.0
    assert JobOptions(depth_max_m=10.0).stated_depth_max_m() == 10.0


def test_feature_raw_frames_are_rectified_then_reconstructed(tmp_path: Path) -> None:
    from tests.pipeline.rectify.helpers import cahvor, render, rotation

    left_model = cahvor(np.zeros(3), np.eye(3), (242.0, 177.5), (0.0, 0.03, -0.01))
    right_model = cahvor(np.array([0.3, 0.004, 0.01]), rotation(0.4, -1.5, 0.6), (237.0, 183.0), (0.0, 0.025, 0.004))
    job = RunInput(render(left_model), render(right_model), camera_models=(left_model, right_model))
    stages: list[str] = []
    ctx = RunContext(JobOptions(formats=["stl"]), tmp_path, progress=lambda s, f: stages.append(s))
    report = run.reconstruct(job, ctx)
    assert stages[0] == "rectification" and "rectification" in report.resources.stages
    assert report.rectification is not None and report.rectification.left_model["type"] == "CAHVOR"
    assert report.approximate_camera_model is False
    # Raw frames are cut by the print tolerance, as the report's depth_cut says.
    assert report.depth_cut is not None and report.depth_cut.by == "print_tolerance"
    assert report.printable.watertight is True and report.input.calibration_assumed is False


def test_stage_names_are_the_ones_the_api_publishes() -> None:
    # The page and GET /v1/limits name the stages from shared.schemas; the pipeline reports these.
    from services.worker.pipeline.run import _STAGE_START
    from shared.schemas import JOB_STAGES

    assert [s for s in _STAGE_START if s != "rectification"] == list(JOB_STAGES)
    assert list(_STAGE_START.values()) == sorted(_STAGE_START.values())
