"""Per-pixel disparity uncertainty: honest against a synthetic scene's true disparity."""

from __future__ import annotations

import numpy as np
import pytest

from services.worker.pipeline import stereo
from services.worker.pipeline.params import DEFAULT_PARAMS
from services.worker.pipeline.stereo_sigma import cost_curvature_sigma, plane_residual
from services.worker.pipeline.synth import SyntheticScene, make_scene
from shared.schemas import STUDY_CALIBRATION, StereoMethod

PARAMS = DEFAULT_PARAMS.stereo


@pytest.fixture(scope="module")
def scene() -> SyntheticScene:
    return make_scene(0, calib=STUDY_CALIBRATION.rescaled(320, 240))


@pytest.mark.parametrize("method", [StereoMethod.sgbm_refined, StereoMethod.sgbm, StereoMethod.sgbm_wls])
def test_sigma_is_honest_on_a_synthetic_scene(scene: SyntheticScene, method: StereoMethod) -> None:
    left, right = scene.left.astype(np.float32) / 255, scene.right.astype(np.float32) / 255
    match = stereo.match_pair(left, right, method, PARAMS)
    assert match.sigma_px is not None and match.sigma_px.dtype == np.float32
    assert match.sigma_px.shape == match.disparity.shape
    valid = np.isfinite(match.disparity)
    assert np.isfinite(match.sigma_px[valid]).all() and np.isnan(match.sigma_px[~valid]).all()
    assert (match.sigma_px[valid] >= PARAMS.sigma_floor_px - 1e-6).all()
    both = valid & np.isfinite(scene.disparity_gt)
    err = np.abs(match.disparity - scene.disparity_gt)[both]
    within = err <= 2.0 * match.sigma_px[both]
    assert within.mean() >= 0.85
    # Honest, not merely huge: the typical sigma stays sub-pixel and near the typical error.
    assert np.median(match.sigma_px[both]) < 4.0 * np.median(err) + PARAMS.sigma_floor_px


def test_sigma_ranks_errors(scene: SyntheticScene) -> None:
    left, right = scene.left.astype(np.float32) / 255, scene.right.astype(np.float32) / 255
    match = stereo.match_pair(left, right, StereoMethod.sgbm, PARAMS)
    assert match.sigma_px is not None
    both = np.isfinite(match.disparity) & np.isfinite(scene.disparity_gt)
    err, sig = np.abs(match.disparity - scene.disparity_gt)[both], match.sigma_px[both]
    high = sig > np.percentile(sig, 90)
    assert np.mean(err[high]) > 1.5 * np.mean(err[~high])


def test_curvature_sigma_of_a_shifted_texture() -> None:
    rng = np.random.default_rng(0)
    base = rng.random((60, 200)).astype(np.float32)
    left = base[:, 10:110].copy()
    right = base[:, 14:114].copy()  # left (u) = right (u - 4): disparity 4
    truth = np.full(left.shape, 4.0, dtype=np.float32)
    sig_true = cost_curvature_sigma(left, right, truth, 5, 4.0)[5:-5, 5:-10]
    sig_wrong = cost_curvature_sigma(left, right, truth + 2.5, 5, 4.0)[5:-5, 5:-10]
    assert np.median(sig_true) < 0.01  # a perfect match: zero residual
    assert np.median(sig_wrong) > 10 * max(np.median(sig_true), 1e-3)
    flat = np.full_like(left, 0.5)
    assert (cost_curvature_sigma(flat, flat, truth, 5, 4.0) == 4.0).all()  # no texture, no minimum


def test_plane_residual_is_zero_on_a_slanted_plane_and_large_at_a_step() -> None:
    v, u = np.mgrid[0:30, 0:40].astype(np.float32)
    plane = 3.0 + 0.2 * u + 0.5 * v
    assert np.nanmax(plane_residual(plane, 5)[2:-2, 2:-2]) < 1e-3
    step = np.where(u < 20, 5.0, 15.0).astype(np.float32)
    res = plane_residual(step, 5)
    assert res[15, 20] > 1.0 and res[15, 5] < 1e-3
    holes = plane.copy()
    holes[::2, :] = np.nan
    holes[:, ::2] = np.nan
    assert np.isnan(plane_residual(holes, 3)[10, 10])  # fewer than 6 valid in the window
