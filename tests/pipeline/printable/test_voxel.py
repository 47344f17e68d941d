"""The voxel route on a sphere and an open sheet."""

from __future__ import annotations

import numpy as np
import pytest

from services.worker.pipeline.printable import make_printable
from shared.schemas import PrintMode
from tests.pipeline.printable.helpers import PARAMS, icosphere_mesh, sine_sheet
from tests.utils.meshes import assert_printable


def test_voxel_icosphere_keeps_the_sphere_volume():
    # 160 cells (4 M voxels) rather than 220 (11 M) keeps the test quick; the error scales as 1/cells.
    result = make_printable(icosphere_mesh(), PrintMode.voxel, PARAMS, voxel_resolution=160)
    report = result.report
    assert_printable(report)
    assert report["euler_number"] == 2
    diameter = float(np.mean(report["bbox_mm"]))
    assert report["bbox_mm"][0] == pytest.approx(120.0, rel=0.005)
    assert report["volume_mm3"] == pytest.approx(np.pi / 6 * diameter**3, rel=0.03)
    assert report["base_thickness_mm"] is None
    assert result.mesh.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-9)


def test_voxel_open_sheet_is_a_closed_shell_without_pinholes():
    result = make_printable(sine_sheet(nx=81, ny=65), "voxel", PARAMS, voxel_resolution=160)
    assert_printable(result.report)
    # Euler characteristic 2: a sphere-like shell, no tunnels through the sheet.
    assert result.report["euler_number"] == 2
    pitch = result.report["pitch_mm"]
    # The shell is the dilated sheet: about three voxels thick, far thinner than the print.
    assert result.report["volume_mm3"] < 120.0 * 96.0 * 5 * pitch
    assert result.report["volume_mm3"] > 120.0 * 96.0 * 1 * pitch


def test_voxel_observed_flags_are_carried_over():
    result = make_printable(sine_sheet(nx=81, ny=65, observed_right=True), "voxel", PARAMS, voxel_resolution=100)
    x, flags = result.mesh.vertices[:, 0], result.mesh.observed
    assert flags[x > 64.0].all()
    assert not flags[x < 56.0].any()
