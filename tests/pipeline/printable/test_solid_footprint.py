"""The solid route honours the footprint: a one-pair view printed over what it measured."""

from __future__ import annotations

import numpy as np
import pytest

from services.worker.pipeline.geometry.mesh import terrain_inferred_fraction
from services.worker.pipeline.printable import make_printable
from services.worker.pipeline.types import Mesh
from shared.errors import InputError, RegionOutsideDataError
from shared.schemas import Region
from tests.pipeline.printable.helpers import PARAMS, WORLD_UP_IN_CAMERA, sheet_volume, sine_sheet
from tests.utils.meshes import assert_printable


def _wedge() -> Mesh:
    """The sine sheet cut to a perspective wedge (what one camera sees), with its far band unobserved."""
    sheet = sine_sheet()
    world_x = np.linspace(-1.0, 1.0, 121)[np.arange(sheet.n_vertices) % 121]
    world_y = np.linspace(1.5, 3.1, 81)[np.arange(sheet.n_vertices) // 121]
    inside = np.abs(world_x) <= 0.2 + 0.8 * (world_y - 1.5) / 1.6
    keep = inside[sheet.faces].all(axis=1)
    return Mesh(sheet.vertices, sheet.faces[keep], world_y < 2.9)


def test_measured_footprint_of_a_fully_measured_sheet_is_the_sheet():
    result = make_printable(sine_sheet(), "solid", PARAMS, footprint="measured")
    report = result.report
    assert_printable(report)
    assert report["footprint"] == "measured"
    assert report["bbox_mm"][:2] == pytest.approx([120.0, 96.0], rel=0.01)
    # Smoothing rounds the four corners by a few cells: the volume stays within 1 %.
    assert report["volume_mm3"] == pytest.approx(sheet_volume(120.0, 3.0, 0.05, 1.0), rel=0.01)
    assert terrain_inferred_fraction(result.mesh) < 0.005


def test_measured_footprint_prints_only_the_observed_half_at_full_size():
    result = make_printable(sine_sheet(observed_right=True), "solid", PARAMS, footprint="measured")
    report = result.report
    assert_printable(report)
    # The observed right half is 1 m × 1.6 m: its long side now spans the 120 mm (the observed
    # edge is the source mesh's nearest-corner boundary, within one source cell, 1.25 mm, of x = 0).
    assert report["bbox_mm"][:2] == pytest.approx([75.0, 120.0], abs=1.5)
    assert terrain_inferred_fraction(result.mesh) < 0.01
    # The transform still maps the source onto the print: the observed half lands on the footprint.
    sheet = sine_sheet(observed_right=True)
    mapped = sheet.vertices[sheet.observed] @ result.transform[:3, :3].T + result.transform[:3, 3]
    assert mapped[:, 0].min() == pytest.approx(0.0, abs=1.5) and mapped[:, 0].max() == pytest.approx(75.0, abs=1.5)
    assert mapped[:, 1].min() == pytest.approx(0.0, abs=0.5) and mapped[:, 1].max() == pytest.approx(120.0, abs=0.5)


def test_a_wedge_view_is_printed_as_a_wedge_with_walls_along_its_sides():
    wedge = _wedge()
    tile = make_printable(wedge, "solid", PARAMS, up=WORLD_UP_IN_CAMERA, footprint="bbox")
    follow = make_printable(wedge, "solid", PARAMS, up=WORLD_UP_IN_CAMERA, footprint="measured")
    assert_printable(follow.report)
    assert follow.report["euler_number"] == 2
    assert terrain_inferred_fraction(tile.mesh) > 0.25  # the tile's corners are fill
    assert terrain_inferred_fraction(follow.mesh) < 0.05
    assert follow.report["filled_fraction"] < 0.02
    # Walls follow the slanted sides: at the near edge the top is narrower than at the far edge.
    n_top = follow.report["top_vertices"]
    top = follow.mesh.vertices[:n_top]
    near = top[top[:, 1] < top[:, 1].min() + 2.0]
    far = top[top[:, 1] > np.percentile(top[:, 1], 90)]
    assert np.ptp(near[:, 0]) < 0.6 * np.ptp(far[:, 0])


@pytest.mark.parametrize("footprint", ["rectangle", "disc"])
def test_rectangle_and_disc_are_at_least_90_percent_measured(footprint):
    result = make_printable(_wedge(), "solid", PARAMS, up=WORLD_UP_IN_CAMERA, footprint=footprint)
    assert_printable(result.report)
    assert result.report["measured_node_fraction"] >= 0.9
    assert max(result.report["bbox_mm"][:2]) == pytest.approx(120.0)


def test_a_region_in_the_ground_frame_and_one_outside_the_terrain():
    sheet = sine_sheet()
    region = Region(e_min=-0.5, e_max=0.5, n_min=-0.4, n_max=0.4)  # about the ground's centroid
    result = make_printable(sheet, "solid", PARAMS, footprint="region", region=region)
    assert_printable(result.report)
    assert result.report["footprint_m"] == pytest.approx([1.0, 0.8], abs=0.02)
    with pytest.raises(RegionOutsideDataError):
        make_printable(sheet, "solid", PARAMS, footprint="region", region=Region(e_min=5, e_max=6, n_min=5, n_max=6))
    with pytest.raises(InputError, match="region"):
        make_printable(sheet, "solid", PARAMS, footprint="region")
    with pytest.raises(InputError, match="footprint"):
        make_printable(sheet, "solid", PARAMS, footprint="hexagon")


@pytest.mark.parametrize("footprint", ["measured", "disc"])
def test_the_solid_hands_on_the_masked_grid_its_mesh_is_recognised_as(footprint):
    from services.worker.pipeline.geometry.distance import point_mesh_distance
    from services.worker.pipeline.geometry.heightfield import masked_grid

    result = make_printable(_wedge(), "solid", PARAMS, footprint=footprint)
    mesh, grid = result.mesh, result.grid
    seen = masked_grid(mesh.vertices, mesh.faces)
    assert grid is not None and seen is not None
    np.testing.assert_array_equal(grid.cells, seen.cells)
    np.testing.assert_array_equal(grid.heights, seen.heights)  # NaN off the kept cells' nodes
    np.testing.assert_array_equal(grid.layout.faces, mesh.faces)
    assert grid.cell == pytest.approx(seen.cell, rel=1e-12)
    rng = np.random.default_rng(0)
    points = mesh.vertices[rng.integers(0, mesh.n_vertices, 500)] + rng.normal(scale=2.0, size=(500, 3))
    given = point_mesh_distance(points, mesh.vertices, mesh.faces, masked=grid)
    found = point_mesh_distance(points, mesh.vertices, mesh.faces)
    np.testing.assert_allclose(given, found, rtol=1e-12, atol=1e-12)
