"""Printable stage: both routes on analytic terrain sheets, spheres and fragments."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from services.worker.pipeline import printable
from services.worker.pipeline.geometry.verdict import check_printable
from services.worker.pipeline.params import DEFAULT_PARAMS
from services.worker.pipeline.printable import (
    ground_frame,
    heightfield_solid,
    make_printable,
)
from services.worker.pipeline.types import Mesh
from shared.errors import DegenerateGeometryError, InputError, NotPrintableError
from shared.schemas import PrintMode
from tests.utils.meshes import assert_printable

PARAMS = DEFAULT_PARAMS.printing
TILT = np.radians(30.0)
CAMERA_HEIGHT = 1.5
# World (x right, y forward, z up) axes expressed in the study's camera frame (x right, y up,
# z forward) for a camera 1.5 m up, pitched 30° down.
RIGHT = np.array([1.0, 0.0, 0.0])
WORLD_UP_IN_CAMERA = np.array([0.0, np.cos(TILT), -np.sin(TILT)])


def to_camera(points: np.ndarray) -> np.ndarray:
    forward = np.array([0.0, np.cos(TILT), -np.sin(TILT)])
    up = np.array([0.0, np.sin(TILT), np.cos(TILT)])
    d = points - np.array([0.0, 0.0, CAMERA_HEIGHT])
    return np.column_stack([d @ RIGHT, d @ up, d @ forward])


def grid_faces(nx: int, ny: int) -> np.ndarray:
    idx = np.arange(nx * ny).reshape(ny, nx)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    return np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])]).astype(np.int64)


def sine_sheet(nx: int = 121, ny: int = 81, amp: float = 0.05, observed_right: bool = False) -> Mesh:
    """A 2 m × 1.6 m full-period sine terrain (mean 0, min −amp), seen obliquely from 1.5 m."""
    xs, ys = np.linspace(-1.0, 1.0, nx), np.linspace(1.5, 3.1, ny)
    x, y = np.meshgrid(xs, ys)
    z = amp * np.sin(2 * np.pi * (x + 1.0) / 2.0) * np.cos(2 * np.pi * (y - 1.5) / 1.6)
    world = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    observed = world[:, 0] > 0 if observed_right else np.ones(len(world), dtype=bool)
    return Mesh(to_camera(world), grid_faces(nx, ny), observed)


def sheet_volume(size: float, base: float, amp: float, exaggeration: float) -> float:
    scale = size / 2.0  # longest side 2 m
    return (2.0 * scale) * (1.6 * scale) * (base + amp * scale * exaggeration)


def icosphere_mesh(radius: float = 0.5, centre: tuple[float, float, float] = (0.0, -0.3, 3.0)) -> Mesh:
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    vertices = np.asarray(sphere.vertices) + np.array(centre)
    return Mesh(vertices, np.asarray(sphere.faces, dtype=np.int64), np.ones(len(vertices), dtype=bool))


def fragments(seed: int = 0) -> Mesh:
    """Hundreds of small disjoint patches of a gently sloping sheet plus one far stray patch."""
    rng = np.random.default_rng(seed)
    sheet = sine_sheet(nx=101, ny=81, amp=0.03)
    faces = sheet.faces.reshape(2, -1, 3)
    # Keep random cells: at 45 % of cells the patches are small and mostly disjoint.
    keep = rng.random(faces.shape[1]) < 0.45
    kept = faces[:, keep].reshape(-1, 3)
    stray = np.array([[3.0, 9.0, 0.0], [3.05, 9.0, 0.0], [3.0, 9.05, 0.0]])
    vertices = np.concatenate([sheet.vertices, to_camera(stray)])
    n = sheet.n_vertices
    faces_all = np.concatenate([kept, [[n, n + 1, n + 2]]])
    return Mesh(vertices, faces_all, np.ones(len(vertices), dtype=bool))


# ---------------------------------------------------------------------------- solid route


def test_solid_oblique_sheet_is_one_watertight_solid_with_analytic_volume():
    result = make_printable(sine_sheet(), PrintMode.solid, PARAMS)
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
    plain = make_printable(sine_sheet(), "solid", PARAMS)
    tall = make_printable(sine_sheet(), "solid", PARAMS, vertical_exaggeration=2.5)
    n_top = int(np.prod(plain.report["grid_shape"]))
    relief = [np.ptp(r.mesh.vertices[:n_top, 2]) for r in (plain, tall)]
    assert relief[1] == pytest.approx(2.5 * relief[0], rel=1e-6)
    assert tall.mesh.vertices[:n_top, 2].min() == pytest.approx(3.0, abs=1e-6)
    assert tall.report["bbox_mm"][:2] == pytest.approx(plain.report["bbox_mm"][:2])
    assert tall.report["volume_mm3"] == pytest.approx(sheet_volume(120.0, 3.0, 0.05, 2.5), rel=0.02)


def test_solid_keyword_overrides_beat_params():
    params = PARAMS.model_copy(update={"print_size_mm": 200.0, "base_thickness_mm": 1.0, "solid_grid_cells": 100})
    result = make_printable(sine_sheet(), "solid", params, print_size_mm=80.0, base_thickness_mm=5.0)
    assert max(result.report["bbox_mm"][:2]) == pytest.approx(80.0, rel=0.005)
    assert result.report["base_thickness_mm"] == 5.0
    assert result.report["grid_shape"][1] == 101
    assert result.report["volume_mm3"] == pytest.approx(sheet_volume(80.0, 5.0, 0.05, 1.0), rel=0.02)


def test_transform_maps_the_source_surface_onto_the_print_top():
    sheet = sine_sheet()
    result = make_printable(sheet, "solid", PARAMS)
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


def test_observed_flags_follow_the_source_and_structure_is_not_observed():
    result = make_printable(sine_sheet(observed_right=True), "solid", PARAMS)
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
    result = make_printable(wedge, "solid", PARAMS, up=WORLD_UP_IN_CAMERA)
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


def test_fragmented_input_gives_one_solid_in_both_routes_and_strays_are_trimmed():
    mesh = fragments()
    solid = make_printable(mesh, "solid", PARAMS)
    assert_printable(solid.report)
    # The stray 6 m away does not stretch the print: the footprint stays the 2 m × 1.6 m sheet.
    assert solid.report["footprint_m"] == pytest.approx([2.0, 1.6], abs=0.05)
    voxel = make_printable(mesh, "voxel", PARAMS, voxel_resolution=120)
    assert_printable(voxel.report)


def test_solid_route_is_deterministic():
    a = make_printable(fragments(), "solid", PARAMS)
    b = make_printable(fragments(), "solid", PARAMS)
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices)
    assert np.array_equal(a.mesh.faces, b.mesh.faces)


# ---------------------------------------------------------------------------- voxel route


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


# ---------------------------------------------------------------------------- building blocks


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


def test_a_broken_result_raises_not_printable(monkeypatch):
    real = printable.check_printable

    def leaky(vertices, faces):
        return {**real(vertices, faces[:-1]), "faces": len(faces)}

    monkeypatch.setattr(printable, "check_printable", leaky)
    with pytest.raises(NotPrintableError, match="not printable") as err:
        make_printable(sine_sheet(nx=31, ny=25), "solid", PARAMS)
    assert err.value.fields["route"] == "solid"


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
