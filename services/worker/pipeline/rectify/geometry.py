"""The common rectified pinhole camera of a stereo pair, and the maps that resample each eye into it.

Owns :class:`RectifiedGeometry` (axes, focal length, principal point, the right eye's
refinement), :func:`rectified_geometry` (x along the baseline, z the mean central ray; the
checks that refuse what is not a stereo pair) and :func:`rectification_map` (every
rectified pixel's ray projected through the raw model, for ``cv2.remap``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from services.worker.pipeline.camera.model import CameraModel
from services.worker.pipeline.params import DEFAULT_PARAMS, RectifyParams
from shared.errors import InputShapeError, StereoGeometryError
from shared.schemas import Calibration

FloatArray = npt.NDArray[np.float64]

__all__ = ["RectifiedGeometry", "rectification_map", "rectified_geometry"]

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
