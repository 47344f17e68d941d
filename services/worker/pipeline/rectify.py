"""Epipolar rectification of a raw rover stereo pair from its two camera models.

Both eyes are resampled into one common linear (CAHV, i.e. pinhole) camera orientation whose
x axis lies along the baseline C_R − C_L, so epipolar lines become image rows and a disparity
d = x_L − x_R means depth z = f·B/d.  Distortion (CAHVOR's R, CAHVORE's R and fish-eye
linearity) is removed by the same resampling: every rectified pixel's ray is projected through
the raw model (:meth:`CameraModel.project_directions`) and the raw image is sampled there with
``cv2.remap``.  This is the recipe of JPL's ``marscahv`` with ``stereo_partner``.

CAHVORE's moving entrance pupil cannot be represented by a pinhole; like JPL's
``cmod_cahvore_align_models`` the rectified cameras sit at each model's C.  For Navcams the
pupil moves by < 1e-7 m, far below a pixel at any range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from services.worker.pipeline.camera.model import ROVER_NAV_FRAME, CameraModel
from services.worker.pipeline.checks import check_shape
from services.worker.pipeline.params import DEFAULT_PARAMS, RectifyParams
from shared.errors import CameraModelError, InputShapeError, StereoGeometryError
from shared.schemas import Calibration

FloatArray = npt.NDArray[np.float64]

#: Frames named in ``RectifiedPair.info`` so that consumers need not guess conventions.
CAMERA_FRAME_DOC = "rectified left camera: x right, y down, z forward (vision convention), metres"
ROVER_FRAME_DOC = "ROVER_NAV_FRAME (JPL): x forward, y right, z down, metres"

# Rows of output processed at once while building maps: bounds the float64 temporaries to
# ~40 MB whatever the image size.
_MAP_CHUNK_PIXELS = 400_000


@dataclass(frozen=True)
class RectifiedGeometry:
    """The common rectified pinhole camera pair.

    Attributes
    ----------
    rotation : (3, 3) float64
        Rows are the rectified camera axes (x right, y down, z forward) in the models' frame.
    focal_px : float
        Focal length of both rectified cameras, pixels (square pixels).
    cx, cy : float
        Principal point of both rectified cameras, pixels.
    width, height : int
        Rectified image size, pixels.
    left_centre, right_centre : (3,) float64
        Camera centres (the models' C), metres in the models' frame.
    frame : str
        The models' reference frame.
    right_correction : (3, 3) float64
        Small rotation of the right eye found by :func:`refine_alignment` (identity without it).
    right_scale : float
        Focal-length correction of the right raw model found by :func:`refine_alignment` (1 without it).
    """

    rotation: FloatArray
    focal_px: float
    cx: float
    cy: float
    width: int
    height: int
    left_centre: FloatArray
    right_centre: FloatArray
    frame: str
    right_correction: FloatArray = field(default_factory=lambda: np.eye(3))
    right_scale: float = 1.0

    def eye_rotation(self, eye: str) -> FloatArray:
        """(3, 3) rows = that eye's rectified axes in the models' frame (right: refined)."""
        return self.rotation if eye == "left" else self.right_correction @ self.rotation

    def eye_focal(self, eye: str) -> float:
        """Focal length that maps that eye's rectified pixels to rays of its raw model, pixels.

        Both rectified images have ``focal_px``; a refined right eye's raw model is off in scale
        by ``right_scale``, so its rays are taken with ``right_scale · focal_px``.
        """
        return self.focal_px if eye == "left" else self.focal_px * self.right_scale

    @property
    def baseline_m(self) -> float:
        """Distance between the two camera centres, metres."""
        return float(np.linalg.norm(self.right_centre - self.left_centre))

    def calibration(self) -> Calibration:
        """Return the rectified pinhole calibration (zero principal-point offset between eyes)."""
        return Calibration(
            fx=self.focal_px,
            fy=self.focal_px,
            cx=self.cx,
            cy=self.cy,
            baseline_m=self.baseline_m,
            width=self.width,
            height=self.height,
        )

    def model(self, eye: str) -> CameraModel:
        """Return the linear CAHV model of the rectified ``"left"`` or ``"right"`` camera."""
        x, y, z = self.eye_rotation(eye)
        centre = self.left_centre if eye == "left" else self.right_centre
        f = self.eye_focal(eye)
        return CameraModel(
            "CAHV",
            c=centre,
            a=z,
            h=f * x + self.cx * z,
            v=f * y + self.cy * z,
            width=self.width,
            height=self.height,
            frame=self.frame,
            meta={"source": "rectified", "eye": eye},
        )


@dataclass(frozen=True)
class RectifiedPair:
    """A rectified stereo pair and what it means.

    Attributes
    ----------
    left, right : (H, W) or (H, W, C) array
        Rectified images, the dtype of the inputs; 0 where the raw frames saw nothing.
    calib : Calibration
        Rectified pinhole calibration (fx = fy, shared cx, cy, baseline in metres).
    rotation_cam_to_rover : (3, 3) float64 or None
        Maps rectified-left camera vectors (x right, y down, z forward) to the rover frame
        (JPL ROVER_NAV_FRAME: x forward, y right, z down); None when the models are not
        expressed in the rover frame (e.g. a nominal model with unknown pointing).
    residuals : dict
        Feature-match statistics of the rectified pair (``median_abs_dy_px`` …).
    info : dict
        Geometry and provenance: rectified models, translation to the rover frame, valid
        fractions, ``approximate``.
    """

    left: np.ndarray
    right: np.ndarray
    calib: Calibration
    rotation_cam_to_rover: FloatArray | None
    residuals: dict[str, Any]
    info: dict[str, Any]


def _image_size(img: np.ndarray, name: str) -> tuple[int, int]:
    if not isinstance(img, np.ndarray) or img.ndim not in (2, 3) or img.shape[0] < 2 or img.shape[1] < 2:
        shape = tuple(int(s) for s in getattr(img, "shape", ()))
        raise InputShapeError(
            f"{name} has shape {shape}, expected (H, W) or (H, W, C)",
            name=name,
            actual_shape=shape,
            expected_shape=("H", "W", "C"),
        )
    return int(img.shape[1]), int(img.shape[0])


def _fit_model(model: CameraModel, size: tuple[int, int], name: str) -> tuple[CameraModel, str | None]:
    """Return the model for an image of ``size``; a nominal model is resized, others must match."""
    if model.width is None or model.height is None or (model.width, model.height) == size:
        return model, None
    same_aspect = abs(model.width * size[1] - model.height * size[0]) <= max(model.width, model.height)
    if model.approximate and same_aspect:
        note = f"{name}: nominal {model.width}x{model.height} model resized to the {size[0]}x{size[1]} image"
        return model.resized(*size), note
    raise CameraModelError(
        f"{name} camera model is for a {model.width}x{model.height} image, the image is {size[0]}x{size[1]}",
        model_size=(model.width, model.height),
        image_size=size,
    )


def rectified_geometry(
    left_model: CameraModel,
    right_model: CameraModel,
    *,
    left_size: tuple[int, int],
    right_size: tuple[int, int],
    out_size: tuple[int, int] | None = None,
    params: RectifyParams = DEFAULT_PARAMS.rectify,
) -> RectifiedGeometry:
    """Choose the common rectified camera of a stereo pair.

    The x axis runs along the baseline from the left to the right centre; the z axis is the mean
    of the two eyes' central rays (the ray through each image's centre, which for a sub-frame
    tile is not the optical axis) made orthogonal to x; y = z × x points down the image.  The
    focal length is the models' mean (× ``params.focal_scale``) and the principal point is placed
    so that the mean central ray lands at the centre of the output: the rectified frame covers
    what the raw frames saw.

    Parameters
    ----------
    left_model, right_model : CameraModel
        Raw models in one frame.
    left_size, right_size : (int, int)
        Raw image (width, height), pixels.
    out_size : (int, int), optional
        Rectified (width, height); default the left image's size.  The focal length scales
        with the output width.
    params : RectifyParams

    Returns
    -------
    RectifiedGeometry

    Raises
    ------
    StereoGeometryError
        No baseline, eyes swapped, central rays diverging beyond ``params.max_axis_angle_deg``,
        or a baseline along the viewing direction.
    """
    if left_model.frame != right_model.frame:
        raise StereoGeometryError(
            f"left and right models are in different frames ({left_model.frame} vs {right_model.frame})",
            left_frame=left_model.frame,
            right_frame=right_model.frame,
        )
    base = right_model.c - left_model.c
    baseline = float(np.linalg.norm(base))
    if baseline < 1e-3:
        raise StereoGeometryError(
            f"camera centres are {baseline * 1000:.3f} mm apart: not a stereo pair", baseline_m=baseline
        )
    x_axis = base / baseline
    rays = []
    for model, (w, h) in ((left_model, left_size), (right_model, right_size)):
        _, d = model.cast(np.array([[(w - 1) / 2.0, (h - 1) / 2.0]]))
        if not np.all(np.isfinite(d)):
            raise StereoGeometryError("the image centre has no ray in its camera model")
        rays.append(d[0])
    divergence = math.degrees(math.acos(float(np.clip(rays[0] @ rays[1], -1.0, 1.0))))
    if divergence > params.max_axis_angle_deg:
        raise StereoGeometryError(
            f"the two eyes look {divergence:.1f}° apart (limit {params.max_axis_angle_deg}°): "
            "models or images do not belong together",
            divergence_deg=divergence,
        )
    mean_ray = rays[0] + rays[1]
    mean_ray /= np.linalg.norm(mean_ray)
    along = float(mean_ray @ x_axis)
    if abs(along) > math.sin(math.radians(60.0)):
        raise StereoGeometryError(
            "the baseline runs along the viewing direction: rectification to rows is impossible",
            baseline_view_cosine=along,
        )
    if float(x_axis @ left_model.intrinsics.h_prime) <= 0:
        raise StereoGeometryError(
            "the right camera sits to the left of the left camera: left and right are swapped",
        )
    z_axis = mean_ray - along * x_axis
    z_axis /= np.linalg.norm(z_axis)
    y_axis = np.cross(z_axis, x_axis)
    rotation = np.stack([x_axis, y_axis, z_axis])

    width, height = out_size if out_size is not None else left_size
    if width < 2 or height < 2:
        raise InputShapeError(
            f"output size {width}x{height} is too small",
            name="out_size",
            actual_shape=(width, height),
            expected_shape=("W", "H"),
        )
    focals = [*left_model.focal_length_px, *right_model.focal_length_px]
    focal = float(np.mean(focals)) * params.focal_scale * (width / left_size[0])
    # The x axis is pinned to the baseline, so a view that looks sideways (a sub-frame tile far
    # from the optical axis) is centred by moving the principal point, not by turning the camera.
    seen = rotation @ mean_ray
    return RectifiedGeometry(
        rotation=rotation,
        focal_px=focal,
        cx=(width - 1) / 2.0 - focal * float(seen[0] / seen[2]),
        cy=(height - 1) / 2.0 - focal * float(seen[1] / seen[2]),
        width=int(width),
        height=int(height),
        left_centre=np.array(left_model.c),
        right_centre=np.array(right_model.c),
        frame=left_model.frame,
    )


def rectification_map(
    model: CameraModel, geometry: RectifiedGeometry, source_size: tuple[int, int], eye: str = "left"
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], npt.NDArray[np.bool_]]:
    """Raw-image coordinates of every rectified pixel, for ``cv2.remap``.

    Parameters
    ----------
    model : CameraModel
        Raw model of this eye.
    geometry : RectifiedGeometry
        The common rectified camera.
    source_size : (int, int)
        Raw image (width, height).
    eye : {"left", "right"}
        Which rectified camera (the right one carries the refinement rotation).

    Returns
    -------
    map_x, map_y : (H, W) float32
        Raw x and y, pixels; −1 where the ray leaves the raw frame or the model's domain.
    valid : (H, W) bool
        True where the rectified pixel sees the raw frame.
    """
    w_out, h_out = geometry.width, geometry.height
    map_x = np.empty((h_out, w_out), np.float32)
    map_y = np.empty((h_out, w_out), np.float32)
    focal = geometry.eye_focal(eye)
    cols = (np.arange(w_out, dtype=np.float64) - geometry.cx) / focal
    rows_per_chunk = max(1, _MAP_CHUNK_PIXELS // w_out)
    rotation = geometry.eye_rotation(eye)
    for r0 in range(0, h_out, rows_per_chunk):
        rows = (np.arange(r0, min(h_out, r0 + rows_per_chunk), dtype=np.float64) - geometry.cy) / focal
        gx, gy = np.meshgrid(cols, rows)
        cam = np.stack([gx.ravel(), gy.ravel(), np.ones(gx.size)], axis=1)  # (n, 3) rectified-camera rays
        xy = model.project_directions(cam @ rotation)
        map_x[r0 : r0 + rows.size] = xy[:, 0].reshape(gx.shape)
        map_y[r0 : r0 + rows.size] = xy[:, 1].reshape(gx.shape)
    w_src, h_src = source_size
    valid = (map_x >= 0) & (map_x <= w_src - 1) & (map_y >= 0) & (map_y <= h_src - 1)
    map_x[~valid] = -1.0
    map_y[~valid] = -1.0
    return map_x, map_y, valid


def _remap(img: np.ndarray, map_x: np.ndarray, map_y: np.ndarray, interpolation: str) -> np.ndarray:
    import cv2

    flags = {"linear": cv2.INTER_LINEAR, "cubic": cv2.INTER_CUBIC, "lanczos4": cv2.INTER_LANCZOS4}[interpolation]
    src = np.ascontiguousarray(img)
    out = cv2.remap(src, map_x, map_y, flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return out.reshape(map_x.shape + img.shape[2:]).astype(img.dtype, copy=False)


def rectify_pair(
    left: np.ndarray,
    right: np.ndarray,
    left_model: CameraModel,
    right_model: CameraModel,
    *,
    out_size: tuple[int, int] | None = None,
    params: RectifyParams = DEFAULT_PARAMS.rectify,
) -> RectifiedPair:
    """Rectify a raw stereo pair: distortion removed, epipolar lines along rows.

    Parameters
    ----------
    left, right : (H, W) or (H, W, C) uint8, uint16 or float32
        Raw frames as decoded (the sizes the models describe; a nominal model is resized to
        a downsampled frame).
    left_model, right_model : CameraModel
        Their CAHV/CAHVOR/CAHVORE models, in one frame.
    out_size : (int, int), optional
        Rectified (width, height); default the left frame's size.
    params : RectifyParams

    Returns
    -------
    RectifiedPair

    Raises
    ------
    CameraModelError
        A model is for another image size.
    StereoGeometryError
        The models do not form a stereo pair (see :func:`rectified_geometry`).
    """
    left_size, right_size = _image_size(left, "left"), _image_size(right, "right")
    left_model, note_l = _fit_model(left_model, left_size, "left")
    right_model, note_r = _fit_model(right_model, right_size, "right")
    geometry = rectified_geometry(
        left_model, right_model, left_size=left_size, right_size=right_size, out_size=out_size, params=params
    )
    mlx, mly, valid_l = rectification_map(left_model, geometry, left_size, "left")
    mrx, mry, valid_r = rectification_map(right_model, geometry, right_size, "right")
    rect_l = _remap(left, mlx, mly, params.interpolation)
    rect_r = _remap(right, mrx, mry, params.interpolation)

    refinement: dict[str, Any] = {"applied": False, "reason": "refinement disabled"}
    if params.refine_alignment:
        pl, pr = match_features(rect_l, rect_r, params, valid_left=valid_l, valid_right=valid_r)
        correction, refinement = refine_alignment(pl, pr, geometry, params)
        if correction is not None:
            geometry = replace(geometry, right_correction=correction[0], right_scale=correction[1])
            mrx, mry, valid_r = rectification_map(right_model, geometry, right_size, "right")
            rect_r = _remap(right, mrx, mry, params.interpolation)

    residuals: dict[str, Any] = {"measured": False, "reason": "residual measurement disabled"}
    if params.measure_residuals:
        residuals = vertical_residuals(rect_l, rect_r, params, valid_left=valid_l, valid_right=valid_r)

    in_rover = geometry.frame == ROVER_NAV_FRAME
    rotation = geometry.rotation.T.copy() if in_rover else None
    info: dict[str, Any] = {
        "approximate": bool(left_model.approximate or right_model.approximate),
        "camera_frame": CAMERA_FRAME_DOC,
        "rover_frame": ROVER_FRAME_DOC if in_rover else None,
        "translation_cam_to_rover_m": geometry.left_centre.tolist() if in_rover else None,
        "baseline_m": geometry.baseline_m,
        "focal_px": geometry.focal_px,
        "model_types": [left_model.kind, right_model.kind],
        "rectified_left_model": geometry.model("left").to_dict(),
        "rectified_right_model": geometry.model("right").to_dict(),
        "valid_fraction_left": float(valid_l.mean()),
        "valid_fraction_right": float(valid_r.mean()),
        "interpolation": params.interpolation,
        "alignment_refinement": refinement,
        "notes": [n for n in (note_l, note_r) if n],
    }
    return RectifiedPair(rect_l, rect_r, geometry.calibration(), rotation, residuals, info)


def _rotation(rx: float, ry: float, rz: float) -> FloatArray:
    import cv2

    rot, _ = cv2.Rodrigues(np.array([rx, ry, rz], dtype=np.float64))
    return np.asarray(rot, dtype=np.float64)


def refine_alignment(
    points_left: FloatArray,
    points_right: FloatArray,
    geometry: RectifiedGeometry,
    params: RectifyParams = DEFAULT_PARAMS.rectify,
) -> tuple[tuple[FloatArray, float] | None, dict[str, Any]]:
    """Residual pitch, roll and focal scale of the right eye from matches on a rectified pair.

    Camera models of real eyes are good to a fraction of a milliradian, nominal ones to several
    milliradians and about 1 % in focal length; what is left shows as a row offset (pitch), a
    row tilt (roll) and a row stretch (scale) between the rectified images.  This fits the
    small rotation M and scale s of the right rectified camera that bring matched rows together
    (robust soft-L1 least squares, 0.5 px scale).  Yaw is not fitted: it moves matches along
    rows only, i.e. it would change disparities and so depths, which stay the models'.

    Parameters
    ----------
    points_left, points_right : (n, 2) float64
        Matched pixels in the current rectified left and right images.
    geometry : RectifiedGeometry
        The geometry those images were rectified with.
    params : RectifyParams

    Returns
    -------
    correction : ((3, 3) float64, float) or None
        ``right_correction`` and ``right_scale`` for a geometry without them; None when not applied.
    info : dict
        ``applied``, the angles in mrad, the scale, the match count and the model-only
        residuals, or the ``reason`` it was not applied.
    """
    from scipy.optimize import least_squares

    check_shape(points_left, ("N", 2), "points_left")
    check_shape(points_right, ("N", 2), "points_right")
    if geometry.right_scale != 1.0 or not np.array_equal(geometry.right_correction, np.eye(3)):
        raise ValueError("refine_alignment expects an unrefined geometry")
    n = int(points_left.shape[0])
    if n < params.min_matches:
        return None, {"applied": False, "n_matches": n, "reason": f"only {n} feature matches to fit"}
    f, cx, cy = geometry.focal_px, geometry.cx, geometry.cy
    rays = np.column_stack([(points_right - (cx, cy)) / f, np.ones(n)])  # (n, 3) right-camera rays

    def row_error(w: FloatArray) -> FloatArray:
        q = rays @ _rotation(w[0], 0.0, w[1]).T
        return math.exp(w[2]) * f * q[:, 1] / q[:, 2] + cy - points_left[:, 1]

    fit = least_squares(row_error, np.zeros(3), loss="soft_l1", f_scale=0.5)
    pitch, roll, log_scale = (float(v) for v in fit.x)
    info: dict[str, Any] = {
        "n_matches": n,
        "pitch_mrad": pitch * 1e3,
        "roll_mrad": roll * 1e3,
        "focal_scale": math.exp(log_scale),
        "model_only": _residual_stats(points_left, points_right),
    }
    largest = max(abs(pitch), abs(roll)) * 1e3
    why = None
    if not fit.success:
        why = str(fit.message)
    elif largest > params.max_refinement_mrad:
        why = f"{largest:.1f} mrad exceeds {params.max_refinement_mrad} mrad"
    elif abs(math.expm1(log_scale)) > params.max_scale_refinement:
        why = f"focal scale {math.exp(log_scale):.4f} is off by more than {params.max_scale_refinement:.0%}"
    if why is not None:
        return None, {**info, "applied": False, "reason": f"refinement rejected: {why}"}
    # The fit maps current right rays q to corrected pixels p' = K_sf·M·q, so a corrected pixel
    # is cast with focal s·f and turned by Mᵀ: exactly ``right_scale = s``, ``right_correction = M``.
    return (_rotation(pitch, 0.0, roll), math.exp(log_scale)), {**info, "applied": True}


# ---------------------------------------------------------------------- quality
def _to_uint8_grey(img: np.ndarray, valid: np.ndarray | None) -> npt.NDArray[np.uint8]:
    """Grey 8-bit version stretched between the 0.5 and 99.5 % levels of the valid pixels."""
    grey = img.astype(np.float32)
    if grey.ndim == 3:
        grey = grey[..., :3] @ np.array([0.299, 0.587, 0.114], np.float32) if grey.shape[2] >= 3 else grey[..., 0]
    sample = grey[valid] if valid is not None and valid.any() else grey.ravel()
    lo, hi = np.percentile(sample, [0.5, 99.5]) if sample.size else (0.0, 1.0)
    scale = 255.0 / max(float(hi - lo), 1e-6)
    return np.clip((grey - lo) * scale, 0, 255).astype(np.uint8)


def match_features(
    left: np.ndarray,
    right: np.ndarray,
    params: RectifyParams = DEFAULT_PARAMS.rectify,
    *,
    valid_left: np.ndarray | None = None,
    valid_right: np.ndarray | None = None,
) -> tuple[FloatArray, FloatArray]:
    """SIFT matches between two images, ratio-tested and filtered by epipolar RANSAC.

    Parameters
    ----------
    left, right : (H, W) or (H, W, C) array
        Images (any dtype; stretched to 8-bit grey for detection).
    params : RectifyParams
    valid_left, valid_right : (H, W) bool, optional
        Where each image has data; keypoints near the no-data border are ignored.

    Returns
    -------
    points_left, points_right : (n, 2) float64
        Matched (x, y) pixel positions.
    """
    import cv2

    k = 2 * params.border_margin_px + 1
    masks: list[np.ndarray | None] = [
        None if valid is None else cv2.erode(valid.astype(np.uint8), np.ones((k, k), np.uint8), borderValue=0)
        for valid in (valid_left, valid_right)
    ]
    sift = cv2.SIFT_create(nfeatures=params.sift_features)  # type: ignore[attr-defined]
    kl, dl = sift.detectAndCompute(_to_uint8_grey(left, valid_left), masks[0])
    kr, dr = sift.detectAndCompute(_to_uint8_grey(right, valid_right), masks[1])
    empty = np.empty((0, 2))
    if dl is None or dr is None or len(kl) < 2 or len(kr) < 2:
        return empty, empty
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(dl, dr, k=2)
    good = [m[0] for m in knn if len(m) == 2 and m[0].distance < params.ratio_test * m[1].distance]
    if len(good) < 8:
        return empty, empty
    pl = np.array([kl[m.queryIdx].pt for m in good], dtype=np.float64)
    pr = np.array([kr[m.trainIdx].pt for m in good], dtype=np.float64)
    cv2.setRNGSeed(params.seed)
    _, inliers = cv2.findFundamentalMat(pl, pr, cv2.FM_RANSAC, params.ransac_threshold_px, 0.999, 5000)
    if inliers is None:
        return empty, empty
    keep = inliers.ravel().astype(bool)
    return pl[keep], pr[keep]


def vertical_residuals(
    left: np.ndarray,
    right: np.ndarray,
    params: RectifyParams = DEFAULT_PARAMS.rectify,
    *,
    valid_left: np.ndarray | None = None,
    valid_right: np.ndarray | None = None,
) -> dict[str, Any]:
    """Vertical misalignment of a stereo pair measured on feature matches.

    Parameters
    ----------
    left, right : (H, W) or (H, W, C) array
        A rectified (or raw, for comparison) pair.
    params : RectifyParams
    valid_left, valid_right : (H, W) bool, optional
        Where each image has data.

    Returns
    -------
    dict
        ``measured``, ``n_matches`` and, when measured, ``median_abs_dy_px``, ``mean_abs_dy_px``,
        ``p90_abs_dy_px``, ``median_dy_px`` (y_R − y_L), ``median_disparity_px`` (x_L − x_R) and
        ``negative_disparity_fraction``.
    """
    pl, pr = match_features(left, right, params, valid_left=valid_left, valid_right=valid_right)
    n = int(pl.shape[0])
    if n < params.min_matches:
        return {
            "measured": False,
            "n_matches": n,
            "reason": f"only {n} consistent feature matches (need {params.min_matches})",
        }
    return _residual_stats(pl, pr)


def _residual_stats(pl: FloatArray, pr: FloatArray) -> dict[str, Any]:
    if pl.shape[0] == 0:
        return {"measured": False, "n_matches": 0, "reason": "no feature matches"}
    dy = pr[:, 1] - pl[:, 1]
    disparity = pl[:, 0] - pr[:, 0]
    return {
        "measured": True,
        "n_matches": int(pl.shape[0]),
        "median_abs_dy_px": float(np.median(np.abs(dy))),
        "mean_abs_dy_px": float(np.mean(np.abs(dy))),
        "p90_abs_dy_px": float(np.percentile(np.abs(dy), 90)),
        "median_dy_px": float(np.median(dy)),
        "median_disparity_px": float(np.median(disparity)),
        "negative_disparity_fraction": float(np.mean(disparity < 0)),
    }
