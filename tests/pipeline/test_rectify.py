"""Epipolar rectification: a synthetic CAHVOR rig with known geometry, and its failure modes."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from services.worker.pipeline.camera.model import ROVER_NAV_FRAME, CameraModel
from services.worker.pipeline.camera.nominal import nominal_model
from services.worker.pipeline.params import DEFAULT_PARAMS
from services.worker.pipeline.rectify import (
    RectifiedPair,
    rectified_geometry,
    rectify_pair,
    vertical_residuals,
)
from shared.errors import CameraModelError, StereoGeometryError

W, H, F = 480, 360, 375.0
# The textured plane Z = 3.5 + 0.3·X + 0.4·Y (metres, rig frame): disparities 20–55 px.
PLANE_N = np.array([-0.3, -0.4, 1.0])
PLANE_D = 3.5
MODEL_ONLY = DEFAULT_PARAMS.rectify.model_copy(update={"refine_alignment": False})
Rig = tuple[CameraModel, CameraModel]
Views = tuple[np.ndarray, np.ndarray]


def rotation(rx: float, ry: float, rz: float) -> np.ndarray:
    rot, _ = cv2.Rodrigues(np.radians([rx, ry, rz]))
    return np.asarray(rot, dtype=np.float64)


def cahvor(centre: np.ndarray, rot: np.ndarray, pp: tuple[float, float], r: tuple[float, float, float]) -> CameraModel:
    """A distorted camera whose axes (x right, y down, z forward) are the rows of ``rot``."""
    x, y, z = rot
    o = rotation(0.4, -0.3, 0.0) @ z  # distortion axis half a degree off the camera axis
    return CameraModel(
        "CAHVOR",
        c=centre,
        a=z,
        h=F * x + pp[0] * z,
        v=F * y + pp[1] * z,
        o=o / np.linalg.norm(o),
        r=np.array(r),
        width=W,
        height=H,
        frame=ROVER_NAV_FRAME,
    )


@pytest.fixture(scope="module")
def rig() -> Rig:
    left = cahvor(np.zeros(3), np.eye(3), (242.0, 177.5), (0.0, 0.03, -0.01))
    # Toe-in, pitch and roll of a few tenths of a degree, a slightly uneven baseline, other optics.
    right = cahvor(np.array([0.3, 0.004, 0.01]), rotation(0.4, -1.5, 0.6), (237.0, 183.0), (0.0, 0.025, 0.004))
    return left, right


def make_texture() -> np.ndarray:
    """Multi-scale random blobs (1.5, 5 and 15 cm) over X ∈ [−4, 4] m, Y ∈ [−3, 3] m of the plane."""
    rng = np.random.default_rng(7)
    tex = np.zeros((1536, 2048), np.float32)
    for sigma, weight in ((4.0, 0.6), (12.0, 1.0), (36.0, 1.0)):
        layer = cv2.GaussianBlur(rng.standard_normal(tex.shape).astype(np.float32), (0, 0), sigma)
        tex += weight * layer / layer.std()
    return np.asarray(tex / tex.std(), dtype=np.float32)


TEXTURE = make_texture()


def texture(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear texture lookup at plane coordinates (metres)."""
    u = ((x + 4.0) / 8.0 * 2048).astype(np.float32).reshape(H, -1)
    v = ((y + 3.0) / 6.0 * 1536).astype(np.float32).reshape(H, -1)
    return np.asarray(cv2.remap(TEXTURE, u, v, cv2.INTER_LINEAR), dtype=np.float64).ravel()


def plane_hits(origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
    t = (PLANE_D - origins @ PLANE_N) / (directions @ PLANE_N)
    return np.asarray(origins + t[:, None] * directions)


def render(model: CameraModel) -> np.ndarray:
    """(H, W) uint8 view of the plane through the distorted model."""
    xs, ys = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    origins, directions = model.cast(np.stack([xs.ravel(), ys.ravel()], axis=1))
    p = plane_hits(origins, directions)
    img = 128 + 40 * texture(p[:, 0], p[:, 1])
    return np.asarray(np.clip(img, 0, 255).reshape(H, W), dtype=np.uint8)


@pytest.fixture(scope="module")
def views(rig: Rig) -> Views:
    return render(rig[0]), render(rig[1])


@pytest.fixture(scope="module")
def rectified(rig: Rig, views: Views) -> RectifiedPair:
    return rectify_pair(views[0], views[1], rig[0], rig[1], params=MODEL_ONLY)


def lk_shift(left: np.ndarray, right: np.ndarray, points: np.ndarray, guess: float) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel displacement of ``points`` from left to right (pyramidal Lucas–Kanade)."""
    p0 = points.astype(np.float32).reshape(-1, 1, 2)
    guess_pts = p0 - np.array([guess, 0.0], np.float32)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
    p1, status, _ = cv2.calcOpticalFlowPyrLK(
        left, right, p0, guess_pts, winSize=(21, 21), maxLevel=3, criteria=criteria, flags=cv2.OPTFLOW_USE_INITIAL_FLOW
    )
    return (p1 - p0).reshape(-1, 2), status.ravel().astype(bool)


def true_disparity(pair: RectifiedPair, points: np.ndarray, rig: Rig) -> np.ndarray:
    """Exact disparity and row offset of rectified-left ``points`` on the plane."""
    geom = rectified_geometry(rig[0], rig[1], left_size=(W, H), right_size=(W, H), params=MODEL_ONLY)
    left_cam, right_cam = geom.model("left"), geom.model("right")
    origins, directions = left_cam.cast(points)
    right_px = right_cam.project(plane_hits(origins, directions))
    return np.column_stack([points[:, 0] - right_px[:, 0], right_px[:, 1] - points[:, 1]])


def interior_grid(pair: RectifiedPair, rig: Rig, step: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Grid points whose 21×21 window lies on data in both rectified images, with their truth."""
    xs, ys = np.meshgrid(np.arange(12, W - 12, step), np.arange(12, H - 12, step))
    pts = np.stack([xs.ravel(), ys.ravel()], axis=1).astype(np.float64)
    truth = true_disparity(pair, pts, rig)
    kernel = np.ones((25, 25), np.uint8)
    on_left = cv2.erode((pair.left > 0).astype(np.uint8), kernel)
    on_right = cv2.erode((pair.right > 0).astype(np.uint8), kernel)
    xr = np.round(pts[:, 0] - truth[:, 0]).astype(int)
    yi, xi = pts[:, 1].astype(int), pts[:, 0].astype(int)
    keep = (xr >= 0) & (xr < W) & (on_left[yi, xi] > 0)
    keep[keep] &= on_right[yi[keep], xr[keep]] > 0
    return pts[keep], truth[keep]


def test_feature_recovers_true_disparity(rectified: RectifiedPair, rig: Rig) -> None:
    pts, truth = interior_grid(rectified, rig)
    assert len(pts) > 500
    assert np.abs(truth[:, 1]).max() < 1e-6  # the rectified models are row-aligned by construction
    shift, ok = lk_shift(rectified.left, rectified.right, pts, guess=float(np.median(truth[:, 0])))
    assert ok.mean() > 0.97
    err_d = np.abs(-shift[ok, 0] - truth[ok, 0])
    err_y = np.abs(shift[ok, 1])
    assert np.percentile(err_d, 95) < 0.25
    assert np.median(err_d) < 0.05
    assert np.percentile(err_y, 95) < 0.25
    assert truth[:, 0].min() > 18 and truth[:, 0].max() < 60


def test_feature_raw_pair_is_misaligned(views: Views, rig: Rig) -> None:
    # The same measurement on the raw frames must fail, or the test above proves nothing.
    pts = np.stack(np.meshgrid(np.arange(90, 450, 12.0), np.arange(30, 330, 12.0)), axis=-1).reshape(-1, 2)
    shift, ok = lk_shift(views[0], views[1], pts, guess=34.0)
    assert np.median(np.abs(shift[ok, 1])) > 1.5


def test_feature_calibration_and_rotation(rectified: RectifiedPair, rig: Rig) -> None:
    calib = rectified.calib
    assert calib.baseline_m == pytest.approx(float(np.linalg.norm(rig[1].c - rig[0].c)))
    assert calib.fx == calib.fy == pytest.approx(F, rel=1e-9)
    assert (calib.width, calib.height) == (W, H)
    rot = rectified.rotation_cam_to_rover
    assert rot is not None and np.allclose(rot.T @ rot, np.eye(3)) and np.linalg.det(rot) == pytest.approx(1.0)
    # The rectified x axis is the baseline direction.
    baseline = (rig[1].c - rig[0].c) / calib.baseline_m
    assert np.allclose(rot[:, 0], baseline)
    assert rectified.info["translation_cam_to_rover_m"] == [0.0, 0.0, 0.0]
    assert rectified.info["valid_fraction_left"] > 0.9 and rectified.info["valid_fraction_right"] > 0.85
    assert rectified.left.dtype == np.uint8 and rectified.left.shape == (H, W)


def test_feature_residuals_reported(rectified: RectifiedPair, views: Views) -> None:
    res = rectified.residuals
    assert res["measured"] and res["n_matches"] > 100
    assert res["median_abs_dy_px"] < 0.1
    assert res["negative_disparity_fraction"] == 0.0
    raw = vertical_residuals(views[0], views[1])
    assert raw["median_abs_dy_px"] > 1.5


def test_feature_refinement_recovers_pitch_and_roll(views: Views, rig: Rig) -> None:
    # Tell the rectifier a right camera 3 mrad off in pitch and 2 mrad in roll: the refinement
    # must find the error from the images and bring rows back together.
    x, y, z = rotation(np.degrees(3e-3), 0.0, np.degrees(2e-3)) @ np.stack(
        [rig[1].intrinsics.h_prime, rig[1].intrinsics.v_prime, rig[1].a]
    )
    k = rig[1].intrinsics
    wrong = replace(rig[1], a=z, h=k.hs * x + k.hc * z, v=k.vs * y + k.vc * z, o=z)
    pair = rectify_pair(views[0], views[1], rig[0], wrong)
    ref = pair.info["alignment_refinement"]
    assert ref["applied"]
    assert ref["model_only"]["median_abs_dy_px"] > 0.8
    assert pair.residuals["median_abs_dy_px"] < 0.15
    assert abs(ref["pitch_mrad"]) == pytest.approx(3.0, abs=0.8)


def test_feature_dtypes_and_out_size(views: Views, rig: Rig) -> None:
    left16 = views[0].astype(np.uint16) * 257
    right_rgb = np.repeat(views[1][..., None], 3, axis=2)
    params = MODEL_ONLY.model_copy(update={"measure_residuals": False})
    pair = rectify_pair(left16, right_rgb, rig[0], rig[1], out_size=(240, 180), params=params)
    assert pair.left.dtype == np.uint16 and pair.left.shape == (180, 240)
    assert pair.right.dtype == np.uint8 and pair.right.shape == (180, 240, 3)
    assert pair.calib.fx == pytest.approx(F / 2)
    assert not pair.residuals["measured"]


def test_exception_swapped_eyes(views: Views, rig: Rig) -> None:
    with pytest.raises(StereoGeometryError, match="swapped"):
        rectify_pair(views[1], views[0], rig[1], rig[0], params=MODEL_ONLY)


def test_exception_no_baseline(views: Views, rig: Rig) -> None:
    with pytest.raises(StereoGeometryError, match="not a stereo pair"):
        rectify_pair(views[0], views[0], rig[0], rig[0], params=MODEL_ONLY)


def test_exception_diverging_eyes(views: Views, rig: Rig) -> None:
    turned = cahvor(rig[1].c, rotation(0.0, 30.0, 0.0), (240.0, 180.0), (0.0, 0.0, 0.0))
    with pytest.raises(StereoGeometryError, match="apart"):
        rectify_pair(views[0], views[1], rig[0], turned, params=MODEL_ONLY)


def test_exception_model_for_other_size(views: Views, rig: Rig) -> None:
    with pytest.raises(CameraModelError, match="480x360"):
        rectify_pair(views[0][:200], views[1], rig[0], rig[1], params=MODEL_ONLY)


def test_feature_nominal_models_resize_and_frame() -> None:
    # A downsampled MSL frame (256²) with nominal 1024² models: resized and noted, and without
    # mast angles there is no rover frame to report.
    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur((rng.random((256, 256)) * 255).astype(np.uint8), (5, 5), 1.0)
    left, right = nominal_model("NAV_LEFT_B"), nominal_model("NAV_RIGHT_B")
    params = MODEL_ONLY.model_copy(update={"measure_residuals": False})
    pair = rectify_pair(img, img, left, right, params=params)
    assert pair.rotation_cam_to_rover is None and pair.info["approximate"]
    assert len(pair.info["notes"]) == 2 and "resized" in pair.info["notes"][0]
    assert pair.calib.baseline_m == pytest.approx(0.424)
    assert pair.calib.fx == pytest.approx(1222.45 / 4, rel=1e-3)
