from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np
import pytest
from scipy import ndimage

from services.worker.pipeline.geometry.image import to_grey
from services.worker.pipeline.metrics.stereo import middlebury_metrics
from services.worker.pipeline.params import DEFAULT_PARAMS
from services.worker.pipeline.stereo import compute_disparity, disparity_search_range, prepare_pair
from shared.errors import CalibrationError, ImageSizeMismatchError, InputShapeError, NoTextureError
from shared.schemas import Calibration, StereoMethod

PARAMS = DEFAULT_PARAMS.stereo
INPUTS = DEFAULT_PARAMS.inputs
CLASSICAL = [StereoMethod.sgbm, StereoMethod.sgbm_wls, StereoMethod.sgbm_refined]


def textured_pair(
    disparity_fn: Callable[[np.ndarray, np.ndarray], np.ndarray], height: int = 120, width: int = 200, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A rectified pair with left(u, v) = right(u − d(u, v), v) for a smooth disparity field.

    The right image is resampled from a random texture at the left coordinate that lands on
    each right pixel, found by fixed-point iteration of u = u_r + d(u, v).
    """
    rng = np.random.default_rng(seed)
    margin = 80
    texture = ndimage.gaussian_filter(rng.random((height, width + margin)), 1.2)
    texture = (texture - texture.min()) / np.ptp(texture)
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    u_left = u.copy()
    for _ in range(30):
        u_left = u + disparity_fn(u_left, v)
    left = texture[:, :width].astype(np.float32)
    right = ndimage.map_coordinates(texture, [v, u_left], order=3, mode="nearest").astype(np.float32)
    gt = disparity_fn(u, v).astype(np.float32)
    return np.clip(left, 0, 1), np.clip(right, 0, 1), gt


def _interior(gt: np.ndarray) -> np.ndarray:
    """Pixels whose match lies inside the right image, away from the borders."""
    height, width = gt.shape
    u = np.arange(width)[None, :]
    mask: np.ndarray = (u - gt > 8) & (u < width - 8)
    mask[:8], mask[-8:] = False, False
    return mask


# --- recovery of known disparities ----------------------------------------------------------


@pytest.mark.parametrize("method", CLASSICAL)
@pytest.mark.parametrize("shift", [12.0, 7.5])
def test_constant_disparity_is_recovered(method: StereoMethod, shift: float) -> None:
    left, right, gt = textured_pair(lambda u, v: np.full_like(u, shift))
    disp = compute_disparity(left, right, method, PARAMS, max_disparity=32)
    assert disp.shape == left.shape and disp.dtype == np.float32
    inner = _interior(gt)
    valid = np.isfinite(disp) & inner
    assert valid.sum() / inner.sum() > 0.9
    assert np.median(np.abs(disp[valid] - shift)) < 0.25
    assert np.mean(np.abs(disp[valid] - shift) > 1.0) < 0.02


@pytest.mark.parametrize("method", CLASSICAL)
def test_planar_disparity_is_recovered(method: StereoMethod) -> None:
    left, right, gt = textured_pair(lambda u, v: 6.0 + 0.04 * u + 0.05 * v)
    disp = compute_disparity(left, right, method, PARAMS, max_disparity=32)
    m = middlebury_metrics(disp, gt, mask=_interior(gt))
    assert m["valid"] > 0.9
    assert m["mae_both_valid"] < 0.4
    assert m["bad_2"] < 0.02


def test_disparity_is_nan_or_positive_and_deterministic() -> None:
    left, right, _ = textured_pair(lambda u, v: np.full_like(u, 9.0))
    a = compute_disparity(left, right, StereoMethod.sgbm_refined, PARAMS)
    b = compute_disparity(left, right, StereoMethod.sgbm_refined, PARAMS)
    assert np.array_equal(a, b, equal_nan=True)
    finite = a[np.isfinite(a)]
    assert finite.size and (finite > 0).all()


def test_refined_matches_the_left_border_sgbm_leaves_empty() -> None:
    left, right, gt = textured_pair(lambda u, v: np.full_like(u, 10.0))
    n = 48
    study = compute_disparity(left, right, StereoMethod.sgbm, PARAMS, max_disparity=n)
    ours = compute_disparity(left, right, StereoMethod.sgbm_refined, PARAMS, max_disparity=n)
    # OpenCV leaves the first n columns invalid; padding lets everything right of u = d match.
    border = (slice(8, -8), slice(14, n))
    assert np.isnan(study[border]).mean() > 0.9
    assert np.isfinite(ours[border]).mean() > 0.9
    assert np.nanmedian(np.abs(ours[border] - 10.0)) < 0.25


def test_search_range_bounds_what_is_found() -> None:
    left, right, _ = textured_pair(lambda u, v: np.full_like(u, 40.0))
    for method in CLASSICAL:
        disp = compute_disparity(left, right, method, PARAMS, max_disparity=16)
        # 40 px lies outside [0, 16): every value found stays inside the searched range.
        assert np.nanmax(disp) < 16.0


@pytest.mark.parametrize("bad", [np.zeros((10, 10, 3), np.float32), np.zeros((10,), np.float32)])
def test_shape_errors(bad: np.ndarray) -> None:
    with pytest.raises(InputShapeError):
        compute_disparity(bad, bad, StereoMethod.sgbm, PARAMS)
    ok = np.zeros((40, 60), np.float32)
    with pytest.raises(InputShapeError):
        compute_disparity(ok, ok[:, :50], StereoMethod.sgbm, PARAMS)
    with pytest.raises(InputShapeError, match="float"):
        compute_disparity(ok.astype(np.uint8), ok.astype(np.uint8), StereoMethod.sgbm, PARAMS)


# --- the study's pair: ours at least as good as the study's SGBM ----------------------------


def test_refined_beats_study_sgbm_on_skimage_motorcycle() -> None:
    from skimage import data

    left_rgb, right_rgb, gt = data.stereo_motorcycle()  # type: ignore[no-untyped-call]
    left, right = to_grey(left_rgb), to_grey(right_rgb)
    study = middlebury_metrics(compute_disparity(left, right, StereoMethod.sgbm, PARAMS), gt)
    ours = middlebury_metrics(compute_disparity(left, right, StereoMethod.sgbm_refined, PARAMS), gt)
    # The study's configuration reproduces its published figures on this pair.
    assert study["valid"] == pytest.approx(0.832, abs=0.005)
    assert study["mae_both_valid"] == pytest.approx(1.416, abs=0.02)
    assert study["bad_4"] == pytest.approx(0.063, abs=0.003)
    assert ours["valid"] >= study["valid"]
    assert ours["mae_both_valid"] <= study["mae_both_valid"]
    assert ours["bad_4"] <= study["bad_4"]


# --- search range ----------------------------------------------------------------------------


def _calib(**kw: float | int) -> Calibration:
    base: dict[str, float | int] = dict(fx=500.0, fy=500.0, cx=320.0, cy=240.0, baseline_m=0.2, width=640, height=480)
    return Calibration.parse({**base, **kw})


def test_search_range_priorities() -> None:
    assert disparity_search_range(640, PARAMS) == 96
    assert disparity_search_range(640, PARAMS, max_disparity=70, calib=_calib(ndisp=200)) == 80
    assert disparity_search_range(640, PARAMS, calib=_calib(ndisp=73)) == 80
    # d_max = fx·B/z_min − doffs = 500·0.2/1 − 10 = 90, × 1.15 = 103.5 → 112
    assert disparity_search_range(640, PARAMS, calib=_calib(doffs=10.0), depth_range_m=(1.0, 10.0)) == 112
    assert disparity_search_range(640, PARAMS, calib=_calib(), max_disparity=64, depth_range_m=(0.5, 9.0)) == 64


def test_search_range_is_capped_by_width() -> None:
    assert disparity_search_range(100, PARAMS, max_disparity=500) == 96
    assert disparity_search_range(90, PARAMS) == 80
    with pytest.raises(InputShapeError, match="narrow"):
        disparity_search_range(16, PARAMS)


# --- input preparation ---------------------------------------------------------------------


def _texture(height: int, width: int, seed: int = 0) -> np.ndarray:
    noise = np.random.default_rng(seed).integers(0, 256, size=(height, width), dtype=np.int64).astype(np.uint8)
    return cv2.GaussianBlur(noise, (0, 0), 1.0)


def test_prepare_pair_returns_float_grey_and_keeps_matching_calibration() -> None:
    left, right = _texture(48, 64), _texture(48, 64, 1)
    calib = _calib(width=64, height=48, cx=32.0, cy=24.0)
    gl, gr, out = prepare_pair(left, right, calib, INPUTS)
    assert gl.dtype == np.float32 and gl.shape == (48, 64) and gr.shape == (48, 64)
    assert 0.0 <= gl.min() and gl.max() <= 1.0
    assert out == calib


def test_prepare_pair_size_mismatch() -> None:
    with pytest.raises(ImageSizeMismatchError) as err:
        prepare_pair(_texture(48, 64), _texture(48, 60), None, INPUTS)
    assert "64x48" in err.value.detail and "60x48" in err.value.detail


def test_prepare_pair_rescales_calibration_of_same_aspect() -> None:
    calib = _calib()  # 640x480
    _, _, out = prepare_pair(_texture(240, 320), _texture(240, 320, 1), calib, INPUTS)
    assert out is not None and (out.width, out.height) == (320, 240)
    assert out.fx == pytest.approx(250.0) and out.baseline_m == calib.baseline_m


def test_prepare_pair_refuses_calibration_of_other_aspect() -> None:
    with pytest.raises(CalibrationError, match="aspect"):
        prepare_pair(_texture(200, 320), _texture(200, 320, 1), _calib(), INPUTS)


def test_prepare_pair_downsizes_to_work_pixels_with_calibration() -> None:
    calib = _calib(ndisp=96)
    gl, gr, out = prepare_pair(_texture(480, 640), _texture(480, 640, 1), calib, INPUTS, max_work_pixels=160 * 120)
    assert gl.shape == gr.shape == (120, 160)
    assert out is not None and (out.width, out.height) == (160, 120)
    assert out.fx == pytest.approx(125.0) and out.ndisp == 24


@pytest.mark.parametrize(
    "make",
    [
        lambda: np.full((64, 64), 128, np.uint8),  # blank
        lambda: np.repeat(np.r_[np.zeros(100), np.full(156, 255)][None, :], 64, 0).astype(np.uint8),  # one edge
        lambda: np.repeat(np.linspace(0, 200, 256)[None, :], 64, 0).astype(np.uint8),  # smooth ramp
    ],
)
def test_prepare_pair_rejects_textureless(make: object) -> None:
    flat = make()  # type: ignore[operator]
    textured = _texture(*flat.shape)
    with pytest.raises(NoTextureError, match="left"):
        prepare_pair(flat, textured, None, INPUTS)
    with pytest.raises(NoTextureError, match="right"):
        prepare_pair(textured, flat, None, INPUTS)
