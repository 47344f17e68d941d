"""Nominal camera models of MSL's Navcams and Hazcams, for records that carry no model.

Owns the documented geometry (baselines, head and mounting positions, 45° Hazcam tilt) and
the flight-calibration optics below, and :func:`nominal_model`, which points them by a
record's mast angles.  Every model it builds is flagged ``approximate``.
"""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np
import numpy.typing as npt

from services.worker.pipeline.camera.model import CAMERA_FRAME, ROVER_NAV_FRAME, CameraModel
from shared.errors import CameraModelError

FloatArray = npt.NDArray[np.float64]

__all__ = ["nominal_model"]

#: Documented MSL camera geometry used when a record carries no model (Maki et al. 2012:
#: Navcam 45° FOV, 0.82 mrad/px, 42.4 cm baseline; Hazcam 124° fish-eye, 16.7 cm front / 10 cm
#: rear baselines).  Optics come from flight calibrations printed in PDS3 labels — Navcam:
#: NLB_427411646EDR_D0080234TRAV00069M1 (4×4-averaged, scaled to 1024²: f 1224.8 px) and
#: NRB_701384494RAD_F0933408NCAM00200M1 (f 1220.3 px, distortion R); Hazcam:
#: RLB_701384675RAS_F0933408RHAZ00337M1.  Both eyes share one optics (mean focal length,
#: detector-centre principal point): a real model's principal point encodes that camera's own
#: mounting, and mixing two eyes' centres with parallel nominal axes would misalign rows by
#: their difference (15 px for the labels above).
_NOMINAL_OPTICS: dict[str, dict[str, Any]] = {
    "NAV": {"hs": 1222.5, "vs": 1222.4, "hc": 511.5, "vc": 511.5, "r": (1.33978e-05, 0.00183708, -0.0057961)},
    "HAZ": {
        "hs": 456.47,
        "vs": 456.47,
        "hc": 511.5,
        "vc": 511.5,
        "r": (4.0e-06, -0.014132, -0.00714),
        "e": (0.002847, 0.001342, 0.00022),
        "mtype": 3,
        "mparm": 0.37,
    },
}
_NOMINAL_BASELINE_M = {"NAV": 0.424, "FHAZ": 0.167, "RHAZ": 0.100}
# Navcam: head reference point (MODEL_TRANSFORM_VECTOR of the NLB label) and the left eye's offset
# from it along (forward, right, down) of the head, measured from that label's model.
_NAV_HEAD = (0.8045, 0.5593, -1.9061)
_NAV_LEFT_OFFSET = (0.1147, -0.2140, -0.0333)
# Hazcams are body-fixed, 45° below the horizon (the RLB label's axis is 45.1° down).  The rear
# pair's centre follows from the RLB label's C; the front pair's centre is ASSUMED to mirror it
# through the rover's y-z plane (no front Hazcam label is on hand).
_HAZ_EL_DEG = -45.0
_RHAZ_CENTRE = (-0.9757, 0.5022, -0.7800)
_FHAZ_CENTRE = (0.9757, 0.5022, -0.7800)


def nominal_model(
    instrument: str,
    *,
    mast_az_deg: float | None = None,
    mast_el_deg: float | None = None,
    width: int = 1024,
    height: int = 1024,
) -> CameraModel:
    """Nominal (documented, not per-image) model of an MSL Navcam or Hazcam, flagged approximate.

    Parameters
    ----------
    instrument : str
        MSL instrument name: ``NAV_LEFT_B``, ``NAV_RIGHT_A``, ``FHAZ_LEFT_B``, ``RHAZ_RIGHT_A``…
    mast_az_deg, mast_el_deg : float, optional
        Navcam pointing (azimuth clockwise from rover +x, elevation up), degrees.  Without them
        a Navcam model is expressed in a camera frame (``CAMERA``): the stereo geometry is
        right but nothing relates it to the rover.
    width, height : int
        Image size; a downsampled full frame is handled by resizing the 1024² model.

    Returns
    -------
    CameraModel
    """
    name = instrument.strip().upper()
    m = re.match(r"^(NAV|FHAZ|RHAZ)_(LEFT|RIGHT)(_[AB])?$", name)
    if not m:
        raise CameraModelError(
            f"no nominal camera model for {instrument!r} (MSL NAV_*, FHAZ_*, RHAZ_* only)", instrument=instrument
        )
    cam, side = m.group(1), m.group(2)
    optics = _NOMINAL_OPTICS["NAV" if cam == "NAV" else "HAZ"]
    baseline = _NOMINAL_BASELINE_M[cam]
    sign = -1.0 if side == "LEFT" else 1.0
    if cam == "NAV" and (mast_az_deg is None or mast_el_deg is None):
        fwd, right, down = np.eye(3)[2], np.eye(3)[0], np.eye(3)[1]
        centre = sign * baseline / 2 * right
        frame = CAMERA_FRAME
    else:
        az = mast_az_deg if cam == "NAV" else (0.0 if cam == "FHAZ" else 180.0)
        el = mast_el_deg if cam == "NAV" else _HAZ_EL_DEG
        assert az is not None and el is not None
        fwd, right, down = _head_axes(az, el)
        if cam == "NAV":
            off = np.array(_NAV_LEFT_OFFSET)
            left = np.array(_NAV_HEAD) + off[0] * fwd + off[1] * right + off[2] * down
            centre = left + (0.0 if side == "LEFT" else baseline) * right
        else:
            mid = np.array(_RHAZ_CENTRE if cam == "RHAZ" else _FHAZ_CENTRE)
            centre = mid + sign * baseline / 2 * right
        frame = ROVER_NAV_FRAME
    kind = "CAHVORE" if cam != "NAV" else "CAHVOR"
    h = optics["hs"] * right + optics["hc"] * fwd
    v = optics["vs"] * down + optics["vc"] * fwd
    model = CameraModel(
        kind,
        c=centre,
        a=fwd,
        h=h,
        v=v,
        o=fwd,
        r=np.array(optics["r"]),
        e=np.array(optics["e"]) if "e" in optics else None,
        mtype=int(optics.get("mtype", 1)),
        mparm=float(optics.get("mparm", 0.0)),
        width=1024,
        height=1024,
        frame=frame,
        approximate=True,
        meta={
            "source": "nominal",
            "instrument": name,
            "baseline_m": baseline,
            "pointing_known": frame == ROVER_NAV_FRAME,
            "note": "MSL documented geometry and flight-calibration optics, not this image's model",
        },
    )
    return model if (width, height) == (1024, 1024) else model.resized(width, height)


def _head_axes(az_deg: float, el_deg: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Forward, right and down unit vectors (rover nav frame) of a camera at azimuth/elevation."""
    az, el = math.radians(az_deg), math.radians(el_deg)
    fwd = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), -math.sin(el)])
    right = np.array([-math.sin(az), math.cos(az), 0.0])
    down = np.cross(fwd, right)
    return fwd, right, down
