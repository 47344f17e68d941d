"""The JPL camera model — CAHV, CAHVOR and CAHVORE — validated, projected and inverted.

Owns :class:`CameraModel` (construction checks, :meth:`~CameraModel.project`,
:meth:`~CameraModel.cast`, resizing, our JSON form), its linear decomposition
(:class:`LinearIntrinsics`) and the frame names.  Definitions: Yakimovsky & Cunningham (1978)
for CAHV, Gennery (2001) for CAHVOR's radial distortion about the optical axis O, Gennery
(2006) for CAHVORE's fish-eye linearity and moving entrance pupil E.  Conventions are JPL's:
the image origin is the centre of the upper-left pixel, x (sample) grows right and y (line)
grows down; C is in metres in the model's reference frame (ROVER_NAV_FRAME for rover
products: x forward, y right, z down).  Reading models from files is ``camera.parsers``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from services.worker.pipeline.camera.numerics import (
    SMALL_ANGLE,
    chi_from_theta,
    frozen,
    newton,
    normalise,
    theta_from_chi,
)
from services.worker.pipeline.checks import check_shape
from shared.errors import CameraModelError

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]

__all__ = ["CAMERA_FRAME", "MODEL_FORMAT", "ROVER_NAV_FRAME", "CameraModel", "LinearIntrinsics"]

#: Version tag written by :meth:`CameraModel.to_dict` (and recognised by the loader).
MODEL_FORMAT = "marsprint-camera-model/1"
#: Frame of rover camera models: JPL's rover navigation frame (x forward, y right, z down).
ROVER_NAV_FRAME = "ROVER_NAV_FRAME"
#: Frame of a nominal model whose pointing is unknown: C at the origin, A = +z, H' = +x, V' = +y.
CAMERA_FRAME = "CAMERA"

_KINDS = ("CAHV", "CAHVOR", "CAHVORE")
# CAHVORE model types (Gennery 2006): 1 perspective, 2 fish-eye, 3 general (linearity = mparm).
_CAHVORE_TYPES = (1, 2, 3)

# |A| and |O| may deviate from 1 by label rounding (6 significant digits); more means a bad model.
_UNIT_TOL = 1e-3


@dataclass(frozen=True)
class LinearIntrinsics:
    """The linear (CAHV) part of a model, decomposed as in Yakimovsky & Cunningham.

    Attributes
    ----------
    hs, vs : float
        Horizontal and vertical focal lengths, pixels (|A×H|, |A×V|).
    hc, vc : float
        Principal point (optical centre) column and row, pixels (A·H, A·V).
    h_prime, v_prime : (3,) float64
        Unit image-plane axes (along rows, along columns) in the model frame.
    skew_rad : float
        Deviation of the angle between H' and V' from 90°, radians.
    """

    hs: float
    vs: float
    hc: float
    vc: float
    h_prime: FloatArray
    v_prime: FloatArray
    skew_rad: float


@dataclass(frozen=True)
class CameraModel:
    """A CAHV, CAHVOR or CAHVORE camera model.

    Attributes
    ----------
    kind : {"CAHV", "CAHVOR", "CAHVORE"}
    c : (3,) float64
        Entrance-pupil centre, metres in ``frame``.
    a : (3,) float64
        Unit axis, normal to the image plane, pointing out of the camera.
    h, v : (3,) float64
        Horizontal / vertical information vectors, pixels.
    o : (3,) float64 or None
        Unit optical (distortion-symmetry) axis; CAHVOR and CAHVORE only.
    r : (3,) float64 or None
        Radial-distortion coefficients (ρ0, ρ1, ρ2); CAHVOR and CAHVORE only.
    e : (3,) float64 or None
        Entrance-pupil movement coefficients (ε0, ε1, ε2), metres; CAHVORE only.
    mtype : int
        CAHVORE model type: 1 perspective, 2 fish-eye, 3 general.
    mparm : float
        CAHVORE model parameter (the linearity when ``mtype`` is 3).
    width, height : int or None
        Image size the model applies to, pixels (None when the source does not say).
    frame : str
        Reference frame of C, A, H, V, O (``ROVER_NAV_FRAME`` for rover products).
    approximate : bool
        True for nominal (documented, not per-image) models.
    meta : dict
        Provenance: instrument, image id, source kind, notes.
    """

    kind: str
    c: FloatArray
    a: FloatArray
    h: FloatArray
    v: FloatArray
    o: FloatArray | None = None
    r: FloatArray | None = None
    e: FloatArray | None = None
    mtype: int = 1
    mparm: float = 0.0
    width: int | None = None
    height: int | None = None
    frame: str = ROVER_NAV_FRAME
    approximate: bool = False
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            raise CameraModelError(f"unknown camera model type {self.kind!r} (CAHV, CAHVOR or CAHVORE)", kind=self.kind)
        for name in ("c", "a", "h", "v", "o", "r", "e"):
            value = getattr(self, name)
            needed = (
                name in "cahv" or (name in "or" and self.kind != "CAHV") or (name == "e" and self.kind == "CAHVORE")
            )
            if value is None:
                if needed:
                    raise CameraModelError(f"{self.kind} model lacks its {name.upper()} vector", kind=self.kind)
                continue
            arr = np.array(value, dtype=np.float64).reshape(-1)
            if arr.shape != (3,) or not np.all(np.isfinite(arr)):
                raise CameraModelError(
                    f"{name.upper()} must be three finite numbers, got {np.asarray(value).tolist()}", component=name
                )
            arr.setflags(write=False)
            object.__setattr__(self, name, arr if needed else None)
        if self.kind == "CAHVORE" and int(self.mtype) not in _CAHVORE_TYPES:
            raise CameraModelError(f"CAHVORE model type must be 1, 2 or 3, got {self.mtype}", mtype=self.mtype)
        object.__setattr__(self, "mtype", int(self.mtype) if self.kind == "CAHVORE" else 1)
        object.__setattr__(self, "mparm", float(self.mparm) if self.kind == "CAHVORE" else 0.0)
        for name in ("a", "o"):
            vec = getattr(self, name)
            if vec is not None and abs(float(np.linalg.norm(vec)) - 1.0) > _UNIT_TOL:
                raise CameraModelError(
                    f"{name.upper()} must be a unit vector, |{name.upper()}| = {np.linalg.norm(vec):.6f}",
                    component=name,
                )
        if self.o is not None:
            # Gennery's O is a unit vector; labels print it to 6 digits (|O| − 1 ~ 1e-5), and that
            # rounding alone breaks project(cast(p)) = p by ~1e-3 px on a fish-eye model.
            object.__setattr__(self, "o", frozen(self.o / np.linalg.norm(self.o)))
        if not math.isfinite(self.mparm):
            raise CameraModelError("CAHVORE model parameter must be finite", mparm=self.mparm)
        if abs(float(self.a @ np.cross(self.v, self.h))) < 1e-9:
            raise CameraModelError("A, H and V are degenerate (A·(V×H) = 0)")
        for name in ("width", "height"):
            size = getattr(self, name)
            if size is not None and (int(size) != size or size <= 0):
                raise CameraModelError(f"model {name} must be a positive integer, got {size}", **{name: size})

    # ------------------------------------------------------------------ properties
    @property
    def linearity(self) -> float:
        """Gennery's linearity L: 1 = perspective, 0 = fish-eye (θ = χ), else general."""
        if self.kind != "CAHVORE" or self.mtype == 1:
            return 1.0
        return 0.0 if self.mtype == 2 else self.mparm

    @property
    def intrinsics(self) -> LinearIntrinsics:
        """Focal lengths, optical centre and image axes of the linear part."""
        a, h, v = self.a, self.h, self.v
        hc, vc = float(a @ h), float(a @ v)
        hs, vs = float(np.linalg.norm(np.cross(a, h))), float(np.linalg.norm(np.cross(a, v)))
        h_prime, v_prime = (h - hc * a) / hs, (v - vc * a) / vs
        skew = math.asin(max(-1.0, min(1.0, float(h_prime @ v_prime))))
        return LinearIntrinsics(hs, vs, hc, vc, h_prime, v_prime, skew)

    @property
    def focal_length_px(self) -> tuple[float, float]:
        """(horizontal, vertical) focal length, pixels."""
        k = self.intrinsics
        return k.hs, k.vs

    @property
    def optical_centre(self) -> tuple[float, float]:
        """Principal point (column, row), pixels."""
        k = self.intrinsics
        return k.hc, k.vc

    @property
    def pointing(self) -> FloatArray:
        """(3,) float64 unit camera axis A in ``frame``."""
        return np.array(self.a / np.linalg.norm(self.a))

    def pointing_az_el(self) -> tuple[float, float]:
        """Azimuth (clockwise from +x towards +y) and elevation (up positive) of A, degrees.

        Meaningful in ``ROVER_NAV_FRAME`` (z down), where these match the records' mast angles.
        """
        a = self.pointing
        return math.degrees(math.atan2(a[1], a[0])) % 360.0, math.degrees(math.asin(-a[2]))

    # ------------------------------------------------------------------ projection
    def project(self, points: FloatArray) -> FloatArray:
        """Project 3-D points to pixels, distortion (and pupil movement) included.

        Parameters
        ----------
        points : (n, 3) float64
            Points in ``frame``, metres.

        Returns
        -------
        (n, 2) float64
            (x, y) pixels; NaN for points behind the camera or outside the model's domain.
        """
        check_shape(points, ("N", 3), "points")
        return self._project_relative(np.asarray(points, dtype=np.float64) - self.c, moving_pupil=True)

    def project_directions(self, directions: FloatArray) -> FloatArray:
        """Project ray directions (vanishing points) to pixels.

        A direction has no distance, so CAHVORE's entrance-pupil movement drops out, exactly as
        in JPL's ``cmod_cahvore_3d_to_2d_point``; this is the mapping rectification resamples with.

        Parameters
        ----------
        directions : (n, 3) float64
            Directions in ``frame`` (any length > 0).

        Returns
        -------
        (n, 2) float64
            (x, y) pixels; NaN where the direction is behind the camera or outside the domain.
        """
        check_shape(directions, ("N", 3), "directions")
        return self._project_relative(np.asarray(directions, dtype=np.float64), moving_pupil=False)

    def cast(self, pixels: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Cast pixels to rays, distortion removed (the inverse of :meth:`project`).

        Parameters
        ----------
        pixels : (n, 2) float64
            (x, y) pixels.

        Returns
        -------
        origins : (n, 3) float64
            Ray origins in ``frame``, metres (C, or CAHVORE's moved entrance pupil).
        directions : (n, 3) float64
            Unit ray directions; NaN where the pixel has no ray (outside the model's domain).
        """
        check_shape(pixels, ("N", 2), "pixels")
        xy = np.asarray(pixels, dtype=np.float64)
        rp = self._linear_rays(xy)
        origins = np.broadcast_to(self.c, rp.shape).copy()
        if self.kind == "CAHV":
            return origins, normalise(rp)
        if self.kind == "CAHVOR":
            return origins, self._undistort_cahvor(normalise(rp))
        shift, directions = self._undistort_cahvore(rp)
        assert self.o is not None
        return origins + shift[:, None] * self.o, directions

    # ------------------------------------------------------------------ variants
    def resized(self, width: int, height: int) -> CameraModel:
        """Return the model for the same frame uniformly resampled to ``width`` × ``height``.

        Valid for downsampled full frames (pixel averaging); a subframe needs its own model.
        """
        if self.width is None or self.height is None:
            raise CameraModelError("cannot resize a model whose image size is unknown")
        sx, sy = width / self.width, height / self.height
        # Pixel centres map as x' = (x + 0.5)·s − 0.5, i.e. H' = s·H + (s/2 − 1/2)·A.
        h = sx * self.h + (0.5 * sx - 0.5) * self.a
        v = sy * self.v + (0.5 * sy - 0.5) * self.a
        return replace(self, h=h, v=v, width=int(width), height=int(height))

    def to_dict(self) -> dict[str, Any]:
        """Return our JSON form (read back by :func:`load_camera_model`)."""
        out: dict[str, Any] = {"format": MODEL_FORMAT, "type": self.kind}
        for name in ("c", "a", "h", "v", "o", "r", "e"):
            value = getattr(self, name)
            if value is not None:
                out[name.upper()] = [float(x) for x in value]
        if self.kind == "CAHVORE":
            out["mtype"], out["mparm"] = self.mtype, self.mparm
        k = self.intrinsics
        out.update(
            width=self.width,
            height=self.height,
            frame=self.frame,
            approximate=self.approximate,
            derived={
                "focal_length_px": [k.hs, k.vs],
                "optical_centre_px": [k.hc, k.vc],
                "pointing": [float(x) for x in self.pointing],
                "linearity": self.linearity,
            },
            meta=dict(self.meta),
        )
        return out

    # ------------------------------------------------------------------ internals
    def _linear_rays(self, xy: FloatArray) -> FloatArray:
        """(n, 3) rays of the linear model, scaled so that their A component is ≈ 1/focal·focal."""
        x, y = xy[:, :1], xy[:, 1:2]
        f = self.v[None, :] - y * self.a[None, :]
        g = self.h[None, :] - x * self.a[None, :]
        # Dividing by A·(V×H) fixes the sign whatever the handedness of H and V.
        return np.cross(f, g) / float(self.a @ np.cross(self.v, self.h))

    def _image_coords(self, rp: FloatArray) -> FloatArray:
        alpha = rp @ self.a
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = np.stack([rp @ self.h / alpha, rp @ self.v / alpha], axis=1)
        xy[~(alpha > 0)] = np.nan
        return xy

    def _project_relative(self, p_c: FloatArray, *, moving_pupil: bool) -> FloatArray:
        if self.kind == "CAHV":
            return self._image_coords(p_c)
        o, r = self.o, self.r
        assert o is not None and r is not None
        zeta = p_c @ o
        lam3 = p_c - zeta[:, None] * o
        if self.kind == "CAHVOR":
            with np.errstate(divide="ignore", invalid="ignore"):
                tau = np.einsum("ij,ij->i", lam3, lam3) / zeta**2
            mu = r[0] + r[1] * tau + r[2] * tau**2
            xy = self._image_coords(p_c + mu[:, None] * lam3)
            xy[~(zeta > 0)] = np.nan
            return xy
        lam = np.linalg.norm(lam3, axis=1)
        theta = np.arctan2(lam, zeta)
        if moving_pupil:
            theta = self._solve_theta(zeta, lam, theta)
        lin = self.linearity
        valid = np.isfinite(theta) & (theta * abs(lin) < math.pi / 2 - 1e-9)
        chi = chi_from_theta(theta, lin)
        chi2 = chi**2
        mu = r[0] + r[1] * chi2 + r[2] * chi2**2
        # zeta' = λ/χ, continued to ζ on the axis where both vanish.
        with np.errstate(divide="ignore", invalid="ignore"):
            zetap = np.where(theta > SMALL_ANGLE, lam / chi, zeta)
        rp = zetap[:, None] * o + (1.0 + mu)[:, None] * lam3
        xy = self._image_coords(rp)
        xy[~valid] = np.nan
        return xy

    def _solve_theta(self, zeta: FloatArray, lam: FloatArray, theta0: FloatArray) -> FloatArray:
        """Angle θ of the incoming ray about O when the pupil sits at C + Δ(θ)·O (Gennery 2006)."""
        e = self.e
        assert e is not None

        def step(theta: FloatArray, i: IntArray) -> FloatArray:
            z, lm = zeta[i], lam[i]
            s, c = np.sin(theta), np.cos(theta)
            t2 = theta**2
            ep = e[0] + e[1] * t2 + e[2] * t2**2
            dep = 2 * e[1] * theta + 4 * e[2] * theta * t2
            # g(θ) = ζ sin θ − λ cos θ − (θ − sin θ)·ε(θ) vanishes on the ray through P.
            g = z * s - lm * c - (theta - s) * ep
            dg = z * c + lm * s - (1 - c) * ep - (theta - s) * dep
            with np.errstate(divide="ignore", invalid="ignore"):
                return np.where(np.abs(dg) > 1e-300, g / dg, 0.0)

        return newton(step, theta0)

    def _undistort_cahvor(self, rr: FloatArray) -> FloatArray:
        """Remove CAHVOR's radial distortion from unit linear rays (Gennery 2001)."""
        o, r = self.o, self.r
        assert o is not None and r is not None
        omega = rr @ o
        lam = rr - omega[:, None] * o
        with np.errstate(divide="ignore", invalid="ignore"):
            tau = np.einsum("ij,ij->i", lam, lam) / omega**2
        k1, k3, k5 = 1.0 + r[0], r[1] * tau, r[2] * tau**2

        # The undistorted ray is rr − (1 − u)·λ where k5·u⁵ + k3·u³ + k1·u = 1.
        def step(u: FloatArray, i: IntArray) -> FloatArray:
            u2 = u * u
            poly = ((k5[i] * u2 + k3[i]) * u2 + k1) * u - 1.0
            deriv = (5 * k5[i] * u2 + 3 * k3[i]) * u2 + k1
            with np.errstate(divide="ignore", invalid="ignore"):
                return np.where(deriv > 0, poly / deriv, np.nan)

        u = newton(step, 1.0 - (r[0] + k3 + k5))
        out = normalise(rr - (1.0 - u)[:, None] * lam)
        out[~(omega > 0)] = np.nan
        return out

    def _undistort_cahvore(self, rp: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Pupil shift along O (metres) and unit incoming rays for CAHVORE linear rays."""
        o, r, e = self.o, self.r, self.e
        assert o is not None and r is not None and e is not None
        zetap = rp @ o
        lamp3 = rp - zetap[:, None] * o
        lamp = np.linalg.norm(lamp3, axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            chip = lamp / zetap

        # χ (undistorted) solves χ·(1 + ρ0 + ρ1χ² + ρ2χ⁴) = χ' (distorted).
        def step(chi: FloatArray, i: IntArray) -> FloatArray:
            c2 = chi * chi
            f = ((r[2] * c2 + r[1]) * c2 + 1.0 + r[0]) * chi - chip[i]
            df = (5 * r[2] * c2 + 3 * r[1]) * c2 + 1.0 + r[0]
            with np.errstate(divide="ignore", invalid="ignore"):
                return np.where(np.abs(df) > 1e-300, f / df, np.nan)

        chi = newton(step, chip)
        theta = theta_from_chi(chi, self.linearity)
        t2 = theta**2
        with np.errstate(divide="ignore", invalid="ignore"):
            excess = np.where(theta > SMALL_ANGLE, theta / np.sin(theta) - 1.0, t2 / 6.0)
            unit = np.where(lamp[:, None] > 0, lamp3 / lamp[:, None], 0.0)
        shift = excess * (e[0] + e[1] * t2 + e[2] * t2**2)
        directions = np.sin(theta)[:, None] * unit + np.cos(theta)[:, None] * o
        bad = ~(zetap > 0) | ~np.isfinite(theta)
        directions[bad] = np.nan
        shift[bad] = np.nan
        return shift, directions
