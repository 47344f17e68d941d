"""A synthetic CAHVOR rig with known geometry viewing a textured plane, for the rectification tests."""

from __future__ import annotations

import cv2
import numpy as np

from services.worker.pipeline.camera.model import ROVER_NAV_FRAME, CameraModel
from services.worker.pipeline.params import DEFAULT_PARAMS
from services.worker.pipeline.rectify import RectifiedPair
from services.worker.pipeline.rectify.geometry import rectified_geometry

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
