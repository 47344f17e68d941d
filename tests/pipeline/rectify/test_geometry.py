"""The common rectified camera: true disparities recovered, rows aligned, frames, and pairs refused."""

from __future__ import annotations

import numpy as np
import pytest

from services.worker.pipeline.rectify import RectifiedPair, rectify_pair
from shared.errors import StereoGeometryError
from tests.pipeline.rectify.helpers import MODEL_ONLY, F, H, Rig, Views, W, cahvor, interior_grid, lk_shift, rotation


def test_feature_recovers_true_disparity(rectified: RectifiedPair, rig: Rig) -> None:
    pts, truth = interior_grid(rectified, rig)
    assert len(pts) > 500
    assert np.abs(truth[:, 1]).max() < 1e-6  # the rectified models are row-aligned by construction
    shift, ok = lk_shift(rectified.left, rectified.right, pts, guess=float(np.median(truth[:, 0])))
    assert ok.mean() > 0.97
    err_d = np.abs(-shift[ok, 0] - truth[ok, 0])
    err_y = np.abs(shift[ok, 1])
    assert np.percentile(err_d, 95) < 0.25
    assert np.median(err_d) < 0.05
    assert np.percentile(err_y, 95) < 0.25
    assert truth[:, 0].min() > 18 and truth[:, 0].max() < 60


def test_feature_raw_pair_is_misaligned(views: Views, rig: Rig) -> None:
    # The same measurement on the raw frames must fail, or the test above proves nothing.
    pts = np.stack(np.meshgrid(np.arange(90, 450, 12.0), np.arange(30, 330, 12.0)), axis=-1).reshape(-1, 2)
    shift, ok = lk_shift(views[0], views[1], pts, guess=34.0)
    assert np.median(np.abs(shift[ok, 1])) > 1.5


def test_feature_calibration_and_rotation(rectified: RectifiedPair, rig: Rig) -> None:
    calib = rectified.calib
    assert calib.baseline_m == pytest.approx(float(np.linalg.norm(rig[1].c - rig[0].c)))
    assert calib.fx == calib.fy == pytest.approx(F, rel=1e-9)
    assert (calib.width, calib.height) == (W, H)
    rot = rectified.rotation_cam_to_rover
    assert rot is not None and np.allclose(rot.T @ rot, np.eye(3)) and np.linalg.det(rot) == pytest.approx(1.0)
    # The rectified x axis is the baseline direction.
    baseline = (rig[1].c - rig[0].c) / calib.baseline_m
    assert np.allclose(rot[:, 0], baseline)
    assert rectified.info["translation_cam_to_rover_m"] == [0.0, 0.0, 0.0]
    assert rectified.info["valid_fraction_left"] > 0.9 and rectified.info["valid_fraction_right"] > 0.85
    assert rectified.left.dtype == np.uint8 and rectified.left.shape == (H, W)


def test_exception_swapped_eyes(views: Views, rig: Rig) -> None:
    with pytest.raises(StereoGeometryError, match="swapped"):
        rectify_pair(views[1], views[0], rig[1], rig[0], params=MODEL_ONLY)


def test_exception_no_baseline(views: Views, rig: Rig) -> None:
    with pytest.raises(StereoGeometryError, match="not a stereo pair"):
        rectify_pair(views[0], views[0], rig[0], rig[0], params=MODEL_ONLY)


def test_exception_diverging_eyes(views: Views, rig: Rig) -> None:
    turned = cahvor(rig[1].c, rotation(0.0, 30.0, 0.0), (240.0, 180.0), (0.0, 0.0, 0.0))
    with pytest.raises(StereoGeometryError, match="apart"):
        rectify_pair(views[0], views[1], rig[0], turned, params=MODEL_ONLY)
