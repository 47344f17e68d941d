"""The solid route's whole-tile footprint (``bbox``) on analytic terrain sheets, and the grid solid it closes."""

from __future__ import annotations

import numpy as np
import pytest

from services.worker.pipeline.geometry.verdict import check_printable
from services.worker.pipeline.printable import make_printable
from services.worker.pipeline.printable.solid import heightfield_solid
from services.worker.pipeline.types import Mesh
from shared.errors import DegenerateGeometryError
from shared.schemas import PrintMode
from tests.pipeline.printable.helpers import PARAMS, WORLD_UP_IN_CAMERA, fragments, sheet_volume, sine_sheet
from tests.utils.meshes import assert_printable

#: The tile of earlier releases: the bounding rectangle of the surface, edges trimmed.
BBOX = PARAMS.model_copy(update={"footprint": "bbox"})


def test_solid_oblique_sheet_is_one_watertight_solid_with_analytic_volume():
    result = make_printable(sine_sheet(), PrintMode.solid, BBOX)
    report, v = result.report, result.mesh.vertices
    assert_printable(report)
    assert report["euler_number"] == 2
    assert report["volume_mm3"] == pytest.approx(sheet_volume(120.0, 3.0, 0.05, 1.0), rel=0.02)
    assert max(report["bbox_mm"][:2]) == pytest.approx(120.0, rel=0.005)
    assert report["bbox_mm"][1] == pytest.approx(120.0 * 1.6 / 2.0, rel=0.01)
    assert v[:, 2].min() == pytest.approx(0.0, abs=1e-9)
    top = v[: np.prod(report["grid_shape"])]
    assert top[:, 2].min() == pytest.approx(3.0, abs=1e-6)
    # Relief peak to peak: 2·amp at 60 mm/m.
    assert np.ptp(top[:, 2]) == pytest.approx(2 * 0.05 * 60.0, rel=0.01)
    assert report["filled_fraction"] < 0.02


def test_solid_vertical_exaggeration_scales_relief_only():
    plain = make_printable(sine_sheet(), "solid", BBOX)
    tall = make_printable(sine_sheet(), "solid", BBOX, vertical_exaggeration=2.5)
    n_top = int(np.prod(plain.report["grid_shape"]))
    relief = [np.ptp(r.mesh.vertices[:n_top, 2]) for r in (plain, tall)]
    assert relief[1] == pytest.approx(2.5 * relief[0], rel=1e-6)
    assert tall.mesh.vertices[:n_top, 2].min() == pytest.approx(3.0, abs=1e-6)
    assert tall.report["bbox_mm"][:2] == pytest.approx(plain.report["bbox_mm"][:2])
    assert tall.report["volume_mm3"] == pytest.approx(sheet_volume(120.0, 3.0, 0.05, 2.5), rel=0.02)


def test_solid_keyword_overrides_beat_params():
    params = BBOX.model_copy(update={"print_size_mm": 200.0, "base_thickness_mm": 1.0, "solid_grid_cells": 100})
    result = make_printable(sine_sheet(), "solid", params, print_size_mm=80.0, base_thickness_mm=5.0)
    assert max(result.report["bbox_mm"][:2]) == pytest.approx(80.0, rel=0.005)
    assert result.report["base_thickness_mm"] == 5.0
    assert result.report["grid_shape"][1] == 101
    assert result.report["volume_mm3"] == pytest.approx(sheet_volume(80.0, 5.0, 0.05, 1.0), rel=0.02)


def test_transform_maps_the_source_surface_onto_the_print_top():
    sheet = sine_sheet()
    result = make_printable(sheet, "solid", BBOX)
    mapped = sheet.vertices @ result.transform[:3, :3].T + result.transform[:3, 3]
    # The camera frame is left-handed, the print frame right-handed: a reflection.
    assert np.linalg.det(result.transform[:3, :3]) < 0
    # Every source vertex lies on the printed top surface (within the 0.375 mm grid's error).
    shape = result.report["grid_shape"]
    grid_z = result.mesh.vertices[: np.prod(shape), 2].reshape(shape)
    ij = np.round(mapped[:, :2] / result.report["cell_mm"]).astype(int)
    assert np.abs(grid_z[ij[:, 1], ij[:, 0]] - mapped[:, 2]).max() < 0.1
    # x is the rover's right: the right-most world vertex lands on the print's far-x side.
    assert mapped[sheet.vertices[:, 0].argmax(), 0] == pytest.approx(120.0, abs=0.5)
    # y is forward: the farthest vertex (largest camera z) lands on the far-y side.
    assert mapped[sheet.vertices[:, 2].argmax(), 1] == pytest.approx(96.0, abs=0.5)


def test_observed_flags_follow_the_source_and_structure_is_not_observed():
    result = make_printable(sine_sheet(observed_right=True), "solid", BBOX)
    n_top = int(np.prod(result.report["grid_shape"]))
    top, flags = result.mesh.vertices[:n_top], result.mesh.observed[:n_top]
    assert flags[top[:, 0] > 61.0].all()
    assert not flags[top[:, 0] < 59.0].any()
    assert not result.mesh.observed[n_top:].any()


def test_wedge_footprint_is_filled_smoothly_and_marked_inferred():
    sheet = sine_sheet()
    world_x = np.linspace(-1.0, 1.0, 121)[np.arange(sheet.n_vertices) % 121]
    world_y = np.linspace(1.5, 3.1, 81)[np.arange(sheet.n_vertices) // 121]
    inside = np.abs(world_x) <= 0.2 + 0.8 * (world_y - 1.5) / 1.6  # perspective wedge
    keep = inside[sheet.faces].all(axis=1)
    wedge = Mesh(sheet.vertices, sheet.faces[keep], sheet.observed)
    # The true up: a plane fit to the partial sine would tilt and mix slope into the relief.
    result = make_printable(wedge, "solid", BBOX, up=WORLD_UP_IN_CAMERA)
    assert_printable(result.report)
    assert 0.2 < result.report["filled_fraction"] < 0.5
    n_top = int(np.prod(result.report["grid_shape"]))
    heights = result.mesh.vertices[:n_top, 2]
    # A membrane fill never overshoots the observed relief (wedge tips with < 10 % of a column
    # covered are trimmed, so the scale is a little above 60 mm/m).
    scale = 120.0 / max(result.report["footprint_m"])
    assert 60.0 < scale < 70.0
    assert heights.max() <= 3.0 + 2 * 0.05 * scale + 1e-6
    assert 0.5 < result.mesh.observed[:n_top].mean() < 0.8


def test_solid_route_is_deterministic():
    a = make_printable(fragments(), "solid", BBOX)
    b = make_printable(fragments(), "solid", BBOX)
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices)
    assert np.array_equal(a.mesh.faces, b.mesh.faces)


def test_heightfield_solid_volume_is_exact():
    rng = np.random.default_rng(3)
    heights = 2.0 + rng.random((17, 23))
    vertices, faces = heightfield_solid(heights, 0.5)
    report = check_printable(vertices, faces)
    assert_printable(report)
    # Exact prism volume of the two triangles per cell (v00, v01, v11) and (v00, v11, v10).
    h00, h01, h10, h11 = heights[:-1, :-1], heights[:-1, 1:], heights[1:, :-1], heights[1:, 1:]
    expected = (0.25 / 2) * ((h00 + h01 + h11) / 3 + (h00 + h11 + h10) / 3).sum()
    assert report["volume_mm3"] == pytest.approx(expected, rel=1e-12)


def test_heightfield_solid_rejects_heights_at_the_base():
    with pytest.raises(DegenerateGeometryError, match="above the base"):
        heightfield_solid(np.zeros((3, 3)), 1.0)


def test_trim_over_border_bands_equals_the_trim_over_the_whole_grid():
    from services.worker.pipeline.geometry.raster import rasterize_coverage
    from services.worker.pipeline.printable.solid import _grid, _trim_footprint, _trimmed

    rng = np.random.default_rng(5)
    deep = 0
    for k in range(60):
        params = PARAMS.model_copy(update={"solid_grid_cells": int(rng.integers(8, 80))})
        points = rng.random((300, 3)) * [rng.uniform(0.5, 3.0), 1.0, 1.0]
        if k % 2:  # a long, thin stray arm: the trim runs far past a tenth of the side
            points[:15, 0] = rng.uniform(3.0, 10.0, size=15)
            points[:15, 1] *= 0.1
        order = np.argsort(points[:, 0] + 0.01 * points[:, 1])
        strips = np.stack([order[:-2], order[1:-1], order[2:]], axis=1)
        faces = np.concatenate([rng.integers(0, 300, size=(30, 3)), strips])
        lo, hi = points[:, :2].min(axis=0), points[:, :2].max(axis=0)
        cell, shape = _grid(hi - lo, params, check=False)
        covered = rasterize_coverage(points, faces, lo, cell, shape)
        if not covered.any():
            with pytest.raises(DegenerateGeometryError):
                _trim_footprint(points, faces, lo, hi, params)
            continue
        r0, r1, c0, c1 = _trimmed(covered, params.solid_edge_coverage, None)
        new_lo, new_hi = _trim_footprint(points, faces, lo, hi, params)
        assert np.array_equal(new_lo, lo + cell * np.array([c0, r0]))
        assert np.array_equal(new_hi, np.minimum(lo + cell * np.array([c1 - 1, r1 - 1]), hi))
        deep += max(c0, r0, shape[1] - c1, shape[0] - r1) * 10 > min(shape)
    assert deep > 10
