"""The mosaic benchmark's figures on analytic grids: errors, measured share, roughness, sigma honesty."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.common.dem_truth import PrintTop, laplacian_rms, mesh_top, resample, top_metrics
from services.worker.pipeline.geometry.dem import Dem


def wavy_dem(cell: float = 0.02, half: float = 12.0) -> Dem:
    axis = np.arange(-half, half + cell / 2, cell)
    e, n = np.meshgrid(axis, axis)
    h = 0.1 * np.sin(e / 1.3) * np.cos(n / 0.9) + 0.01 * e
    ones = np.ones(h.shape, dtype=bool)
    return Dem(h, np.zeros_like(h), ones.astype(np.int32), ones, np.array([axis[0], axis[0]]), cell, "test")


def top_on_grid(truth: Dem, cell: float, fn, sigma: float = 0.01, measured_share: float = 1.0) -> PrintTop:
    axis = np.arange(-10.5, 10.5 + cell / 2, cell)
    e, n = np.meshgrid(axis, axis)
    h = 0.1 * np.sin(e / 1.3) * np.cos(n / 0.9) + 0.01 * e + fn(e, n)
    inside = np.ones(h.shape, dtype=bool)
    measured = e < -10.5 + 21.0 * measured_share
    return PrintTop(h, inside, measured, np.full(h.shape, sigma), np.array([axis[0], axis[0]]), cell)


def test_resample_reproduces_a_plane_exactly_and_is_nan_off_the_grid() -> None:
    axis = np.arange(0.0, 1.01, 0.1)
    e, n = np.meshgrid(axis, axis)
    ones = np.ones(e.shape, dtype=bool)
    dem = Dem(2 * e - n + 3, np.zeros_like(e), ones.astype(np.int32), ones, np.zeros(2), 0.1, "t")
    pe, pn = np.array([0.05, 0.77, 1.0, 1.2]), np.array([0.33, 0.5, 1.0, 0.5])
    z = resample(dem, pe, pn)
    assert z[:3] == pytest.approx(2 * pe[:3] - pn[:3] + 3)
    assert np.isnan(z[3])


def test_exact_top_has_no_error_and_unit_roughness() -> None:
    truth = wavy_dem()
    m = top_metrics(top_on_grid(truth, 0.05, lambda e, n: 0.0 * e), truth)
    assert m["error_median_m"] < 1e-4 and m["error_p95_m"] < 1e-3
    assert m["roughness_ratio"] == pytest.approx(1.0, abs=0.02)
    assert m["measured_fraction"] == 1.0 and m["within_2sigma"] == 1.0
    # Only cells within 10 m of the rover count: a disc of radius 10 m at 5 cm cells.
    assert m["cells"] == pytest.approx(np.pi * 10.0**2 / 0.05**2, rel=0.01)


def test_noise_raises_error_and_roughness_and_sigma_honesty_follows_the_noise() -> None:
    truth = wavy_dem()
    rng = np.random.default_rng(0)
    noise = rng.normal(0.0, 0.02, (421, 421))
    top = top_on_grid(truth, 0.05, lambda e, n: noise, sigma=0.02)
    m = top_metrics(top, truth)
    # |N(0, 2 cm)|: median 0.674 sigma, 95th percentile 1.96 sigma; 95 % within 2 sigma.
    assert m["error_median_m"] == pytest.approx(0.674 * 0.02, rel=0.05)
    assert m["error_p95_m"] == pytest.approx(1.96 * 0.02, rel=0.05)
    assert m["within_2sigma"] == pytest.approx(0.954, abs=0.01)
    assert m["roughness_ratio"] > 3.0
    over = top_metrics(top_on_grid(truth, 0.05, lambda e, n: noise, sigma=0.005), truth)
    assert over["within_2sigma"] < 0.5  # an overconfident sigma is caught


def test_measured_fraction_counts_only_measured_cells_of_the_top() -> None:
    truth = wavy_dem()
    m = top_metrics(top_on_grid(truth, 0.05, lambda e, n: 0.0 * e, measured_share=0.5), truth)
    assert m["measured_fraction"] == pytest.approx(0.5, abs=0.01)


def test_laplacian_of_a_paraboloid() -> None:
    cell = 0.1
    axis = np.arange(-2, 2 + cell / 2, cell)
    e, n = np.meshgrid(axis, axis)
    rms, count = laplacian_rms(e**2 + 3 * n**2, np.ones(e.shape, dtype=bool))
    assert rms == pytest.approx(8 * cell**2)  # ∇² = 2 + 6, times cell² for the 5-point stencil
    assert count == (axis.size - 2) ** 2


def test_mesh_top_rasterises_the_top_with_its_measured_flags() -> None:
    # Two triangles over the unit square, one corner inferred.
    v = np.array([[0, 0, 0.0], [1, 0, 0.0], [1, 1, 1.0], [0, 1, 1.0]])
    f = np.array([[0, 1, 2], [0, 2, 3]])
    top = mesh_top(v, f, np.array([True, True, True, False]), 0.25, (0.0, 0.0, 1.0, 1.0))
    assert top.inside.all()
    assert top.height[:, 0] == pytest.approx(np.arange(5) * 0.25)
    assert top.measured[0, -1] and not top.measured[-1, 0]


def test_printed_top_maps_a_dem_print_back_to_the_dem() -> None:
    from benchmarks.common.dem_truth import printed_top
    from services.worker.pipeline import printable
    from services.worker.pipeline.params import DEFAULT_PARAMS

    cell = 0.05
    axis = np.arange(-3.0, 3.0 + cell / 2, cell)
    e, n = np.meshgrid(axis, axis)
    h = 0.2 * np.exp(-(e**2 + n**2) / 2.0) + 0.02 * e
    measured = e < 1.5
    dem = Dem(h, np.full(h.shape, 0.01), measured.astype(np.int32), measured, np.array([axis[0], axis[0]]), cell, "t")
    printed = printable.print_dem(dem, DEFAULT_PARAMS.printing, footprint="bbox", vertical_exaggeration=2.0)
    top = printed_top(printed.mesh, printed.transform, float(printed.report.get("dem_cell_m", cell)))
    m = top_metrics(top, dem, radius_m=2.5)
    assert m["error_p95_m"] < 0.005  # heights back in metres, exaggeration undone
    assert m["measured_fraction"] == pytest.approx(np.mean(measured[np.hypot(e, n) <= 2.5]), abs=0.03)
    assert m["sigma_median_m"] == pytest.approx(0.01, rel=0.05)
