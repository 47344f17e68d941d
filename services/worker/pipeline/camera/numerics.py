"""Numerics of the CAHVOR/CAHVORE lens models: a vectorised Newton solver and Gennery's χ ↔ θ maps.

Owns the solver's tolerances (why 1e-13, why 60 iterations) and the small vector helpers the
projection and its inverse share (:func:`normalise`, :func:`frozen`).  numpy only.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]

__all__ = ["SMALL_ANGLE", "chi_from_theta", "frozen", "newton", "normalise", "theta_from_chi"]

# Newton iterations stop when the step is below this.  JPL's reference code stops at 1e-8,
# which leaves up to ~1e-5 px of round-trip error on a 3000 px focal length; 1e-13 rad keeps
# project(cast(p)) = p to well under 1e-6 px and is still above double-precision noise.
_NEWTON_TOL = 1e-13
# Newton converges quadratically from JPL's starting points in < 10 steps for real lenses;
# 60 bounds the loop for pathological input (those points come back NaN).
_NEWTON_MAX_ITER = 60
# Below this angle off the optical axis (rad) the series forms replace θ/sin θ and λ/χ,
# whose direct evaluation divides 0 by 0 on the axis.
SMALL_ANGLE = 1e-7


def frozen(vector: FloatArray) -> FloatArray:
    """Return a read-only float64 copy of ``vector`` (model vectors never change after validation)."""
    out = np.array(vector, dtype=np.float64)
    out.setflags(write=False)
    return out


def normalise(vectors: FloatArray) -> FloatArray:
    """Scale each row of an ``(n, 3)`` array to unit length (a zero row becomes NaN)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        out: FloatArray = vectors / np.linalg.norm(vectors, axis=1, keepdims=True)
    return out


def newton(step: Callable[[FloatArray, IntArray], FloatArray], x0: FloatArray) -> FloatArray:
    """Vectorised Newton iteration ``x[i] ← x[i] − step(x[i], i)``; unconverged entries come back NaN.

    ``step`` receives the values still iterating and their indices (to pick its coefficients).
    """
    x = np.array(x0, dtype=np.float64, copy=True)
    idx = np.flatnonzero(np.isfinite(x))
    for _ in range(_NEWTON_MAX_ITER):
        if idx.size == 0:
            break
        dx = step(x[idx], idx)
        x[idx] -= dx
        moving = np.abs(dx) > _NEWTON_TOL * np.maximum(1.0, np.abs(x[idx]))
        # NaN steps (no solution) count as moving so that they end up NaN below.
        idx = idx[moving | ~np.isfinite(dx)]
    x[idx] = np.nan
    return x


def chi_from_theta(theta: FloatArray, linearity: float) -> FloatArray:
    """Gennery's χ (a tangent-like radius) from the ray angle θ for linearity L."""
    if linearity > 1e-15:
        return np.tan(linearity * theta) / linearity
    if linearity < -1e-15:
        return np.sin(linearity * theta) / linearity
    return theta


def theta_from_chi(chi: FloatArray, linearity: float) -> FloatArray:
    """Invert :func:`chi_from_theta` (NaN where no angle maps to χ)."""
    if linearity > 1e-15:
        return np.arctan(linearity * chi) / linearity
    if linearity < -1e-15:
        with np.errstate(invalid="ignore"):
            return np.arcsin(linearity * chi) / linearity
    return chi
