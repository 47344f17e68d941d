"""Nominal MSL Navcam and Hazcam models."""

from __future__ import annotations

import numpy as np
import pytest

from services.worker.pipeline.camera.model import ROVER_NAV_FRAME
from services.worker.pipeline.camera.nominal import nominal_model
from shared.errors import CameraModelError


def test_feature_nominal_navcam_pair_geometry() -> None:
    left = nominal_model("NAV_LEFT_B", mast_az_deg=30.0, mast_el_deg=-20.0)
    right = nominal_model("NAV_RIGHT_B", mast_az_deg=30.0, mast_el_deg=-20.0)
    assert left.frame == ROVER_NAV_FRAME and left.approximate
    assert np.linalg.norm(right.c - left.c) == pytest.approx(0.424)
    az, el = left.pointing_az_el()
    assert az == pytest.approx(30.0) and el == pytest.approx(-20.0)
    # The baseline runs along the image rows, left to right.
    assert (right.c - left.c) @ left.intrinsics.h_prime == pytest.approx(0.424)
    assert 1200 < left.focal_length_px[0] < 1250
    hazcam = nominal_model("RHAZ_LEFT_A")
    assert hazcam.kind == "CAHVORE" and hazcam.pointing_az_el()[1] == pytest.approx(-45.0)
    with pytest.raises(CameraModelError):
        nominal_model("MAST_LEFT")
