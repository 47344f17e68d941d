"""Feature matches: vertical residuals reported, and the right eye's pitch and roll recovered."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from services.worker.pipeline.rectify import RectifiedPair, rectify_pair
from services.worker.pipeline.rectify.features import vertical_residuals
from tests.pipeline.rectify.helpers import Rig, Views, rotation


def test_feature_residuals_reported(rectified: RectifiedPair, views: Views) -> None:
    res = rectified.residuals
    assert res["measured"] and res["n_matches"] > 100
    assert res["median_abs_dy_px"] < 0.1
    assert res["negative_disparity_fraction"] == 0.0
    raw = vertical_residuals(views[0], views[1])
    assert raw["median_abs_dy_px"] > 1.5


def test_feature_refinement_recovers_pitch_and_roll(views: Views, rig: Rig) -> None:
    # Tell the rectifier a right camera 3 mrad off in pitch and 2 mrad in roll: the refinement
    # must find the error from the images and bring rows back together.
    x, y, z = rotation(np.degrees(3e-3), 0.0, np.degrees(2e-3)) @ np.stack(
        [rig[1].intrinsics.h_prime, rig[1].intrinsics.v_prime, rig[1].a]
    )
    k = rig[1].intrinsics
    wrong = replace(rig[1], a=z, h=k.hs * x + k.hc * z, v=k.vs * y + k.vc * z, o=z)
    pair = rectify_pair(views[0], views[1], rig[0], wrong)
    ref = pair.info["alignment_refinement"]
    assert ref["applied"]
    assert ref["model_only"]["median_abs_dy_px"] > 0.8
    assert pair.residuals["median_abs_dy_px"] < 0.15
    assert abs(ref["pitch_mrad"]) == pytest.approx(3.0, abs=0.8)
