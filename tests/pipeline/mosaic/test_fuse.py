"""Fusion of synthetic views with known terrain: accuracy, honesty, outlier rejection, no streaks."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from services.worker.pipeline.geometry.dem import Dem, FramePoints
from services.worker.pipeline.mosaic import fuse
from services.worker.pipeline.mosaic.fill import fill_region
from services.worker.pipeline.mosaic.fuse import cell_statistics, grid_index, height_sigma
from services.worker.pipeline.mosaic.overlap import overlap_disagreement
from services.worker.pipeline.params import DEFAULT_PARAMS
from tests.pipeline.mosaic.scenes import FB_PX_M, Terrain, rocky_terrain, view_points

PARAMS = DEFAULT_PARAMS.mosaic


@pytest.fixture(scope="module")
def terrain() -> Terrain:
    return rocky_terrain(0)


@pytest.fixture(scope="module")
def views(terrain: Terrain) -> list[FramePoints]:
    return [view_points(terrain, 0.0, pair_id="a", seed=1), view_points(terrain, 70.0, pair_id="b", seed=2)]


def _errors(dem: Dem, terrain: Terrain) -> np.ndarray:
    e, n = dem.cell_centres()
    ee, nn = np.meshgrid(e, n)
    return dem.height - terrain.height(ee, nn)


def test_fused_heights_match_the_terrain_and_sigma_is_honest(views: list[FramePoints], terrain: Terrain) -> None:
    dem = fuse(views, PARAMS)
    err = np.abs(_errors(dem, terrain))
    m = dem.measured
    assert dem.frame == "rover(site=1,drive=1)"
    assert m.sum() > 1000 and np.median(err[m]) < 0.02 and np.percentile(err[m], 95) < 0.06
    assert (err[m] <= 2.0 * dem.sigma[m]).mean() >= 0.85
    assert (dem.count[m] >= 1).all() and (dem.count[~m] == 0).all()
    # Inferred (filled) cells carry a sigma that is honest too and larger than their neighbours'.
    filled = np.isfinite(dem.height) & ~m
    assert filled.any() and (err[filled] <= 2.0 * dem.sigma[filled]).mean() >= 0.85
    assert np.nanmedian(dem.sigma[filled]) > np.nanmedian(dem.sigma[m])


def test_two_views_cover_more_than_one_and_agree_in_their_overlap(views: list[FramePoints]) -> None:
    one, both = fuse(views[:1], PARAMS), fuse(views, PARAMS)
    assert both.measured.sum() * both.cell_m**2 > 1.5 * one.measured.sum() * one.cell_m**2
    agreement = overlap_disagreement(views, both, PARAMS)
    assert agreement["overlap_cells"] > 20
    assert agreement["overlap_disagreement_median_m"] < 0.03


def test_gross_outliers_of_one_view_are_rejected(views: list[FramePoints], terrain: Terrain) -> None:
    rng = np.random.default_rng(5)
    bad = views[1]
    pts = bad.points.copy()
    hit = rng.random(len(pts)) < 0.1
    pts[hit, 2] += rng.choice([-1.0, 1.0], int(hit.sum())) * rng.uniform(0.3, 1.0, int(hit.sum()))
    dem = fuse([views[0], replace(bad, points=pts)], PARAMS)
    err = np.abs(_errors(dem, terrain))
    finite = np.isfinite(err)
    assert np.percentile(err[dem.measured], 95) < 0.06
    assert np.percentile(err[finite], 99) < 0.15  # no cell keeps a 0.3-1 m outlier


def test_far_rays_smeared_behind_rocks_do_not_streak() -> None:
    # Rocks at 8-11 m; a stereo matcher spreads a rock's top disparity onto the ground behind it
    # (its silhouette), so points along those rays land up to 2 m behind the rock at rock-top
    # height, with the large sigma_d the matcher gives depth edges.
    rocks = np.array([[x, y, 0.5, 0.3] for x in (-3.0, 0.0, 3.0) for y in (8.0, 11.0)])
    terrain = Terrain(rocks)
    view = view_points(terrain, 0.0, pair_id="a", seed=3, rows=120, cols=200, fov_deg=60.0)
    pts, sig = view.points.copy(), view.sigma.copy()
    rng = np.random.default_rng(4)
    on_rock = np.zeros(len(pts), dtype=bool)
    for re, rn, rad, _ in rocks:
        on_rock |= np.hypot(pts[:, 0] - re, pts[:, 1] - rn) < rad
    smear = on_rock & (rng.random(len(pts)) < 0.5)
    ray = pts[smear] - view.camera_center
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    shift = rng.uniform(0.5, 2.0, int(smear.sum()))
    pts[smear, :2] += ray[:, :2] / np.linalg.norm(ray[:, :2], axis=1, keepdims=True) * shift[:, None]
    r = np.linalg.norm(pts[smear] - view.camera_center, axis=1)
    sig[smear] = r**2 * 3.0 / FB_PX_M  # sigma_d of a depth edge: ~3 px
    smeared = replace(view, points=pts, sigma=sig)

    def behind(dem_like_e: np.ndarray, dem_like_n: np.ndarray) -> np.ndarray:
        mask = np.zeros(dem_like_e.shape, dtype=bool)
        for re, rn, rad, _ in rocks:
            d = np.hypot(re, rn)
            ue, un = re / d, rn / d
            along = (dem_like_e - re) * ue + (dem_like_n - rn) * un
            across = np.abs(-(dem_like_e - re) * un + (dem_like_n - rn) * ue)
            mask |= (along > rad) & (along < rad + 2.0) & (across < rad / 2)
        return mask

    dem = fuse([smeared], PARAMS)
    e, n = dem.cell_centres()
    ee, nn = np.meshgrid(e, n)
    zone = behind(ee, nn) & np.isfinite(dem.height)
    assert zone.sum() > 20
    ours = dem.height[zone] - terrain.height(ee, nn)[zone]
    # The same samples averaged per cell without sigma weights or rejection streak.
    origin, shape, flat = grid_index(smeared.points, dem.cell_m)
    total = np.bincount(flat, weights=smeared.points[:, 2], minlength=shape[0] * shape[1])
    count = np.bincount(flat, minlength=shape[0] * shape[1])
    naive = np.where(count > 0, total / np.maximum(count, 1), np.nan).reshape(shape)
    ne, nn2 = np.meshgrid(origin[0] + dem.cell_m * np.arange(shape[1]), origin[1] + dem.cell_m * np.arange(shape[0]))
    naive_zone = behind(ne, nn2) & np.isfinite(naive)
    naive_err = naive[naive_zone] - terrain.height(ne, nn2)[naive_zone]
    assert np.percentile(naive_err, 95) > 0.1  # the test scene does streak
    assert np.percentile(ours, 95) < 0.05 and np.max(ours) < 0.1


def test_height_sigma_is_small_for_steep_rays_and_grows_for_grazing_ones() -> None:
    centre = np.array([0.0, 0.0, 2.0])
    pts = np.array([[0.0, 0.0, 0.0], [0.0, 20.0, 0.0]])
    sig = height_sigma(pts, np.array([0.1, 0.1]), centre, 0.3)
    assert sig[0] == pytest.approx(0.1)
    steep_vertical = 2.0 / np.hypot(2.0, 20.0)
    assert sig[1] == pytest.approx(0.1 * np.sqrt(steep_vertical**2 + 0.09 * (1 - steep_vertical**2)))


def test_cell_statistics_weighted_median_rejects_the_minority() -> None:
    cells = np.array([0, 0, 0, 0, 1, 1])
    h = np.array([1.0, 1.01, 0.99, 3.0, 2.0, 2.0])
    s = np.array([0.01, 0.01, 0.01, 0.01, 0.01, 0.02])
    stats = cell_statistics(cells, h, s, 3, PARAMS)
    assert stats.height[0] == pytest.approx(1.0, abs=1e-6) and stats.count[0] == 3
    assert not stats.inlier[3] and stats.rejected_fraction[0] == pytest.approx(0.25)
    assert np.isnan(stats.height[2]) and stats.count[2] == 0
    # Two equal samples: sigma is their own (1/sqrt(sum w)), the spread adds nothing.
    assert stats.height[1] == pytest.approx(2.0) and stats.sigma[1] == pytest.approx(1 / np.sqrt(1e4 + 2.5e3))


def test_fill_region_takes_interior_holes_only() -> None:
    measured = np.ones((40, 40), dtype=bool)
    measured[18:22, 18:22] = False  # a 4-cell hole
    measured[:, 35:] = False  # the data's edge
    region = fill_region(measured, 8.0)
    assert region[18:22, 18:22].all() and not region[:, 36:].any()


def test_sparse_far_field_is_measured_on_coarser_levels_honestly(terrain: Terrain) -> None:
    # Few image rows reaching far: at the DEM's cell many far cells hold no sample.
    view = view_points(terrain, 30.0, pair_id="sparse", seed=6, rows=60, cols=300, max_range=20.0)
    fine_only = fuse([view], PARAMS.model_copy(update={"coarse_levels": 0}))
    pyramid = fuse([view], PARAMS)
    assert pyramid.cell_m == fine_only.cell_m
    coarse = pyramid.measured & ~fine_only.measured
    assert coarse.sum() > 0.1 * fine_only.measured.sum() and not (fine_only.measured & ~pyramid.measured).any()
    err = np.abs(_errors(pyramid, terrain))
    assert np.median(err[coarse]) < 0.03 and (err[coarse] <= 2.0 * pyramid.sigma[coarse]).mean() >= 0.85
    # Coarse cells know less than fine ones and say so.
    assert np.median(pyramid.sigma[coarse]) > np.median(pyramid.sigma[fine_only.measured])
