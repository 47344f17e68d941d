"""The printable stage's entry point: both routes on fragments, and refused inputs and options."""

from __future__ import annotations

import numpy as np
import pytest

from services.worker.pipeline.printable import make_printable
from services.worker.pipeline.types import Mesh
from shared.errors import DegenerateGeometryError, InputError
from tests.pipeline.printable.helpers import PARAMS, fragments, sine_sheet
from tests.utils.meshes import assert_printable


def test_fragmented_input_gives_one_solid_in_both_routes_and_strays_are_trimmed():
    mesh = fragments()
    solid = make_printable(mesh, "solid", PARAMS)
    assert_printable(solid.report)
    # The stray 6 m away does not stretch the print: the footprint stays the 2 m × 1.6 m sheet.
    assert solid.report["footprint_m"] == pytest.approx([2.0, 1.6], abs=0.05)
    voxel = make_printable(mesh, "voxel", PARAMS, voxel_resolution=120)
    assert_printable(voxel.report)


@pytest.mark.parametrize(
    ("mesh", "message"),
    [
        (Mesh(np.zeros((3, 3)), np.zeros((0, 3), dtype=np.int64), np.ones(3, dtype=bool)), "no faces"),
        (Mesh(np.array([[0, 0, 1.0], [1, 0, 1], [np.nan, 1, 1]]), np.array([[0, 1, 2]]), np.ones(3, dtype=bool)),
         "non-finite"),
        (Mesh(np.array([[0, 0, 1.0], [1, 0, 1], [2, 0, 1]]), np.array([[0, 1, 2]]), np.ones(3, dtype=bool)),
         "zero surface area"),
    ],
)
def test_degenerate_meshes_are_rejected(mesh, message):
    with pytest.raises(DegenerateGeometryError, match=message):
        make_printable(mesh, "solid", PARAMS)


def test_non_positive_options_are_rejected():
    with pytest.raises(InputError, match="print_size_mm"):
        make_printable(sine_sheet(nx=11, ny=9), "solid", PARAMS, print_size_mm=0.0)
    with pytest.raises(InputError, match="vertical_exaggeration"):
        make_printable(sine_sheet(nx=11, ny=9), "voxel", PARAMS, vertical_exaggeration=-1.0)
    with pytest.raises(InputError, match="unknown print mode"):
        make_printable(sine_sheet(nx=11, ny=9), "lego", PARAMS)
    with pytest.raises(InputError, match="voxel_resolution"):
        make_printable(sine_sheet(nx=11, ny=9), "voxel", PARAMS, voxel_resolution=4)
