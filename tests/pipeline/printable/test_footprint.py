"""The footprint masks: each mode's shape, its measured share, and the manifold guarantees."""

from __future__ import annotations

import numpy as np
import pytest

from services.worker.pipeline.geometry.heightfield import pinch_points
from services.worker.pipeline.printable.footprint import NodeBox, cell_nodes, footprint_cells, region_box
from shared.errors import DegenerateGeometryError, RegionOutsideDataError
from shared.schemas import Footprint
from tests.pipeline.printable.helpers import PARAMS

SHAPE = (81, 121)


def _wedge() -> np.ndarray:
    """A viewing wedge: narrow near the rover (row 0), wide far away, like one pair's ground."""
    ii, jj = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]]
    half = 10 + 0.6 * ii
    return np.asarray(np.abs(jj - 60) <= half, dtype=bool)


def _one_piece_no_holes(cells: np.ndarray) -> None:
    from scipy import ndimage

    assert not pinch_points(cells).any()
    assert ndimage.label(cells)[1] == 1
    assert (ndimage.binary_fill_holes(cells) == cells).all()


def test_measured_follows_the_wedge_keeps_holes_as_inferred_and_drops_strays():
    measured = _wedge()
    measured[40:44, 50:55] = False  # a small occlusion hole
    measured[5, 110] = measured[6, 110] = True  # a stray measurement far from the rest
    cells, info = footprint_cells(measured, np.ones(SHAPE, dtype=bool), Footprint.measured, PARAMS)
    _one_piece_no_holes(cells)
    nodes = cell_nodes(cells)
    assert nodes[40:44, 50:55].all()  # the hole stays in the print, as inferred terrain
    assert not nodes[5, 110]
    # The outline follows the wedge: nearly all kept nodes measured, nearly all measured kept.
    assert info["measured_node_fraction"] > 0.97
    assert (nodes & measured).sum() > 0.95 * measured.sum()
    assert info["footprint"] == "measured" and info["cells"] == int(cells.sum())


def test_measured_bridges_pieces_meeting_at_a_corner():
    measured = np.zeros(SHAPE, dtype=bool)
    measured[10:41, 10:41] = True
    measured[40:70, 40:70] = True  # shares node (40, 40) with the first block: their cells meet at a corner
    params = PARAMS.model_copy(update={"footprint_smooth_cells": 0})
    cells, _ = footprint_cells(measured, measured, Footprint.measured, params)
    _one_piece_no_holes(cells)
    nodes = cell_nodes(cells)
    assert nodes[10:41, 10:41].all() and nodes[40:70, 40:70].all()


def test_rectangle_is_the_largest_box_at_least_90_percent_measured():
    measured = _wedge()
    cells, info = footprint_cells(measured, measured, Footprint.rectangle, PARAMS)
    rows, cols = np.nonzero(cell_nodes(cells))
    box = measured[rows.min() : rows.max() + 1, cols.min() : cols.max() + 1]
    assert cell_nodes(cells).sum() == box.size  # a full rectangle of nodes
    assert box.mean() >= 0.9
    # No box one node larger on any side is still >= 90 % measured (it is locally maximal).
    for dr0, dr1, dc0, dc1 in ((-1, 0, 0, 0), (0, 1, 0, 0), (0, 0, -1, 0), (0, 0, 0, 1)):
        r0, r1, c0, c1 = rows.min() + dr0, rows.max() + dr1, cols.min() + dc0, cols.max() + dc1
        if r0 >= 0 and c0 >= 0 and r1 < SHAPE[0] and c1 < SHAPE[1]:
            assert measured[r0 : r1 + 1, c0 : c1 + 1].mean() < 0.9
    # The wedge's far part is its widest: the box sits there and is larger than the near rows' width.
    assert rows.max() == SHAPE[0] - 1
    assert info["measured_node_fraction"] >= 0.9


def test_disc_is_centred_on_the_measured_centroid_and_90_percent_measured():
    measured = np.zeros(SHAPE, dtype=bool)
    ii, jj = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]]
    measured[np.hypot(ii - 40, jj - 60) <= 25] = True
    cells, info = footprint_cells(measured, np.ones(SHAPE, dtype=bool), Footprint.disc, PARAMS)
    nodes = cell_nodes(cells)
    radius = np.hypot(ii[nodes] - 40, jj[nodes] - 60).max()
    # A measured disc of radius 25: the 90 % disc about its centre reaches 25/√0.9 ≈ 26.4 at most.
    assert 24.0 <= radius <= 26.5
    assert info["measured_node_fraction"] >= 0.9


def test_bbox_covers_the_data_and_region_its_bounds():
    data = np.zeros(SHAPE, dtype=bool)
    data[10:50, 20:90] = True
    cells, info = footprint_cells(data, data, Footprint.bbox, PARAMS)
    assert cells.sum() == 39 * 69 and info["measured_node_fraction"] == 1.0
    box = region_box((30.0, 60.0, 20.0, 30.0), np.zeros(2), 1.0, SHAPE)
    assert box == NodeBox(20, 30, 30, 60)
    cells, _ = footprint_cells(data, data, Footprint.region, PARAMS, region=box)
    assert cells.sum() == 10 * 30


def test_a_region_without_measured_terrain_is_refused_with_its_code():
    data = np.zeros(SHAPE, dtype=bool)
    data[10:50, 20:90] = True
    box = region_box((95.0, 110.0, 60.0, 70.0), np.zeros(2), 1.0, SHAPE)
    with pytest.raises(RegionOutsideDataError) as err:
        footprint_cells(data, data, Footprint.region, PARAMS, region=box)
    assert err.value.code == "region_outside_data"
    assert region_box((500.0, 600.0, 0.0, 10.0), np.zeros(2), 1.0, SHAPE) is None
    with pytest.raises(RegionOutsideDataError):
        footprint_cells(data, data, Footprint.region, PARAMS, region=None)


def test_nothing_measured_is_degenerate():
    empty = np.zeros(SHAPE, dtype=bool)
    for mode in (Footprint.measured, Footprint.rectangle, Footprint.disc, Footprint.bbox):
        with pytest.raises(DegenerateGeometryError):
            footprint_cells(empty, empty, mode, PARAMS)


def test_measured_gives_back_a_wide_bay_the_closing_sealed_and_keeps_enclosed_holes():
    ii, jj = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]]
    bay = np.hypot(ii - 55, jj - 60) <= 12  # unmeasured ground 24 nodes across ...
    measured = _wedge() & ~bay
    measured[66:, 58:63] = False  # ... open to the outside through a mouth 5 nodes wide: the closing seals it
    data = np.ones(SHAPE, dtype=bool)
    cells, info = footprint_cells(measured, data, Footprint.measured, PARAMS)
    _one_piece_no_holes(cells)
    nodes = cell_nodes(cells)
    assert nodes[bay].mean() < 0.05  # the walls go round the bay: it is not printed as fill
    assert info["measured_node_fraction"] > 0.97 and (nodes & measured).sum() > 0.95 * measured.sum()
    # The same area enclosed by measurement (no mouth) cannot be cut out: it stays, as inferred terrain.
    enclosed = _wedge() & ~bay
    cells, _ = footprint_cells(enclosed, data, Footprint.measured, PARAMS)
    _one_piece_no_holes(cells)
    assert cell_nodes(cells)[bay].all()
    # A narrow notch is what the closing is for: bridged, not a bay.
    notched = _wedge()
    notched[70:, 59:62] = False
    cells, _ = footprint_cells(notched, data, Footprint.measured, PARAMS)
    assert cell_nodes(cells)[72:79, 59:62].all()
