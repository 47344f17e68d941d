"""The ground frame: estimated and given up vectors, hillsides, and an up into the ground."""

from __future__ import annotations

import numpy as np
import pytest

from services.worker.pipeline.printable import make_printable
from services.worker.pipeline.printable.frame import ground_frame
from services.worker.pipeline.types import Mesh
from shared.errors import InputError
from tests.pipeline.printable.helpers import (
    CAMERA_HEIGHT,
    PARAMS,
    RIGHT,
    WORLD_UP_IN_CAMERA,
    grid_faces,
    sine_sheet,
    to_camera,
)


def test_given_up_matches_the_estimated_ground_frame():
    sheet = sine_sheet()
    estimated = ground_frame(sheet.vertices, sheet.faces, PARAMS)
    given = ground_frame(sheet.vertices, sheet.faces, PARAMS, up=WORLD_UP_IN_CAMERA * 3.0)
    assert estimated[2, :3] == pytest.approx(WORLD_UP_IN_CAMERA, abs=1e-3)
    assert given[:3, :3] == pytest.approx(estimated[:3, :3], abs=1e-3)
    assert given[0, :3] == pytest.approx(RIGHT, abs=1e-3)


def test_up_pointing_into_the_ground_is_rejected():
    sheet = sine_sheet()
    with pytest.raises(InputError, match="away from the camera"):
        make_printable(sheet, "solid", PARAMS, up=-WORLD_UP_IN_CAMERA)


def test_given_up_is_honoured_on_a_hillside_rising_above_the_camera():
    # Ground from beneath the camera rising to 4 m ahead: the surface's centroid is above the
    # 1.5 m camera, yet the camera sees ground below it, so the given up is right, not flipped.
    xs, ys = np.linspace(-1.0, 1.0, 41), np.linspace(0.5, 8.0, 61)
    x, y = np.meshgrid(xs, ys)
    z = np.clip((y - 0.5) * 0.6, 0.0, None)
    world = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    mesh = Mesh(to_camera(world), grid_faces(41, 61), np.ones(len(world), dtype=bool))
    assert (world[:, 2] > CAMERA_HEIGHT).mean() > 0.5
    result = make_printable(mesh, "solid", PARAMS, up=WORLD_UP_IN_CAMERA)
    assert result.report["watertight"]
    # Relief along up is kept: 4.5 m of rise over the 7.5 m long side → about 72 mm at 120 mm.
    relief = result.mesh.vertices[:, 2].max() - PARAMS.base_thickness_mm
    assert relief == pytest.approx(4.5 * 120.0 / 7.5, rel=0.05)


@pytest.mark.parametrize("n", [1, 2, 3, 10, 11, 1000, 1001])
def test_plane_fit_median_is_numpys_bit_for_bit(n: int) -> None:
    from services.worker.pipeline.printable.frame import _median

    rng = np.random.default_rng(n)
    for values in (rng.exponential(size=n), np.repeat(rng.exponential(size=max(n // 3, 1)), 3)[:n]):
        assert _median(values) == float(np.median(values))
