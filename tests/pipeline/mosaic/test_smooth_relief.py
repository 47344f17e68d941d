"""σ-aware smoothing, floating-cluster rejection and per-pair σ of the fusion, on synthetic DEMs and views."""

from __future__ import annotations

import numpy as np

from services.worker.pipeline.geometry.dem import FramePoints
from services.worker.pipeline.mosaic import fuse
from services.worker.pipeline.mosaic.fuse import cell_statistics
from services.worker.pipeline.mosaic.relief import relief_outliers
from services.worker.pipeline.mosaic.smooth import sigma_smooth
from services.worker.pipeline.params import DEFAULT_PARAMS

PARAMS = DEFAULT_PARAMS.mosaic


def _laplacian_rms(z: np.ndarray) -> float:
    lap = z[:-2, 1:-1] + z[2:, 1:-1] + z[1:-1, :-2] + z[1:-1, 2:] - 4.0 * z[1:-1, 1:-1]
    return float(np.sqrt(np.mean(lap**2)))


def test_smoothing_reduces_noise_and_keeps_a_step_larger_than_its_sigma() -> None:
    rng = np.random.default_rng(0)
    jj = np.arange(60)[None, :].repeat(50, axis=0).astype(float)
    truth = 0.01 * jj + np.where(jj >= 30, 0.15, 0.0)  # a slope and a 15 cm step (a rock's edge)
    sigma = np.full(truth.shape, 0.005)
    noisy = truth + rng.normal(0.0, 0.005, truth.shape)
    measured = np.ones(truth.shape, dtype=bool)
    out = sigma_smooth(noisy, sigma, measured, PARAMS)
    away = np.abs(jj - 29.5) > 2
    # Noise: the Laplacian of the top (what the print shows as roughness) at least halves.
    assert _laplacian_rms(out - truth) < 0.5 * _laplacian_rms(noisy - truth)
    assert np.sqrt(np.mean((out - truth)[away] ** 2)) < np.sqrt(np.mean((noisy - truth)[away] ** 2))
    # The step, 30 σ high, stays a step: the cells either side keep their sides' heights.
    step = out[:, 30] - out[:, 29]
    assert np.all(np.abs(step - 0.16) < 0.02)
    # A plane is left as it is (a symmetric kernel keeps slopes).
    plane = sigma_smooth(0.01 * jj, sigma, measured, PARAMS)
    assert np.allclose(plane[:, 2:-2], (0.01 * jj)[:, 2:-2], atol=1e-12)  # two passes reach 2 cells in from the edge


def test_smoothing_moves_only_measured_cells_and_a_well_measured_cell_little() -> None:
    z = np.zeros((9, 9))
    z[4, 4] = 0.01
    sigma = np.full(z.shape, 0.01)
    measured = np.ones(z.shape, dtype=bool)
    measured[0, :] = False
    z[0, :] = 5.0  # an unmeasured row: neither smoothed nor averaged in
    sure = sigma.copy()
    sure[4, 4] = 0.0005  # the centre is known 20× better than its neighbours
    loose = sigma_smooth(z, sigma, measured, PARAMS)
    tight = sigma_smooth(z, sure, measured, PARAMS)
    assert np.all(loose[0] == 5.0) and np.all(loose[1:] < 1.0)
    assert loose[4, 4] < 0.005 < tight[4, 4]
    assert np.array_equal(sigma_smooth(z, sigma, measured, PARAMS.model_copy(update={"smooth_passes": 0})), z)


def test_relief_outliers_flag_a_floating_patch_and_keep_rocks() -> None:
    cell = 0.03
    ii, jj = np.mgrid[0:100, 0:100]
    e, n = jj * cell, ii * cell
    ground = 0.02 * e
    rock = 0.25 * np.exp(-((e - 1.0) ** 2 + (n - 1.0) ** 2) / (2 * 0.15**2))  # 60 cm across, 25 cm high
    boulder = np.where(np.hypot(e - 2.2, n - 2.2) < 0.3, 0.35, 0.0)  # flat-topped, steep-sided
    height = ground + rock + boulder
    patch = (np.abs(e - 2.2) < 0.25) & (np.abs(n - 0.8) < 0.2)
    height[patch] = 2.2  # mismatches 2 m up, a patch of ~17 × 14 cells
    height[:, :5] = np.nan  # no data at one edge
    out = relief_outliers(height, cell, PARAMS)
    assert out[patch].all()
    assert not out[~patch].any()


def test_fuse_drops_a_floating_cluster_and_its_samples_leave_the_coarse_levels() -> None:
    # Dense ground seen from a mast camera (4 × 4 m, ~10 samples per 3 cm), a gentle swell and one rock.
    rng = np.random.default_rng(2)
    e = rng.uniform(-2.0, 2.0, 160_000)
    n = rng.uniform(3.0, 7.0, 160_000)

    def ground(e: np.ndarray, n: np.ndarray) -> np.ndarray:
        out: np.ndarray = 0.03 * np.sin(e) + 0.2 * np.exp(-((e + 1.0) ** 2 + (n - 4.0) ** 2) / (2 * 0.12**2))
        return out

    u = ground(e, n) + rng.normal(0.0, 0.003, e.size)
    # Where the ground was not seen, a matcher put a dense patch (0.5 m) of points 2.2 m up.
    patch = (np.abs(e - 0.5) < 0.25) & (np.abs(n - 5.0) < 0.25)
    u[patch] = 2.2 + rng.normal(0.0, 0.003, int(patch.sum()))
    points = np.column_stack([e, n, u])
    view = FramePoints("a", points, np.full(e.size, 0.003), np.zeros((e.size, 3), np.uint8),
                       np.array([0.0, 0.0, 1.9]), "rover(site=1,drive=1)")  # fmt: skip
    dem = fuse([view], PARAMS)
    ec, nc = dem.cell_centres()
    ee, nn = np.meshgrid(ec, nc)
    err = np.abs(dem.height - ground(ee, nn))
    around = (np.abs(ee - 0.5) < 0.6) & (np.abs(nn - 5.0) < 0.6)
    assert np.nanmax(err[around & dem.measured]) < 0.05  # no measured cell keeps the patch, nor a coarse blend of it
    assert dem.measured[around].mean() > 0.5  # the ground around the patch is still measured
    rock = np.hypot(ee + 1.0, nn - 4.0) < 0.1
    assert dem.measured[rock].all() and np.max(dem.height[rock]) > 0.15  # the rock stays


def test_spread_of_one_pair_counts_once_but_two_pairs_agreeing_count_twice() -> None:
    rng = np.random.default_rng(1)
    h = rng.normal(0.0, 0.02, 200)
    s = np.full(200, 0.002)
    cells = np.zeros(200, dtype=np.int64)
    one = cell_statistics(cells, h, s, 1, PARAMS, np.zeros(200, dtype=np.int64))
    two = cell_statistics(cells, h, s, 1, PARAMS, np.arange(200) % 2)
    independent = cell_statistics(cells, h, s, 1, PARAMS)
    # 200 correlated samples of one pair: the mean is no better than their spread says.
    assert one.sigma[0] > 0.9 * np.sqrt(one.spread[0])
    assert two.sigma[0] < one.sigma[0] and np.isclose(two.sigma[0] ** 2, 1 / (200 / 0.002**2) + two.spread[0] / 2)
    assert independent.sigma[0] < two.sigma[0]
