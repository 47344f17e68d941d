"""The entry point: dtypes and output sizes, model/image size checks, nominal models."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from services.worker.pipeline.camera.nominal import nominal_model
from services.worker.pipeline.rectify import rectify_pair
from shared.errors import CameraModelError
from tests.pipeline.rectify.helpers import MODEL_ONLY, F, Rig, Views


def test_feature_dtypes_and_out_size(views: Views, rig: Rig) -> None:
    left16 = views[0].astype(np.uint16) * 257
    right_rgb = np.repeat(views[1][..., None], 3, axis=2)
    params = MODEL_ONLY.model_copy(update={"measure_residuals": False})
    pair = rectify_pair(left16, right_rgb, rig[0], rig[1], out_size=(240, 180), params=params)
    assert pair.left.dtype == np.uint16 and pair.left.shape == (180, 240)
    assert pair.right.dtype == np.uint8 and pair.right.shape == (180, 240, 3)
    assert pair.calib.fx == pytest.approx(F / 2)
    assert not pair.residuals["measured"]


def test_exception_model_for_other_size(views: Views, rig: Rig) -> None:
    with pytest.raises(CameraModelError, match="480x360"):
        rectify_pair(views[0][:200], views[1], rig[0], rig[1], params=MODEL_ONLY)


def test_feature_nominal_models_resize_and_frame() -> None:
    # A downsampled MSL frame (256²) with nominal 1024² models: resized and noted, and without
    # mast angles there is no rover frame to report.
    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur((rng.random((256, 256)) * 255).astype(np.uint8), (5, 5), 1.0)
    left, right = nominal_model("NAV_LEFT_B"), nominal_model("NAV_RIGHT_B")
    params = MODEL_ONLY.model_copy(update={"measure_residuals": False})
    pair = rectify_pair(img, img, left, right, params=params)
    assert pair.rotation_cam_to_rover is None and pair.info["approximate"]
    assert len(pair.info["notes"]) == 2 and "resized" in pair.info["notes"][0]
    assert pair.calib.baseline_m == pytest.approx(0.424)
    assert pair.calib.fx == pytest.approx(1222.45 / 4, rel=1e-3)
