"""Several disjoint measured pieces printed as one solid joined by a base-level plinth."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from services.worker.pipeline.export import PLINTH_RGB, vertex_colors
from services.worker.pipeline.geometry.dem import Dem
from services.worker.pipeline.geometry.mesh import terrain_inferred_fraction
from services.worker.pipeline.printable import make_printable, print_dem
from services.worker.pipeline.printable.islands import bridge_pieces, kept_pieces
from services.worker.pipeline.printable.verdict import PrintableResult
from services.worker.pipeline.types import Mesh
from tests.pipeline.printable.helpers import PARAMS, WORLD_UP_IN_CAMERA, sine_sheet
from tests.utils.meshes import assert_printable

CELL = 0.02  # metres
SHAPE = (200, 300)  # (H, W): 4 m north × 6 m east


def _dem(pieces: list[tuple[slice, slice, float]]) -> Dem:
    """Flat-topped pieces at their own heights (metres) on an otherwise empty grid."""
    height = np.full(SHAPE, np.nan)
    for rows, cols, h in pieces:
        height[rows, cols] = h
    data = np.isfinite(height)
    return Dem(height, np.where(data, 0.01, np.nan), data.astype(np.int32), data.copy(), np.zeros(2), CELL, "camera")


def _top(result: PrintableResult) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The top vertices (k, 3) mm, their plinth and observed flags."""
    mesh = result.mesh
    n_top = result.report["top_vertices"]
    plinth = np.zeros(mesh.n_vertices, dtype=bool) if mesh.plinth is None else mesh.plinth
    return mesh.vertices[:n_top], plinth[:n_top], mesh.observed[:n_top]


TWO = [(slice(20, 180), slice(10, 110), 0.30), (slice(40, 160), slice(190, 290), 0.10)]
THREE = [(slice(10, 90), slice(10, 100), 0.20), (slice(120, 190), slice(20, 110), 0.40),
         (slice(50, 150), slice(200, 290), 0.10)]  # fmt: skip


@pytest.mark.parametrize("pieces", [TWO, THREE], ids=["two", "three"])
def test_every_piece_is_printed_in_one_solid_joined_by_a_plinth_at_base_level(pieces):
    dem = _dem(pieces)
    result = print_dem(dem, PARAMS, footprint="measured")
    report = result.report
    assert_printable(report)  # one watertight, manifold, positive-volume solid
    assert report["pieces"] == len(pieces) and report["plinth_cells"] > 0
    areas = np.array([(r.stop - r.start) * (c.stop - c.start) for r, c, _ in pieces], dtype=float)
    assert sorted(report["piece_shares"], reverse=True) == pytest.approx(sorted(areas / areas.sum(), reverse=True),
                                                                          abs=0.03)  # fmt: skip
    top, plinth, observed = _top(result)
    base = report["base_thickness_mm"]
    # The plinth is at base level and neither terrain class: not observed, no sigma.
    assert plinth.any() and np.allclose(top[plinth, 2], base)
    assert not observed[plinth].any()
    assert np.isnan(result.mesh.sigma[: top.shape[0]][plinth]).all()
    # Each piece's top is present at its own height (print mm through the transform).
    z_scale, z0 = result.transform[2, 2], result.transform[2, 3]
    for rows, cols, h in pieces:
        e = np.array([cols.start + 5, cols.stop - 6]) * CELL
        n = np.array([rows.start + 5, rows.stop - 6]) * CELL
        xy = result.transform[:2, :2] @ np.array([e.mean(), n.mean()]) + result.transform[:2, 3]
        near = np.hypot(top[:, 0] - xy[0], top[:, 1] - xy[1]) < 2.0
        assert near.any() and np.allclose(top[near, 2], h * z_scale + z0, atol=1e-6)
        assert observed[near].all()
    # The plinth is excluded from the top's fractions: every piece is measured, so 0 inferred.
    assert terrain_inferred_fraction(result.mesh) == pytest.approx(0.0, abs=1e-9)
    assert report["measured_node_fraction"] == pytest.approx(1.0)
    # The plinth's vertices carry the neutral colour in OBJ/PLY/3MF.
    assert (vertex_colors(result.mesh)[: top.shape[0]][plinth] == PLINTH_RGB).all()
    # The plinth is a thin strip, not a fill of the bounding box.
    assert report["plinth_cells"] < 0.2 * report["cells"]


def test_a_speck_below_the_size_knob_is_dropped():
    speck = (slice(90, 100), slice(150, 160), 0.5)  # 100 cells: 0.6 % of the larger piece
    result = print_dem(_dem([*TWO, speck]), PARAMS, footprint="measured")
    assert_printable(result.report)
    assert result.report["pieces"] == 2
    top, _, _ = _top(result)
    z_speck = 0.5 * result.transform[2, 2] + result.transform[2, 3]
    assert top[:, 2].max() < z_speck - 1.0  # the speck's height is nowhere on the print


def test_one_piece_prints_as_before_without_a_plinth():
    one = [TWO[0]]
    result = print_dem(_dem(one), PARAMS, footprint="measured")
    assert_printable(result.report)
    assert result.mesh.plinth is None
    assert "pieces" not in result.report and "plinth_cells" not in result.report
    # The same print as when only the largest piece is ever kept.
    largest = print_dem(_dem(TWO), PARAMS.model_copy(update={"footprint_min_piece_share": 1.0}), footprint="measured")
    assert largest.mesh.plinth is None and largest.report["cells"] == result.report["cells"]


def test_kept_pieces_and_bridges_form_one_four_connected_piece():
    mask = np.zeros((60, 80), dtype=bool)
    mask[5:20, 5:20] = True
    mask[40:55, 50:75] = True
    mask[8:12, 60:64] = True  # 16 cells: below 10 % of 375
    pieces = kept_pieces(mask, 0.1)
    assert [int(p.sum()) for p in pieces] == [375, 225]
    strips = bridge_pieces(pieces, 3.0)
    joined = strips | pieces[0] | pieces[1]
    _, n = ndimage.label(joined)  # 4-connected
    assert n == 1
    assert not (strips & ~joined).any() and strips.sum() < 0.5 * (pieces[0].sum() + pieces[1].sum())
    assert not bridge_pieces(pieces[:1], 3.0).any()


def test_a_single_pair_surface_of_two_measured_patches_prints_both_on_a_plinth():
    sheet = sine_sheet(amp=0.03)
    x = np.linspace(-1.0, 1.0, 121)
    col = np.tile(np.arange(121), 81)
    # Keep the faces over |x| > 0.4 m: two equal patches 0.8 m apart.
    side = np.abs(x[col[sheet.faces]]).min(axis=1) > 0.4
    mesh = Mesh(sheet.vertices, sheet.faces[side], sheet.observed)
    result = make_printable(mesh, "solid", PARAMS, up=WORLD_UP_IN_CAMERA, footprint="measured")
    assert_printable(result.report)
    assert result.report["pieces"] == 2 and result.report["piece_shares"] == pytest.approx([0.5, 0.5], abs=0.05)
    top, plinth, _ = _top(result)
    assert plinth.any() and np.allclose(top[plinth, 2], result.report["base_thickness_mm"])
    assert terrain_inferred_fraction(result.mesh) < 0.02
