"""dem.tif written and read back, GeoTIFF DEMs refused with their codes, the sigma colour ramp."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rasterio
from rasterio.transform import Affine

from services.worker import prepare
from services.worker.pipeline import export
from services.worker.pipeline.demfiles import BANDS, NO_SIGMA_RGB, NODATA, RAMP_MAX_MM, sigma_colors, sigma_summary
from services.worker.pipeline.geometry.dem import Dem
from services.worker.pipeline.types import Mesh
from shared.errors import (
    DemBandsError,
    DemError,
    DemGeoreferenceError,
    DemNoDataError,
    DemTooLargeError,
    InputError,
)

LIMIT = 10_000_000
#: Mars 2000 equidistant cylindrical (metres): an orbital DTM's usual projection.
MARS_EQC = "IAU_2015:49910"


def _dem(frame: str = "rover(site=17,drive=1064)") -> Dem:
    h, w = 30, 40
    e, n = np.meshgrid(np.arange(w) * 0.1, np.arange(h) * 0.1)
    height = 0.3 * np.sin(e) + 0.1 * n  # rises northward: a flipped file would show
    data = np.hypot(e - 2.0, n - 1.5) < 1.4
    return Dem(
        np.where(data, height, np.nan), np.where(data, 0.01 + 0.001 * e, np.nan),
        np.where(data, 3, 0).astype(np.int32), data & (e < 3.0), np.array([12.5, -7.25]), 0.1, frame,
    )  # fmt: skip


def from_origin(west: float, north: float, dx: float, dy: float) -> Affine:
    return Affine(dx, 0.0, west, 0.0, -dy, north)


def _write(path: Path, array: np.ndarray, **profile: object) -> Path:
    bands = array if array.ndim == 3 else array[None]
    base = {"driver": "GTiff", "height": bands.shape[1], "width": bands.shape[2], "count": bands.shape[0],
            "dtype": bands.dtype.name}  # fmt: skip
    with rasterio.open(path, "w", **{**base, **profile}) as dst:
        dst.write(bands)
    return path


def test_dem_tif_round_trips_every_grid_the_origin_and_the_frame(tmp_path):
    dem = _dem()
    export.write_dem_geotiff(tmp_path / "dem.tif", dem)
    with rasterio.open(tmp_path / "dem.tif") as src:
        assert src.count == 4 and tuple(src.descriptions) == BANDS
        assert src.nodata == NODATA and src.tags()["MARSPRINT_FRAME"] == dem.frame
        # North-up: the first row is the DEM's northernmost; cell centres where the DEM puts them.
        assert src.transform.e < 0
        assert src.xy(src.height - 1, 0) == pytest.approx((12.5, -7.25))
        top_row = src.read(1, masked=True)[0]
    assert np.ma.filled(top_row, np.nan) == pytest.approx(dem.height[-1], nan_ok=True, rel=1e-6)
    back = prepare.load_dem(tmp_path / "dem.tif", max_pixels=LIMIT)
    assert back.frame == dem.frame and back.cell_m == pytest.approx(0.1)
    assert back.origin == pytest.approx(dem.origin)
    assert np.allclose(back.height, dem.height, equal_nan=True, rtol=1e-6)
    assert np.allclose(back.sigma, dem.sigma, equal_nan=True, rtol=1e-6)
    assert (back.count == dem.count).all() and (back.measured == dem.measured).all()


def test_an_orbital_one_band_dtm_reads_as_measured_metres(tmp_path):
    heights = np.linspace(-2500.0, -2400.0, 50 * 60, dtype=np.float32).reshape(50, 60)
    heights[:5, :5] = -3.4e38  # the DTM's nodata
    path = _write(tmp_path / "dtm.tif", heights, crs=MARS_EQC, transform=from_origin(1000.0, 5000.0, 2.0, 2.0),
                  nodata=-3.4e38)  # fmt: skip
    dem = prepare.load_dem(path, max_pixels=LIMIT)
    assert dem.cell_m == 2.0 and dem.frame == MARS_EQC
    assert dem.origin == pytest.approx([1001.0, 5000.0 - 50 * 2.0 + 1.0])
    assert np.isnan(dem.height[-5:, :5]).all()  # the file's first rows are the DEM's last (north)
    assert dem.measured.sum() == 50 * 60 - 25 and np.isnan(dem.sigma).all() and (dem.count == 0).all()
    assert dem.height[0, 0] == pytest.approx(heights[-1, 0])


@pytest.mark.filterwarnings("ignore::rasterio.errors.NotGeoreferencedWarning")
def test_what_is_not_a_dem_is_refused_with_its_code(tmp_path):
    ok = {"crs": MARS_EQC, "transform": from_origin(0.0, 100.0, 1.0, 1.0)}
    grid = np.ones((20, 20), dtype=np.float32)
    (tmp_path / "notes.tif").write_bytes(b"this is not a raster at all")
    cases: list[tuple[Path, type[InputError], str]] = [
        (tmp_path / "notes.tif", DemError, "invalid_dem"),
        (_write(tmp_path / "photo.tif", np.zeros((3, 20, 20), np.uint8), **ok), DemBandsError, "dem_bands_unsupported"),
        (_write(tmp_path / "pixels.tif", grid), DemGeoreferenceError, "dem_not_georeferenced"),
        (_write(tmp_path / "degrees.tif", grid, crs="IAU_2015:49900", transform=from_origin(0, 10, 0.01, 0.01)),
         DemGeoreferenceError, "dem_not_georeferenced"),
        (_write(tmp_path / "stretched.tif", grid, crs=MARS_EQC, transform=from_origin(0, 10, 1.0, 2.0)),
         DemGeoreferenceError, "dem_not_georeferenced"),
        (_write(tmp_path / "rotated.tif", grid, crs=MARS_EQC, transform=Affine(1.0, 0.2, 0, 0.2, -1.0, 10)),
         DemGeoreferenceError, "dem_not_georeferenced"),
        (_write(tmp_path / "empty.tif", np.full((20, 20), -9999, np.float32), nodata=-9999, **ok),
         DemNoDataError, "dem_no_data"),
        (_write(tmp_path / "nan.tif", np.full((20, 20), np.nan, np.float32), **ok), DemNoDataError, "dem_no_data"),
    ]  # fmt: skip
    for path, error, code in cases:
        with pytest.raises(error) as err:
            prepare.load_dem(path, max_pixels=LIMIT)
        assert err.value.code == code, path.name
        assert path.name in err.value.detail
    png = tmp_path / "dem.png"
    from PIL import Image

    Image.fromarray(np.zeros((8, 8), np.uint8)).save(png)
    with pytest.raises(DemError, match="not a GeoTIFF"):
        prepare.load_dem(png, max_pixels=LIMIT)
    with pytest.raises(DemTooLargeError) as err:
        prepare.load_dem(_write(tmp_path / "big.tif", grid, **ok), max_pixels=399)
    assert err.value.code == "dem_too_large"


def test_sigma_ramp_runs_dark_to_bright_and_structure_is_grey():
    sigma = np.array([0.0, 0.5 * RAMP_MAX_MM, RAMP_MAX_MM, 5.0, np.nan])
    rgb = sigma_colors(sigma).astype(int)
    brightness = rgb.sum(axis=1)
    assert brightness[0] < brightness[1] < brightness[2]
    assert (rgb[3] == rgb[2]).all()  # clipped at the ramp's top
    assert tuple(rgb[4]) == NO_SIGMA_RGB  # stone grey, as the preview's walls: no estimate
    mesh = Mesh(np.zeros((5, 3)), np.zeros((0, 3), np.int64), np.zeros(5, bool), sigma=sigma)
    summary = sigma_summary(mesh)
    assert float(summary["sigma_mm_mean"]) == pytest.approx(np.nanmean(sigma), abs=1e-4)
    assert summary["sigma_vertices"] == "4"
