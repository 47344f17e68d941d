"""Printing analytic DEMs: watertight, manifold, the analytic volume, walls on the footprint's outline."""

from __future__ import annotations

import numpy as np
import pytest

from services.worker.pipeline.geometry.dem import Dem
from services.worker.pipeline.printable import print_dem
from shared.errors import InputError, RegionOutsideDataError
from shared.schemas import Region
from tests.pipeline.printable.helpers import PARAMS
from tests.utils.meshes import assert_printable

CELL = 0.05  # metres
SHAPE = (101, 141)  # (H, W): 5 m north × 7 m east
EXACT = PARAMS.model_copy(update={"footprint_smooth_cells": 0})


def _dem(height: np.ndarray, keep: np.ndarray | None = None, sigma: float = 0.01) -> Dem:
    keep = np.ones(height.shape, dtype=bool) if keep is None else keep
    h = np.where(keep, height, np.nan)
    return Dem(h, np.where(keep, sigma, np.nan), keep.astype(np.int32), keep.copy(), np.array([100.0, -50.0]), CELL,
               "rover(site=1,drive=0)")  # fmt: skip


def _en() -> tuple[np.ndarray, np.ndarray]:
    e = np.arange(SHAPE[1]) * CELL
    n = np.arange(SHAPE[0]) * CELL
    return np.meshgrid(e, n)


def _l_mask() -> np.ndarray:
    keep = np.ones(SHAPE, dtype=bool)
    keep[51:, 71:] = False  # nodes: the north-east quarter is outside the data
    return keep


def test_a_tilted_plane_on_an_l_shaped_footprint_has_the_exact_volume():
    e, _ = _en()
    height = 0.02 * e  # 2 cm per metre eastward
    result = print_dem(_dem(height, _l_mask()), EXACT, footprint="measured", print_size_mm=140.0)
    report, mesh = result.report, result.mesh
    assert_printable(report)
    assert report["euler_number"] == 2
    scale = 140.0 / 7.0  # mm per metre: the L's bounding box is the whole 7 m × 5 m grid
    # L = 7 × 5 m rectangle less its 3.5 × 2.5 m north-east quarter (cells, node to node).
    area = 7.0 * 5.0 - 3.5 * 2.5
    # ∫ h over the L: the full rectangle's ∫ 0.02 e, less the quarter's (e from 3.5 to 7).
    integral = 0.02 * (5.0 * 7.0**2 / 2 - 2.5 * (7.0**2 - 3.5**2) / 2)
    expected = area * scale**2 * 3.0 + integral * scale**3
    assert report["volume_mm3"] == pytest.approx(expected, rel=1e-9)
    assert report["bbox_mm"][:2] == pytest.approx([140.0, 100.0])
    # Walls follow the outline: no top vertex over the missing quarter.
    top = mesh.vertices[: report["top_vertices"]]
    assert not ((top[:, 0] > 70.0 + 1e-6) & (top[:, 1] > 50.0 + 1e-6)).any()
    assert report["measured_node_fraction"] == 1.0 and report["filled_fraction"] == 0.0


def test_a_cone_prints_within_one_percent_of_its_volume_in_every_footprint():
    e, n = _en()
    r = np.hypot(e - 3.5, n - 2.5)
    height = 0.4 * np.maximum(0.0, 1.0 - r / 2.0)  # a 0.4 m high cone of radius 2 m
    keep = r <= 2.4  # measured: a disc a bit wider than the cone
    dem = _dem(height, keep)
    for footprint in ("measured", "rectangle", "disc", "bbox"):
        result = print_dem(dem, PARAMS, footprint=footprint)
        report = result.report
        assert_printable(report)
        assert report["footprint"] == footprint
        scale = 120.0 / max(report["footprint_m"])
        base_mm = 3.0 * report["cells"] * (report["cell_mm"] ** 2)
        relief_mm3 = report["volume_mm3"] - base_mm
        if footprint in ("measured", "bbox"):
            # The whole cone is inside: its volume π R² H / 3, at print scale.
            assert relief_mm3 == pytest.approx(np.pi * 2.0**2 * 0.4 / 3 * scale**3, rel=0.01)
        if footprint in ("rectangle", "disc"):
            assert report["measured_node_fraction"] >= 0.9
        if footprint == "bbox":
            # The tile of the data (a 4.8 m square about the cone): its corners are fill.
            assert report["filled_fraction"] > 0.15


def test_sigma_is_carried_to_the_top_in_print_millimetres():
    e, _ = _en()
    sigma = 0.005 + 0.01 * e / 7.0
    dem = Dem(0.01 * e, sigma, np.ones(SHAPE, np.int32), np.ones(SHAPE, bool), np.zeros(2), CELL, "camera")
    result = print_dem(dem, PARAMS, footprint="bbox", vertical_exaggeration=2.0)
    n_top, mesh = result.report["top_vertices"], result.mesh
    z_scale = 2.0 * 120.0 / 7.0
    assert mesh.sigma is not None
    x_m = mesh.vertices[:n_top, 0] / (120.0 / 7.0)
    assert mesh.sigma[:n_top] == pytest.approx((0.005 + 0.01 * x_m / 7.0) * z_scale, rel=1e-9, abs=1e-12)
    assert np.isnan(mesh.sigma[n_top:]).all()  # walls and base carry none
    assert result.transform[2, 2] == pytest.approx(z_scale)


def test_a_fine_dem_is_averaged_down_to_the_print_grid():
    h, w = 1000, 700
    e = np.arange(w) * 0.01
    height = np.tile(0.05 * np.sin(e), (h, 1))
    dem = Dem(height, np.full((h, w), 0.01), np.ones((h, w), np.int32), np.ones((h, w), bool), np.zeros(2), 0.01,
              "camera")  # fmt: skip
    result = print_dem(dem, PARAMS, footprint="bbox")
    report = result.report
    assert_printable(report)
    assert report["dem_decimation"] == 4 and report["dem_cell_m"] == pytest.approx(0.04)
    assert max(report["grid_shape"]) <= PARAMS.solid_grid_cells + 1


def test_holes_in_the_data_are_filled_and_inferred():
    e, _ = _en()
    keep = np.ones(SHAPE, dtype=bool)
    keep[40:50, 60:75] = False  # a data hole (occlusion) inside the measured area
    result = print_dem(_dem(0.02 * e, keep), PARAMS, footprint="measured")
    report, mesh = result.report, result.mesh
    assert_printable(report)
    n_top = report["top_vertices"]
    assert report["filled_fraction"] == pytest.approx((~keep).sum() / n_top, rel=1e-9)
    assert (~mesh.observed[:n_top]).sum() == (~keep).sum()
    # The membrane over a plane's hole is the plane: the top stays planar (slope 0.02 × exaggeration).
    top = mesh.vertices[:n_top]
    fit = np.polyfit(top[:, 0], top[:, 2], 1)
    assert fit[0] == pytest.approx(0.02, rel=1e-6)


def test_a_region_crops_the_dem_in_its_frame_and_one_outside_is_refused():
    e, _ = _en()
    dem = _dem(0.02 * e, _l_mask())
    region = Region(e_min=101.0, e_max=103.0, n_min=-49.0, n_max=-48.0)  # the DEM's frame: origin (100, -50)
    result = print_dem(dem, PARAMS, footprint="region", region=region)
    assert_printable(result.report)
    assert result.report["footprint_m"] == pytest.approx([2.0, 1.0])
    assert result.report["bbox_mm"][:2] == pytest.approx([120.0, 60.0])
    with pytest.raises(RegionOutsideDataError):  # the L's missing quarter: inside the grid, no data
        print_dem(dem, PARAMS, footprint="region", region=Region(e_min=105.0, e_max=106.5, n_min=-47.0, n_max=-46.0))
    with pytest.raises(RegionOutsideDataError):  # beyond the grid
        print_dem(dem, PARAMS, footprint="region", region=Region(e_min=0.0, e_max=10.0, n_min=0.0, n_max=10.0))
    with pytest.raises(InputError, match="region"):
        print_dem(dem, PARAMS, footprint="region")


def test_the_larger_of_two_pieces_is_printed_at_the_full_print_resolution():
    h, w = 400, 1000  # 1 cm cells: two 4 m × 4 m pieces, 2 m apart (two pairs that do not overlap)
    height = np.full((h, w), np.nan)
    height[:, :400] = 0.0
    height[50:350, 600:900] = 0.1
    measured = np.isfinite(height)
    dem = Dem(height, np.full((h, w), 0.01), measured.astype(np.int32), measured, np.zeros(2), 0.01, "camera")
    result = print_dem(dem, PARAMS, footprint="measured")
    report = result.report
    assert_printable(report)
    # The data span 10 m (k = 4 to fit 320 cells); the printed piece, 4 m, is gridded again (k = 2).
    assert report["dem_decimation"] == 2 and report["footprint_m"] == pytest.approx([3.98, 3.98], abs=0.03)
    assert max(report["grid_shape"]) > 0.6 * PARAMS.solid_grid_cells
