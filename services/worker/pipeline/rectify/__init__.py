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

This package owns :func:`rectify_pair`, the entry point (model/image size checks, resampling,
optional refinement, the result's frames and provenance).  Modules: ``geometry`` (the common
rectified camera and the resampling maps) and ``features`` (feature matches: alignment
refinement and vertical residuals).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from services.worker.pipeline.camera.model import ROVER_NAV_FRAME, CameraModel
from services.worker.pipeline.params import DEFAULT_PARAMS, RectifyParams
from services.worker.pipeline.rectify.features import match_features, refine_alignment, vertical_residuals
from services.worker.pipeline.rectify.geometry import RectifiedGeometry, rectification_map, rectified_geometry
from shared.errors import CameraModelError, InputShapeError
from shared.schemas import Calibration

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "CAMERA_FRAME_DOC",
    "ROVER_FRAME_DOC",
    "RectifiedGeometry",
    "RectifiedPair",
    "match_features",
    "rectification_map",
    "rectified_geometry",
    "rectify_pair",
    "refine_alignment",
    "vertical_residuals",
]

#: Frames named in ``RectifiedPair.info`` so that consumers need not guess conventions.
CAMERA_FRAME_DOC = "rectified left camera: x right, y down, z forward (vision convention), metres"
ROVER_FRAME_DOC = "ROVER_NAV_FRAME (JPL): x forward, y right, z down, metres"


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
