"""The ground frame both printable routes build on: up, forward and right of the terrain.

Owns :func:`ground_frame` (camera metres → ground metres: a given up vector, or a robust
plane fit oriented toward the camera; forward = the optical axis projected onto the ground)
and :class:`Surface`, the checked input surface with its frame that either route receives.
The study's camera frame (x right, y up, z forward) is left-handed, so the transform has
``det < 0``: the print is the terrain with its true handedness.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.worker.pipeline.checks import check_shape
from services.worker.pipeline.geometry.mesh import corner_normals, face_corners
from services.worker.pipeline.geometry.transform import affine
from services.worker.pipeline.params import PrintParams
from services.worker.pipeline.types import BoolArray, FloatArray, IntArray
from shared.errors import DegenerateGeometryError, InputError

__all__ = ["Surface", "ground_frame"]


@dataclass(frozen=True)
class Surface:
    """The checked input surface and its ground frame, handed to either route."""

    vertices: FloatArray  # (n, 3) camera metres
    faces: IntArray  # (m, 3)
    observed: BoolArray  # (n,)
    frame: FloatArray  # (4, 4) camera metres → ground metres


def ground_frame(
    vertices: FloatArray, faces: IntArray, params: PrintParams, *, up: FloatArray | None = None
) -> FloatArray:
    """Camera-metres → ground-metres transform: x right, y forward (away from the rover), z up.

    The up axis is ``up`` when given, otherwise the normal of a robust plane fit (area-weighted
    face centroids, Cauchy-reweighted PCA) oriented toward the camera at the origin.  Forward is
    the camera's optical axis projected onto the ground plane (the image's up direction when the
    camera looks straight down), so the print is "seen from the rover".

    Parameters
    ----------
    vertices : (n, 3) float64, metres, camera frame
    faces : (m, 3) int64
    params : PrintParams
    up : (3,) float64, optional

    Returns
    -------
    transform : (4, 4) float64
        Homogeneous map; origin at the plane's robust centroid.  ``det < 0`` (the camera frame is
        left-handed).
    """
    a, b, c = face_corners(vertices, faces)  # (3, m) each
    centroids = (a + b + c) / 3.0  # (3, m); = vertices[faces].mean(axis=1).T, bit for bit, 3× faster
    n = corner_normals(a, b, c).T  # (3, m)
    # = triangle_areas, bit for bit: norm's sum of squares runs x, y, z left to right, as here (~3× faster).
    areas = 0.5 * np.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
    if not np.isfinite(areas).all() or areas.sum() <= 0:
        raise DegenerateGeometryError("mesh has zero surface area", faces=int(faces.shape[0]))
    centre, normal = _robust_plane(centroids, areas, params)
    if up is None:
        # The camera looks down at terrain, so the camera is on the up side of the ground.
        up_axis = normal if np.dot(normal, -centre) >= 0 else -normal
    else:
        check_shape(np.asarray(up), (3,), "up")
        up_axis = np.asarray(up, dtype=np.float64)
        norm = float(np.linalg.norm(up_axis))
        if not np.isfinite(norm) or norm == 0:
            raise InputError("up must be a finite non-zero vector", up=up_axis.tolist())
        up_axis = up_axis / norm
        # A mast camera may sit below the terrain's centroid (a hillside ahead), but it always sees
        # some ground beneath it: if nearly all of the surface lies above the camera, up is flipped.
        heights = up_axis @ centroids  # (m,) height above the camera, metres
        if np.percentile(heights, 2.0) > 0.0:
            raise InputError(
                "up points away from the camera (the camera would be below all of the terrain); pass "
                "the direction toward the sky",
                up=up_axis.tolist(),
            )
    # The optical axis, or, looking (almost) straight down, the image's up direction (the far
    # side).  The probes are orthogonal, so when one is near-parallel to up the other is not.
    forward = _tangent(np.array([0.0, 0.0, 1.0]), up_axis)
    if np.linalg.norm(forward) < 0.1:
        forward = _tangent(np.array([0.0, 1.0, 0.0]), up_axis)
    forward = forward / np.linalg.norm(forward)
    right = np.cross(up_axis, forward)  # = camera +x in the study's left-handed camera frame
    rotation = np.vstack([right, forward, up_axis])
    return affine(rotation, -rotation @ centre)


def _robust_plane(points: FloatArray, weights: FloatArray, params: PrintParams) -> tuple[FloatArray, FloatArray]:
    """Robust centre and normal of (3, m) points (coordinate rows) with (m,) weights.

    Each round's weighted centre and covariance come from one matrix-vector product over the
    points' first and second moments about the plain weighted centroid, taken once, instead of
    re-centring and multiplying the points every round.  About that centroid the moments are of
    the spread's own size, so the covariance loses no digits that matter: the fit agrees with the
    re-centred one to rounding (~1e-13 relative).  The products are ``einsum``'s single-threaded
    loops: a BLAS call this thin (9 rows) spends more on waking its threads than on the sum.
    """
    origin = points @ (weights / weights.sum())
    moments = np.empty((len(_PAIRS) + 3, points.shape[1]))
    offset = np.subtract(points, origin[:, None], out=moments[:3])  # (3, m) metres from the centroid
    for row, (i, j) in enumerate(_PAIRS, start=3):
        np.multiply(offset[i], offset[j], out=moments[row])
    pairs = tuple(np.array(_PAIRS).T)

    def centred(w: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Return the w-weighted centre (relative to ``origin``) and the covariance about it."""
        sums = np.einsum("km,m->k", moments, w) / w.sum()
        shift = sums[:3]
        second = np.empty((3, 3))
        second[pairs] = sums[3:]
        second[pairs[::-1]] = sums[3:]
        return shift, second - np.outer(shift, shift)

    shift, normal, w = np.zeros(3), np.array([0.0, 1.0, 0.0]), weights
    first = centred(weights)  # the first round's, and the spread's below
    residual, scaled = np.empty_like(weights), np.empty_like(weights)
    for round_ in range(params.ground_iterations):
        shift, cov = centred(w) if round_ else first
        _, vecs = np.linalg.eigh(cov)
        normal = vecs[:, 0]
        if round_ == params.ground_iterations - 1:
            break  # the last round's weights would never be read
        np.einsum("i,im->m", normal, offset, out=residual)
        residual -= float(normal @ shift)
        np.abs(residual, out=residual)
        sigma = 1.4826 * _median(residual)
        if sigma <= 0:
            break
        np.divide(residual, params.ground_cauchy_scale * sigma, out=scaled)
        np.square(scaled, out=scaled)
        scaled += 1.0
        w = np.divide(weights, scaled)
    mean, cov = first
    spread = np.linalg.eigvalsh(cov + np.outer(shift - mean, shift - mean))  # the covariance about the centre
    if spread[1] <= 1e-12 * max(spread[2], 1e-300):
        raise DegenerateGeometryError("surface is a line or a point: no ground plane", eigenvalues=spread.tolist())
    return origin + shift, normal


#: The (i, j) coordinate pairs of a symmetric 3×3 second moment's upper triangle.
_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def _median(values: FloatArray) -> float:
    """``np.median`` of finite values, bit for bit: one selection instead of its two-point partition."""
    half = values.size // 2
    part = np.partition(values, half)
    if values.size % 2:
        return float(part[half])
    # Every value before the half-th order statistic is ≤ it: the largest of them is the one below.
    return float((part[:half].max() + part[half]) / 2.0)


def _tangent(vector: FloatArray, normal: FloatArray) -> FloatArray:
    return vector - float(np.dot(vector, normal)) * normal
