"""Which frame a pair's points are in, and how pairs are brought into one.

Frames, from the camera out:

* the rectified left camera — vision convention x right, y down, z forward (the pipeline's
  own camera frame is x right, y *up*, z forward; the sign of y is the only difference);
* the rover frame of one site/drive (JPL ROVER_NAV_FRAME: x forward, y right, z down) — the
  raw-image records' CAHVORE models are given in it, so every pair taken at one rover
  position shares it: ``RectifiedPair.rotation_cam_to_rover`` and the rectified left camera's
  centre (``info["translation_cam_to_rover_m"]``) carry the points there;
* the site frame (JPL: x north, y east, z down) — a record's rover position ``xyz`` is the rover
  frame's origin in it and its ``attitude`` the quaternion (w, x, y, z), scalar first, rotating
  rover-frame vectors into site axes: v_site = R(q)·v_rover + xyz.  Scalar first is the only
  reading under which a rover stands upright: the sol-395 records' (0.610, 0.004, 0.031,
  −0.792) is then a 105° yaw with < 4° of tilt, read scalar-last it would be a 75° roll;
* grids and prints use (e, n, u) axes of whichever of these frames (:func:`jpl_to_enu`).

An uploaded pair without camera models has no such frame: its points stay in its own camera's
robust ground frame (``frame="camera"``) and can be fused with nothing else.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from services.worker.pipeline.checks import check_shape
from services.worker.pipeline.geometry.dem import JPL_TO_ENU, FramePoints, jpl_to_enu
from services.worker.pipeline.types import FloatArray
from shared.errors import InputError, MosaicFrameError

__all__ = [
    "CAMERA_FRAME",
    "camera_to_rover_enu",
    "common_frame",
    "quaternion_matrix",
    "rover_frame_name",
    "rover_to_site_enu",
    "site_frame_name",
]

#: Frame name of an uploaded pair's points (its own camera's robust ground frame).
CAMERA_FRAME = "camera"


def rover_frame_name(site: Any, drive: Any) -> str:
    """Name of the rover frame at one site/drive, e.g. ``"rover(site=17,drive=1064)"``."""
    return f"rover(site={site},drive={drive})"


def site_frame_name(site: Any) -> str:
    """Name of a site frame, e.g. ``"site(17)"``."""
    return f"site({site})"


def camera_to_rover_enu(
    points_cam: FloatArray, rotation_cam_to_rover: FloatArray, translation_m: FloatArray
) -> FloatArray:
    """Carry pipeline-camera points (x right, y up, z forward) into the rover frame's (e, n, u) axes.

    Parameters
    ----------
    points_cam : (N, 3) float64, metres
        Points of the rectified left camera in the pipeline's convention.
    rotation_cam_to_rover : (3, 3) float64
        Maps vision-convention camera vectors (x right, y down, z forward) to JPL rover axes.
    translation_m : (3,) float64
        The rectified left camera's centre in the rover frame, metres.

    Returns
    -------
    (N, 3) float64, metres
        (e = rover right, n = rover forward, u = up).
    """
    pts = np.asarray(points_cam, dtype=np.float64)
    check_shape(pts, ("N", 3), "points_cam")
    rotation = np.asarray(rotation_cam_to_rover, dtype=np.float64)
    check_shape(rotation, (3, 3), "rotation_cam_to_rover")
    vision = pts * np.array([1.0, -1.0, 1.0])
    rover = vision @ rotation.T + np.asarray(translation_m, dtype=np.float64).reshape(1, 3)
    return jpl_to_enu(rover)


def quaternion_matrix(quaternion: Sequence[float]) -> FloatArray:
    """Rotation matrix (3, 3) float64 of a scalar-first quaternion (w, x, y, z), normalised first.

    Raises
    ------
    InputError
        Not four finite numbers, or (near) zero norm.
    """
    q = np.asarray(quaternion, dtype=np.float64).reshape(-1)
    norm = float(np.linalg.norm(q)) if q.size == 4 else 0.0
    if q.size != 4 or not np.isfinite(q).all() or norm < 1e-6:
        raise InputError(f"a rover attitude is a quaternion (w, x, y, z), got {list(np.ravel(quaternion))}")
    w, x, y, z = q / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def rover_to_site_enu(points_enu: FloatArray, rover_xyz: Sequence[float], attitude: Sequence[float]) -> FloatArray:
    """Carry (e, n, u) points of a rover frame into the site frame's (e, n, u) axes.

    Parameters
    ----------
    points_enu : (N, 3) float64, metres
        Rover-frame points in (e, n, u) axes (e.g. from :func:`camera_to_rover_enu`).
    rover_xyz : (3,) float
        The rover frame's origin in the site frame (JPL x north, y east, z down), metres.
    attitude : (4,) float
        Quaternion (w, x, y, z) rotating rover vectors into site axes.

    Returns
    -------
    (N, 3) float64, metres
        (e = east, n = north, u = up) of the site frame.
    """
    pts = np.asarray(points_enu, dtype=np.float64)
    check_shape(pts, ("N", 3), "points_enu")
    jpl = pts @ JPL_TO_ENU  # JPL_TO_ENU is its own inverse (a symmetric signed permutation)
    xyz = np.asarray(rover_xyz, dtype=np.float64).reshape(-1)
    if xyz.size != 3 or not np.isfinite(xyz).all():
        raise InputError(f"a rover position is three numbers (x, y, z) in metres, got {list(xyz)}")
    site = jpl @ quaternion_matrix(attitude).T + xyz
    return jpl_to_enu(site)


def common_frame(pairs: Sequence[FramePoints]) -> list[FramePoints]:
    """Return the pairs in one frame: as they are when they share one, else in their site frame.

    Parameters
    ----------
    pairs : sequence of FramePoints
        Points with ``frame`` and, for rover frames, ``info`` keys ``site``, ``drive``,
        ``rover_xyz`` (3,) and ``rover_attitude`` (4,) from the raw-image records.

    Returns
    -------
    list of FramePoints
        Same order; pairs of several drives of one site carried into ``site(<site>)``.

    Raises
    ------
    MosaicFrameError
        Pairs of several camera frames (uploads without camera models), of a camera frame and a
        rover frame, of several sites, or of several drives where a rover position or attitude
        is missing.
    """
    if not pairs:
        raise InputError("no stereo pairs to bring into one frame")
    frames = sorted({p.frame for p in pairs})
    if len(frames) == 1 and (frames[0] != CAMERA_FRAME or len(pairs) == 1):
        return list(pairs)
    if CAMERA_FRAME in frames:
        raise MosaicFrameError(
            "pairs without camera models stay in their own camera frames and cannot be fused with other "
            "pairs; give every pair its camera models",
            frames=frames,
        )
    sites = sorted({str(p.info.get("site")) for p in pairs})
    if len(sites) != 1 or sites[0] == "None":
        raise MosaicFrameError(
            f"pairs from different sites ({', '.join(sites)}) have no common frame: site frames are not tied "
            "to each other in the raw-image records",
            frames=frames,
            sites=sites,
        )
    missing = [p.pair_id for p in pairs if p.info.get("rover_xyz") is None or p.info.get("rover_attitude") is None]
    if missing:
        raise MosaicFrameError(
            f"pairs from different drives need the rover's position and attitude; missing for {missing}",
            frames=frames,
            pairs=missing,
        )
    target = site_frame_name(pairs[0].info.get("site"))
    out = []
    for p in pairs:
        xyz, att = p.info["rover_xyz"], p.info["rover_attitude"]
        centre = rover_to_site_enu(np.asarray(p.camera_center, dtype=np.float64).reshape(1, 3), xyz, att)[0]
        out.append(replace(p, points=rover_to_site_enu(p.points, xyz, att), camera_center=centre, frame=target))
    return out
